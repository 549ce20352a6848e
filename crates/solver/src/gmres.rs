//! Restarted GMRES with a block-triangular preconditioner: the iterative filling of the
//! [`LinearSolver`] seam for the unsymmetric systems of laws that couple all contacts of a
//! particle, whose sparse LU does not fit in memory on large beds.
//!
//! The unknowns are the positions (the leading block, three per node of the pattern's
//! [`NodeGeometry`]) followed by one unknown per contact (the trailing block):
//!
//! ```text
//! J = [ A  B ]    A: force rows by positions (at fixed gammas: the pairwise Hessian)
//!     [ C  D ]    D: the gamma equations by gammas (kappa I plus the kernel's coupling)
//! ```
//!
//! The preconditioner is the block lower triangle with A factorised by sparse Cholesky
//! (nested dissection, [`crate::ordering`]) and D by its diagonal:
//! z_x = A^-1 v_x, z_g = diag(D)^-1 (v_g - C z_x). With the exact D it would leave
//! only the eigenvalues of S A^-1, S = A - B D^-1 C the Schur complement on the positions,
//! so the iterations count how much the nonlocal terms stiffen the position block. Its
//! memory is that of the Cholesky factor of A (the Hertz problem's) and `restart + 1`
//! vectors; the LU of the whole system fills the contact-to-contact coupling as well
//! (estimated 65 GB on the 40,000-sphere bed against a 1.1 GB Cholesky factor).
//!
//! `factor` symmetrises A from both triangles and factorises it. The exact position block is
//! indefinite wherever the geometric terms of loaded contacts outweigh their normal
//! stiffness, and the coupled Newton needs that exact tangent to converge quadratically (the
//! matrix GMRES solves stays exact; only its preconditioner changes): there the diagonal of A
//! is raised by a shift, 1e-4 of itself and then ten times more until Cholesky succeeds, and
//! the shift found is kept for the later factorisations on the same pattern (the same closed
//! contacts), so that each Newton iteration costs one factorisation. Only a block that is
//! not positive definite even with its diagonal doubled is reported, as Cholesky reports it
//! ([`LinearError::NotPositiveDefinite`]). `solve` iterates (right preconditioning, so the
//! residual it measures is the true one) until |b - J x| <= tolerance |b| or its budget; past
//! the budget it returns the iterate (whose residual GMRES never lets exceed |b|) and counts
//! it as unconverged: an inexact Newton step, which the line search judges.

use std::sync::Arc;
use std::time::Instant;

use grainpress_core::Real;
use serde::{Deserialize, Serialize};

use crate::linear::{
    FaerCholesky, FaerLu, LinearCounters, LinearError, LinearSolver, holds, solvable,
};
use crate::newton::dot;
use crate::sparse::CscPattern;

/// Settings of [`BlockGmres`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GmresConfig {
    /// Stop when |b - J x| <= tolerance |b|.
    pub tolerance: Real,
    /// Krylov vectors kept before a restart.
    pub restart: usize,
    /// Largest number of iterations per solve (over all restarts).
    pub max_iterations: usize,
    /// Smaller systems are solved by sparse LU (exactly): there the LU costs little and
    /// GMRES would only add its tolerance.
    pub min_unknowns: usize,
}

impl Default for GmresConfig {
    /// The tolerance: on 500 spheres to rho 1, 1e-8 gives the forces of 1e-10 to 14 digits
    /// (249 against 243 Newton iterations) in 4,549 GMRES iterations instead of 10,538;
    /// at 1e-10, 7 solves ran into the budget of 600, stalled between 1e-10 and 1e-9.
    fn default() -> Self {
        Self {
            tolerance: 1e-8,
            restart: 60,
            max_iterations: 600,
            min_unknowns: MIN_UNKNOWNS,
        }
    }
}

/// Default of [`GmresConfig::min_unknowns`]: LU for the validation's plate scenes and beds
/// of a few hundred spheres, GMRES from there. Measured on the 500-sphere die run to rho 1
/// (about 5,000 unknowns): LU 303 Newton iterations, 21.0 s in factorisations and solves,
/// peak RSS 202 MB; GMRES 243 Newton iterations, 10.7 s, 98 MB.
pub const MIN_UNKNOWNS: usize = 3_000;

