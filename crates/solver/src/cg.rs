//! Conjugate gradients with a block-Jacobi preconditioner: the iterative filling of the
//! [`LinearSolver`] seam for symmetric systems stored as their lower triangle.
//!
//! The unknowns come in consecutive blocks of three (a particle's position); the
//! preconditioner is the inverse of each 3×3 diagonal block, a particle's own stiffness.
//! `factor` copies the values and inverts the blocks (no fill, memory of the matrix only),
//! `solve` iterates until the residual is a fraction [`CgConfig::tolerance`] of the
//! right-hand side: an inexact Newton step, which Newton's line search then judges.
//!
//! A matrix that is not positive definite is reported as such, like a failed Cholesky
//! factorisation: when a diagonal block is not (then the matrix is not either), or when a
//! search direction has no positive curvature.

use std::sync::Arc;
use std::time::Instant;

use grainpress_core::{Mat3, Real};
use serde::{Deserialize, Serialize};

use crate::linear::{LinearCounters, LinearError, LinearSolver, holds, solvable};
use crate::newton::dot;
use crate::sparse::CscPattern;

/// Settings of [`BlockJacobiCg`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CgConfig {
    /// Stop when |b - A x| <= tolerance |b|.
    pub tolerance: Real,
    /// Largest number of iterations per solve; past it the iterate is returned as it is
    /// (still a descent direction for a positive definite matrix) and counted as unconverged.
    pub max_iterations: usize,
}

impl Default for CgConfig {
    fn default() -> Self {
        Self {
            tolerance: 1e-6,
            max_iterations: 20_000,
        }
    }
}

/// Preconditioned conjugate gradients; see the [module documentation](self).
#[derive(Debug, Default)]
pub struct BlockJacobiCg {
    /// Settings.
    pub config: CgConfig,
    pattern: Option<Arc<CscPattern>>,
    values: Vec<Real>,
    /// Inverse of each diagonal block (the last one may be smaller than 3×3; unused rows
    /// and columns are zero).
    inverse_blocks: Vec<Mat3>,
    counters: LinearCounters,
    /// Work vectors of `solve`.
    work: PcgWork,
}

const BLOCK: usize = 3;

impl BlockJacobiCg {
    /// A solver with the given settings.
    pub fn new(config: CgConfig) -> Self {
        Self {
            config,
            ..Default::default()
        }
    }
}

/// z = M^-1 r for the block-Jacobi preconditioner with these inverse blocks.
fn precondition(inverse_blocks: &[Mat3], r: &[Real], z: &mut [Real]) {
    for (b, inv) in inverse_blocks.iter().enumerate() {
        let lo = BLOCK * b;
        let hi = (lo + BLOCK).min(r.len());
        for i in lo..hi {
            z[i] = (lo..hi).map(|j| inv[(i - lo, j - lo)] * r[j]).sum();
        }
    }
}

/// Work vectors of [`pcg`], kept between solves.
pub(crate) type PcgWork = [Vec<Real>; 5];

/// What one run of [`pcg`] did.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct PcgRun {
    /// Err(NotPositiveDefinite) when a search direction had no positive curvature (then
    /// `rhs` is left as it was).
    pub result: Result<(), LinearError>,
    /// Iterations made.
    pub iterations: usize,
    /// Whether the residual reached the tolerance.
    pub converged: bool,
}