/// Block-preconditioned restarted GMRES; see the [module documentation](self).
#[derive(Default)]
pub struct BlockGmres {
    /// Settings.
    pub config: GmresConfig,
    /// The solver of systems below [`GmresConfig::min_unknowns`], and whether it holds the
    /// current one.
    lu: FaerLu,
    direct: bool,
    pattern: Option<Arc<CscPattern>>,
    values: Vec<Real>,
    /// Number of leading (position) unknowns.
    split: usize,
    /// Where each stored entry of A's lower triangle sits in `values`, and its transpose
    /// (the same entry on the diagonal).
    lead_slots: Vec<(usize, usize)>,
    /// Positions of A's diagonal in `lead_values`.
    lead_diagonal: Vec<usize>,
    lead_values: Vec<Real>,
    /// Relative shift of A's diagonal that made the last factorisation on this pattern
    /// succeed.
    shift: Real,
    cholesky: FaerCholesky,
    /// Per leading column, the first stored entry in a trailing row (the C block).
    first_trailing: Vec<usize>,
    /// Slots of D's diagonal, and their inverses once factored.
    trailing_diagonal: Vec<usize>,
    trailing_inverse: Vec<Real>,
    /// GMRES's own solve counters, and those of all parts together.
    own: LinearCounters,
    counters: LinearCounters,
    work: GmresWork,
}

impl BlockGmres {
    /// A solver with the given settings.
    pub fn new(config: GmresConfig) -> Self {
        Self {
            config,
            ..Default::default()
        }
    }

    /// The counters of the parts: the inner Cholesky's analyses and factorisations (its
    /// solves are preconditioner applications), GMRES's solves, and all of LU's work.
    fn update_counters(&mut self) {
        self.counters = LinearCounters::iterating_over(self.cholesky.counters(), &self.own);
        self.counters.accumulate(self.lu.counters());
    }
}

impl BlockGmres {
    /// Factorises the position block of `values`, shifted as little as it needs.
    fn factor_lead(&mut self, values: &[Real]) -> Result<(), LinearError> {
        if self.split == 0 {
            return Ok(());
        }
        let mut shift = self.shift;
        loop {
            self.lead_values.clear();
            self.lead_values.extend(
                self.lead_slots
                    .iter()
                    .map(|&(k, t)| 0.5 * (values[k] + values[t])),
            );
            for &k in &self.lead_diagonal {
                self.lead_values[k] += shift * self.lead_values[k].abs();
            }
            match self.cholesky.factor(&self.lead_values) {
                Err(LinearError::NotPositiveDefinite) if shift < MAX_SHIFT => {
                    shift = if shift == 0.0 {
                        MIN_SHIFT
                    } else {
                        10.0 * shift
                    };
                }
                Ok(()) => {
                    if shift > 0.0 {
                        tracing::debug!(shift, "block GMRES: position block shifted");
                    }
                    self.shift = shift;
                    return Ok(());
                }
                Err(e) => {
                    // Newton changes the matrix next (the material tangent, more damping):
                    // it starts unshifted.
                    self.shift = 0.0;
                    return Err(e);
                }
            }
        }
    }
}

/// The first and the largest relative shift of the position block's diagonal.
const MIN_SHIFT: Real = 1e-4;
const MAX_SHIFT: Real = 1.0;

/// z = P^-1 v for the block lower-triangular preconditioner.
struct Preconditioner<'a> {
    pattern: &'a CscPattern,
    values: &'a [Real],
    split: usize,
    cholesky: &'a mut FaerCholesky,
    first_trailing: &'a [usize],
    trailing_inverse: &'a [Real],
}

impl Preconditioner<'_> {
    fn apply(&mut self, v: &[Real], z: &mut [Real]) -> Result<(), LinearError> {
        let s = self.split;
        z.copy_from_slice(v);
        if s > 0 {
            self.cholesky.solve(&mut z[..s])?;
        }
        let (ri, cp) = (self.pattern.row_idx(), self.pattern.col_ptr());
        let (lead, trail) = z.split_at_mut(s);
        for (c, &zc) in lead.iter().enumerate() {
            for k in self.first_trailing[c]..cp[c + 1] {
                trail[ri[k] - s] -= self.values[k] * zc;
            }
        }
        trail
            .iter_mut()
            .zip(self.trailing_inverse)
            .for_each(|(t, d)| *t *= d);
        Ok(())
    }
}

impl LinearSolver for BlockGmres {
    fn name(&self) -> &'static str {
        match (self.own.solves > 0, self.lu.counters().solves > 0) {
            (true, true) => "faer-lu and block-preconditioned GMRES",
            (false, true) => self.lu.name(),
            _ => "block-preconditioned GMRES",
        }
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if holds(&self.pattern, pattern) {
            return Ok(());
        }
        self.direct = pattern.n() < self.config.min_unknowns;
        if self.direct {
            let res = self.lu.analyze(pattern);
            self.update_counters();
            self.pattern = res.is_ok().then(|| pattern.clone());
            return res;
        }
        let geometry = pattern.geometry().ok_or(LinearError::Usage(
            "block GMRES needs the position block: a pattern with node geometry",
        ))?;
        let n = pattern.n();
        let split = (geometry.block * geometry.points.len()).min(n);
        let (cp, ri) = (pattern.col_ptr(), pattern.row_idx());
        let (mut entries, mut slots) = (Vec::new(), Vec::new());
        self.first_trailing.clear();
        for c in 0..split {
            let col = cp[c]..cp[c + 1];
            for k in col.clone() {
                let r = ri[k];
                if r >= c && r < split {
                    entries.push((r, c));
                    slots.push((k, pattern.find(c, r).unwrap_or(k)));
                }
            }
            let first = ri[col.clone()].partition_point(|&r| r < split);
            self.first_trailing.push(col.start + first);
        }
        self.trailing_diagonal = (split..n)
            .map(|i| {
                pattern.find(i, i).ok_or(LinearError::Usage(
                    "a trailing diagonal entry is not stored",
                ))
            })
            .collect::<Result<_, _>>()?;
        let lead = CscPattern::from_entries(split, entries).with_geometry(geometry.clone());
        // `from_entries` sorts by (column, row) with no duplicates: the order of the loop.
        self.lead_diagonal = (0..split)
            .map(|i| {
                lead.find(i, i)
                    .ok_or(LinearError::Usage("a diagonal entry is not stored"))
            })
            .collect::<Result<_, _>>()?;
        self.lead_slots = slots;
        self.shift = 0.0;
        self.pattern = None;
        let res = self.cholesky.analyze(&lead);
        self.update_counters();
        res?;
        self.split = split;
        self.pattern = Some(pattern.clone());
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        match &self.pattern {
            Some(p) if p.nnz() == values.len() => {}
            Some(_) => return Err(LinearError::Usage("value array does not match the pattern")),
            None => return Err(LinearError::Usage("factor before analyze")),
        }
        if self.direct {
            let res = self.lu.factor(values);
            self.update_counters();
            return res;
        }
        self.values.clear();
        self.values.extend_from_slice(values);
        self.trailing_inverse.clear();
        self.trailing_inverse
            .extend(self.trailing_diagonal.iter().map(|&k| 1.0 / values[k]));
        let res = if self.trailing_inverse.iter().any(|d| !d.is_finite()) {
            Err(LinearError::Singular)
        } else {
            self.factor_lead(values)
        };
        self.update_counters();
        res
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        if self.direct {
            let res = self.lu.solve(rhs);
            self.update_counters();
            return res;
        }
        let pattern = solvable(&self.pattern, &self.values, rhs)?;
        let t = Instant::now();
        self.own.solves += 1;
        let mut work = std::mem::take(&mut self.work);
        let mut pre = Preconditioner {
            pattern: &pattern,
            values: &self.values,
            split: self.split,
            cholesky: &mut self.cholesky,
            first_trailing: &self.first_trailing,
            trailing_inverse: &self.trailing_inverse,
        };
        let run = gmres(
            &pattern,
            &self.values,
            rhs,
            &mut work,
            self.config,
            |v, z| pre.apply(v, z),
        );
        self.work = work;
        self.own.iterations += run.iterations as u64;
        if run.result.is_ok() && !run.converged {
            self.own.unconverged += 1;
        }
        tracing::debug!(
            iterations = run.iterations,
            converged = run.converged,
            relative_residual = run.relative_residual,
            "block GMRES"
        );
        self.own.solve_s += t.elapsed().as_secs_f64();
        self.update_counters();
        run.result
    }

    fn counters(&self) -> &LinearCounters {
        &self.counters
    }
}

/// Work vectors of [`gmres`], kept between solves.
#[derive(Default)]
pub(crate) struct GmresWork {
    basis: Vec<Vec<Real>>,
    x: Vec<Real>,
    w: Vec<Real>,
    z: Vec<Real>,
}

/// What one run of [`gmres`] did.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct GmresRun {
    /// Err when the preconditioner failed or the iteration met a non-finite number (then
    /// `rhs` is left as it was).
    pub result: Result<(), LinearError>,
    /// Iterations (matrix-vector products) made.
    pub iterations: usize,
    /// Whether the residual reached the tolerance.
    pub converged: bool,
    /// |b - J x| / |b| at the end.
    pub relative_residual: Real,
}