/// Preconditioned conjugate gradients on the symmetric matrix `values` (lower triangle of
/// `pattern`) from x = 0, until |b - A x| <= tolerance |b| or `max_iterations`;
/// `precondition(r, z)` sets z = M^-1 r. On success `rhs` becomes the iterate.
pub(crate) fn pcg(
    pattern: &CscPattern,
    values: &[Real],
    rhs: &mut [Real],
    work: &mut PcgWork,
    config: CgConfig,
    mut precondition: impl FnMut(&[Real], &mut [Real]),
) -> PcgRun {
    let n = pattern.n();
    let [x, r, z, p, ap] = work;
    for v in [&mut *x, &mut *r, &mut *z, &mut *p, &mut *ap] {
        v.clear();
        v.resize(n, 0.0);
    }
    r.copy_from_slice(rhs);
    let target = config.tolerance * dot(r, r).sqrt();
    precondition(r, z);
    p.copy_from_slice(z);
    let mut rz = dot(r, z);
    let mut result = Ok(());
    let mut converged = dot(r, r).sqrt() <= target;
    let mut it = 0;
    while !converged && it < config.max_iterations {
        it += 1;
        pattern.matvec(values, p, ap, true);
        let curvature = dot(p, ap);
        if curvature.is_nan() || curvature <= 0.0 {
            result = Err(LinearError::NotPositiveDefinite);
            break;
        }
        let alpha = rz / curvature;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        converged = dot(r, r).sqrt() <= target;
        if converged {
            break;
        }
        precondition(r, z);
        let rz_new = dot(r, z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    if result.is_ok() {
        rhs.copy_from_slice(x);
    }
    PcgRun {
        result,
        iterations: it,
        converged,
    }
}

impl LinearSolver for BlockJacobiCg {
    fn name(&self) -> &'static str {
        "block-Jacobi CG"
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if !holds(&self.pattern, pattern) {
            self.pattern = Some(pattern.clone());
            self.counters.symbolic += 1;
        }
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        let t = Instant::now();
        self.counters.numeric += 1;
        let pattern = self
            .pattern
            .as_ref()
            .ok_or(LinearError::Usage("factor before analyze"))?;
        if values.len() != pattern.nnz() {
            return Err(LinearError::Usage("value array does not match the pattern"));
        }
        self.values.clear();
        self.values.extend_from_slice(values);
        let n = pattern.n();
        let (cp, ri) = (pattern.col_ptr(), pattern.row_idx());
        self.inverse_blocks.clear();
        let mut failed = false;
        for lo in (0..n).step_by(BLOCK) {
            let size = BLOCK.min(n - lo);
            // The block from the lower triangle: entries (r, c) with lo <= c <= r < lo + size.
            let mut a = Mat3::identity();
            for c in lo..lo + size {
                for k in cp[c]..cp[c + 1] {
                    let r = ri[k];
                    if r >= c && r < lo + size {
                        a[(r - lo, c - lo)] = values[k];
                        a[(c - lo, r - lo)] = values[k];
                    }
                }
            }
            match a.cholesky() {
                Some(ch) => {
                    let mut inv = ch.inverse();
                    // Identity padding of a short last block is not part of the matrix.
                    for i in size..BLOCK {
                        inv[(i, i)] = 0.0;
                    }
                    self.inverse_blocks.push(inv);
                }
                None => {
                    failed = true;
                    break;
                }
            }
        }
        self.counters.numeric_s += t.elapsed().as_secs_f64();
        if failed {
            self.counters.numeric_failed += 1;
            return Err(LinearError::NotPositiveDefinite);
        }
        Ok(())
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        let t = Instant::now();
        let pattern = solvable(&self.pattern, &self.values, rhs)?;
        self.counters.solves += 1;
        let mut work = std::mem::take(&mut self.work);
        let blocks = &self.inverse_blocks;
        let run = pcg(
            &pattern,
            &self.values,
            rhs,
            &mut work,
            self.config,
            |r, z| precondition(blocks, r, z),
        );
        self.work = work;
        self.counters.iterations += run.iterations as u64;
        if run.result.is_ok() && !run.converged {
            self.counters.unconverged += 1;
        }
        self.counters.solve_s += t.elapsed().as_secs_f64();
        run.result
    }

    fn counters(&self) -> &LinearCounters {
        &self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::FaerCholesky;

    /// A 3D-blocked SPD matrix: a chain of n particles joined by springs with anisotropic
    /// stiffness, plus a small on-site term (lower triangle), and its entries.
    fn chain(n: usize, onsite: Real) -> (Arc<CscPattern>, Vec<Real>) {
        let k = Mat3::new(2.0, 0.3, 0.1, 0.3, 1.0, 0.2, 0.1, 0.2, 0.5);
        let dim = 3 * n;
        let mut dense = vec![vec![0.0; dim]; dim];
        for p in 0..n - 1 {
            for a in 0..3 {
                for b in 0..3 {
                    let (i, j) = (3 * p, 3 * (p + 1));
                    dense[i + a][i + b] += k[(a, b)];
                    dense[j + a][j + b] += k[(a, b)];
                    dense[i + a][j + b] -= k[(a, b)];
                    dense[j + a][i + b] -= k[(a, b)];
                }
            }
        }
        for (i, row) in dense.iter_mut().enumerate() {
            row[i] += onsite;
        }
        let mut entries = Vec::new();
        for c in 0..dim {
            for (r, row) in dense.iter().enumerate().skip(c) {
                if row[c] != 0.0 {
                    entries.push((r, c));
                }
            }
        }
        let pattern = CscPattern::from_entries(dim, entries);
        let (cp, ri) = (pattern.col_ptr(), pattern.row_idx());
        let mut values = vec![0.0; pattern.nnz()];
        for c in 0..dim {
            for k in cp[c]..cp[c + 1] {
                values[k] = dense[ri[k]][c];
            }
        }
        (pattern, values)
    }

    #[test]
    fn matches_cholesky_to_its_tolerance() {
        let (pattern, values) = chain(60, 1e-3);
        let b: Vec<Real> = (0..pattern.n()).map(|i| (i as Real * 0.7).sin()).collect();
        let mut direct = b.clone();
        let mut chol = FaerCholesky::default();
        chol.analyze(&pattern).unwrap();
        chol.factor(&values).unwrap();
        chol.solve(&mut direct).unwrap();
        let mut cg = BlockJacobiCg::new(CgConfig {
            tolerance: 1e-10,
            ..Default::default()
        });
        cg.analyze(&pattern).unwrap();
        cg.factor(&values).unwrap();
        let mut x = b.clone();
        cg.solve(&mut x).unwrap();
        // Residual within the tolerance, and the solution close to the direct one.
        let mut ax = vec![0.0; x.len()];
        pattern.matvec(&values, &x, &mut ax, true);
        let res = ax
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<Real>()
            .sqrt();
        let bn = dot(&b, &b).sqrt();
        assert!(res <= 1e-10 * bn, "{res} vs {bn}");
        let scale = direct.iter().fold(0.0, |m: Real, v| m.max(v.abs()));
        for (a, d) in x.iter().zip(&direct) {
            assert!((a - d).abs() <= 1e-6 * scale, "{a} vs {d}");
        }
        let c = cg.counters();
        assert_eq!((c.numeric, c.solves, c.unconverged), (1, 1, 0));
        assert!(c.iterations > 1 && c.iterations < 2_000, "{}", c.iterations);
    }

    #[test]
    fn reports_an_indefinite_matrix() {
        // Negative on-site term: blocks positive definite, the whole matrix not.
        let (pattern, values) = chain(40, -0.3);
        let mut cg = BlockJacobiCg::default();
        cg.analyze(&pattern).unwrap();
        cg.factor(&values).unwrap();
        let mut x: Vec<Real> = (0..pattern.n()).map(|i| 1.0 + (i % 7) as Real).collect();
        let before = x.clone();
        assert_eq!(cg.solve(&mut x), Err(LinearError::NotPositiveDefinite));
        assert_eq!(x, before, "the right-hand side is left as it was");
        // A diagonal block that is not positive definite fails at `factor`.
        let (pattern, values) = chain(4, -10.0);
        cg.analyze(&pattern).unwrap();
        assert_eq!(cg.factor(&values), Err(LinearError::NotPositiveDefinite));
        assert_eq!(cg.counters().numeric_failed, 1);
    }

    #[test]
    fn stops_at_its_iteration_budget_with_a_descent_direction() {
        let (pattern, values) = chain(200, 1e-6);
        let mut cg = BlockJacobiCg::new(CgConfig {
            tolerance: 1e-12,
            max_iterations: 5,
        });
        cg.analyze(&pattern).unwrap();
        cg.factor(&values).unwrap();
        let b: Vec<Real> = (0..pattern.n()).map(|i| (i as Real).cos()).collect();
        let mut x = b.clone();
        cg.solve(&mut x).unwrap();
        assert_eq!(cg.counters().unconverged, 1);
        assert_eq!(cg.counters().iterations, 5);
        // Descent for the quadratic 1/2 x'Ax - b'x from 0: b'x > 0.
        assert!(dot(&b, &x) > 0.0);
    }
}