/// Right-preconditioned restarted GMRES on the general matrix `values` of `pattern` from
/// x = 0, until |b - J x| <= tolerance |b| or `max_iterations`; `precondition(v, z)` sets
/// z = M^-1 v. On success `rhs` becomes the iterate.
pub(crate) fn gmres(
    pattern: &CscPattern,
    values: &[Real],
    rhs: &mut [Real],
    work: &mut GmresWork,
    config: GmresConfig,
    mut precondition: impl FnMut(&[Real], &mut [Real]) -> Result<(), LinearError>,
) -> GmresRun {
    let n = pattern.n();
    let m = config.restart.max(1);
    let GmresWork { basis, x, w, z } = work;
    basis.resize_with(m + 1, Vec::new);
    for v in basis.iter_mut().chain([&mut *x, &mut *w, &mut *z]) {
        v.clear();
        v.resize(n, 0.0);
    }
    let b_norm = dot(rhs, rhs).sqrt();
    let target = config.tolerance * b_norm;
    let mut run = GmresRun {
        result: Ok(()),
        iterations: 0,
        converged: b_norm == 0.0,
        relative_residual: 0.0,
    };
    if run.converged {
        return run;
    }
    // Hessenberg matrix (column-major, (m + 1) x m), Givens rotations, rotated residual.
    let mut h = vec![0.0; (m + 1) * m];
    let (mut cs, mut sn, mut g) = (vec![0.0; m], vec![0.0; m], vec![0.0; m + 1]);
    // The residual of x = 0.
    basis[0].copy_from_slice(rhs);
    let mut beta = b_norm;
    'restarts: loop {
        let inv = 1.0 / beta;
        basis[0].iter_mut().for_each(|v| *v *= inv);
        g.iter_mut().for_each(|v| *v = 0.0);
        g[0] = beta;
        let mut k = 0;
        while k < m && run.iterations < config.max_iterations {
            if let Err(e) = precondition(&basis[k], z) {
                run.result = Err(e);
                break 'restarts;
            }
            pattern.matvec(values, z, w, false);
            run.iterations += 1;
            let col = &mut h[k * (m + 1)..(k + 1) * (m + 1)];
            // Modified Gram-Schmidt.
            for (i, v) in basis[..=k].iter().enumerate() {
                let hik = dot(w, v);
                col[i] = hik;
                w.iter_mut().zip(v).for_each(|(wj, vj)| *wj -= hik * vj);
            }
            let h_next = dot(w, w).sqrt();
            col[k + 1] = h_next;
            for i in 0..k {
                let (a, b) = (col[i], col[i + 1]);
                col[i] = cs[i] * a + sn[i] * b;
                col[i + 1] = -sn[i] * a + cs[i] * b;
            }
            let r = col[k].hypot(col[k + 1]);
            if !r.is_finite() || r == 0.0 {
                run.result = Err(LinearError::Singular);
                break 'restarts;
            }
            (cs[k], sn[k]) = (col[k] / r, col[k + 1] / r);
            col[k] = r;
            col[k + 1] = 0.0;
            g[k + 1] = -sn[k] * g[k];
            g[k] *= cs[k];
            k += 1;
            if g[k].abs() <= target || h_next == 0.0 {
                break;
            }
            let inv = 1.0 / h_next;
            basis[k]
                .iter_mut()
                .zip(&*w)
                .for_each(|(v, wj)| *v = wj * inv);
        }
        // y = H^-1 g (upper triangular), x += M^-1 (V y).
        let mut y = g[..k].to_vec();
        for i in (0..k).rev() {
            let hi = |j: usize| h[j * (m + 1) + i];
            let s: Real = (i + 1..k).map(|j| hi(j) * y[j]).sum();
            y[i] = (y[i] - s) / hi(i);
        }
        w.iter_mut().for_each(|v| *v = 0.0);
        for (v, yi) in basis.iter().zip(&y) {
            w.iter_mut().zip(v).for_each(|(wj, vj)| *wj += yi * vj);
        }
        if let Err(e) = precondition(w, z) {
            run.result = Err(e);
            break;
        }
        x.iter_mut().zip(&*z).for_each(|(xi, zi)| *xi += zi);
        // The true residual, from which a restart begins.
        pattern.matvec(values, x, w, false);
        basis[0]
            .iter_mut()
            .zip(rhs.iter().zip(&*w))
            .for_each(|(r, (b, ax))| *r = b - ax);
        beta = dot(&basis[0], &basis[0]).sqrt();
        run.relative_residual = beta / b_norm;
        if !beta.is_finite() {
            run.result = Err(LinearError::Singular);
            break;
        }
        run.converged = beta <= target;
        if run.converged || run.iterations >= config.max_iterations {
            break;
        }
    }
    if run.result.is_ok() {
        rhs.copy_from_slice(x);
    }
    run
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ordering::NodeGeometry;
    use grainpress_core::Vec3;

    /// A coupled system of `nodes` particles on a line (3 unknowns each, springs between
    /// neighbours plus an on-site term) and one "contact" unknown per spring: the contact
    /// rows are kappa (g_c - w sum of neighbouring spring forces), the force rows take a
    /// force along each spring from its g. Unsymmetric, with the block structure of the
    /// nonlocal law. Returns the full pattern (with node geometry) and its values.
    fn coupled(nodes: usize, onsite: Real, w: Real) -> (Arc<CscPattern>, Vec<Real>) {
        let springs = nodes - 1;
        let split = 3 * nodes;
        let n = split + springs;
        let kappa = 2.0;
        let mut t: Vec<(usize, usize, Real)> = Vec::new();
        for i in 0..nodes {
            for a in 0..3 {
                t.push((3 * i + a, 3 * i + a, onsite));
            }
        }
        for s in 0..springs {
            let (i, j) = (3 * s, 3 * (s + 1));
            let k = [1.0 + 0.3 * (s as Real).sin(), 0.4, 0.2];
            for (a, ka) in k.into_iter().enumerate() {
                t.push((i + a, i + a, ka));
                t.push((j + a, j + a, ka));
                t.push((i + a, j + a, -ka));
                t.push((j + a, i + a, -ka));
            }
            // The spring's gamma pushes its ends apart along x.
            let c = split + s;
            t.push((i, c, -0.8));
            t.push((j, c, 0.8));
            // gamma_c = w (force of the neighbouring springs), linearised: their stretch.
            t.push((c, c, kappa));
            for nb in [s.wrapping_sub(1), s + 1] {
                if nb < springs {
                    let (p, q) = (3 * nb, 3 * (nb + 1));
                    t.push((c, p, kappa * w));
                    t.push((c, q, -kappa * w));
                    t.push((c, split + nb, -kappa * 0.1 * w));
                }
            }
        }
        let p = CscPattern::from_entries(n, t.iter().map(|&(r, c, _)| (r, c)).collect());
        let mut v = vec![0.0; p.nnz()];
        for (r, c, a) in t {
            v[p.find(r, c).unwrap()] += a;
        }
        let points = (0..nodes).map(|i| Vec3::new(i as Real, 0.0, 0.0)).collect();
        (
            p.with_geometry(Arc::new(NodeGeometry { block: 3, points })),
            v,
        )
    }

    /// GMRES at every size.
    const ALWAYS: GmresConfig = GmresConfig {
        tolerance: 1e-10,
        restart: 60,
        max_iterations: 600,
        min_unknowns: 0,
    };

    #[test]
    fn below_its_size_it_is_lu() {
        let (p, v) = coupled(80, 1e-2, 0.3);
        let b: Vec<Real> = (0..p.n()).map(|i| (0.37 * i as Real).sin()).collect();
        let (direct, lu) = lu_solution(&p, &v, &b);
        let mut s = BlockGmres::default();
        assert!(p.n() < s.config.min_unknowns);
        s.analyze(&p).unwrap();
        s.factor(&v).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert_eq!(x, direct);
        let count = |c: &LinearCounters| (c.symbolic, c.numeric, c.solves, c.iterations);
        assert_eq!(count(s.counters()), count(&lu));
        assert_eq!(s.name(), "faer-lu");
    }

    /// The solution of `b` by LU, and LU's counters.
    fn lu_solution(p: &Arc<CscPattern>, v: &[Real], b: &[Real]) -> (Vec<Real>, LinearCounters) {
        let mut lu = FaerLu::default();
        lu.analyze(p).unwrap();
        lu.factor(v).unwrap();
        let mut x = b.to_vec();
        lu.solve(&mut x).unwrap();
        (x, lu.counters().clone())
    }

    /// The solution of `b` by `s`, within GMRES's tolerance, close to `direct`.
    fn assert_solves(s: &mut BlockGmres, p: &Arc<CscPattern>, v: &[Real], b: &[Real]) {
        let direct = lu_solution(p, v, b).0;
        s.analyze(p).unwrap();
        s.factor(v).unwrap();
        let mut x = b.to_vec();
        s.solve(&mut x).unwrap();
        assert!(relative_residual(p, v, &x, b) <= 1e-10);
        let scale = direct.iter().fold(0.0, |m: Real, d| m.max(d.abs()));
        for (a, d) in x.iter().zip(&direct) {
            assert!((a - d).abs() <= 1e-7 * scale, "{a} vs {d}");
        }
    }

    fn relative_residual(p: &CscPattern, v: &[Real], x: &[Real], b: &[Real]) -> Real {
        let mut ax = vec![0.0; x.len()];
        p.matvec(v, x, &mut ax, false);
        let r: Real = ax.iter().zip(b).map(|(a, b)| (a - b).powi(2)).sum();
        (r / dot(b, b)).sqrt()
    }

    #[test]
    fn matches_lu_to_its_tolerance() {
        let (p, v) = coupled(80, 1e-2, 0.3);
        let b: Vec<Real> = (0..p.n()).map(|i| (0.37 * i as Real).sin()).collect();
        let mut s = BlockGmres::new(ALWAYS);
        assert_solves(&mut s, &p, &v, &b);
        let c = s.counters();
        assert_eq!(
            (c.symbolic, c.numeric, c.solves, c.unconverged),
            (1, 1, 1, 0)
        );
        // The coupling is weak next to the springs: a few iterations, not one per unknown.
        assert!(c.iterations >= 2 && c.iterations <= 40, "{}", c.iterations);
    }

    #[test]
    fn restarts_reach_the_same_solution() {
        let (p, v) = coupled(60, 1e-3, 0.5);
        let b: Vec<Real> = (0..p.n()).map(|i| (0.11 * i as Real).cos()).collect();
        let mut s = BlockGmres::new(GmresConfig {
            restart: 3,
            ..ALWAYS
        });
        s.analyze(&p).unwrap();
        s.factor(&v).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(relative_residual(&p, &v, &x, &b) <= 1e-10);
        assert_eq!(s.counters().unconverged, 0);
    }

    #[test]
    fn stops_at_its_budget_with_a_smaller_residual() {
        let (p, v) = coupled(60, 1e-3, 0.5);
        let b: Vec<Real> = (0..p.n()).map(|i| 1.0 + (i % 5) as Real).collect();
        let mut s = BlockGmres::new(GmresConfig {
            tolerance: 1e-14,
            max_iterations: 2,
            ..ALWAYS
        });
        s.analyze(&p).unwrap();
        s.factor(&v).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        let c = s.counters();
        assert_eq!((c.iterations, c.unconverged), (2, 1));
        let res = relative_residual(&p, &v, &x, &b);
        assert!(res < 1.0, "{res}");
    }

    #[test]
    fn shifts_an_indefinite_position_block_and_still_solves_the_exact_system() {
        // The springs' soft modes pushed below zero by the on-site term: A is indefinite,
        // its diagonal positive, the whole matrix regular.
        let (p, v) = coupled(40, -0.02, 0.3);
        let b: Vec<Real> = (0..p.n()).map(|i| (0.23 * i as Real).sin()).collect();
        let mut s = BlockGmres::new(ALWAYS);
        assert_solves(&mut s, &p, &v, &b);
        let failed = s.counters().numeric_failed;
        assert!(failed >= 1, "the unshifted block is indefinite");
        // The shift found is kept: the next factorisation on the pattern succeeds at once.
        s.factor(&v).unwrap();
        let c = s.counters();
        assert_eq!((c.numeric_failed, c.numeric), (failed, failed + 2));
    }

    #[test]
    fn reports_a_position_block_that_is_not_positive_definite() {
        let (p, v) = coupled(10, -5.0, 0.3);
        let mut s = BlockGmres::new(ALWAYS);
        s.analyze(&p).unwrap();
        assert_eq!(s.factor(&v), Err(LinearError::NotPositiveDefinite));
        // Unshifted, then shifted by 1e-4 up to 1 of the diagonal.
        assert_eq!(s.counters().numeric_failed, 6);
        let mut x = vec![1.0; p.n()];
        assert!(s.solve(&mut x).is_err());
        // A pattern that does not say where its position block ends is refused.
        let bare = CscPattern::from_entries(2, vec![(0, 0), (1, 1)]);
        assert!(matches!(s.analyze(&bare), Err(LinearError::Usage(_))));
    }
}
