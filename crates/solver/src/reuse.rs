//! A Cholesky factorisation kept across Newton iterations on the same closed contacts as the
//! preconditioner of conjugate gradients: the filling of the [`LinearSolver`] seam for large
//! symmetric systems whose matrix changes little from one solve to the next.
//!
//! On a jammed bed of 40,000 spheres one numeric factorisation takes 30-40 s and a solve
//! with its factor a quarter of a second, and the Jacobian of Newton's next iteration on the
//! same closed contacts differs from the factored one by the changed overlaps only. So
//! `factor` factorises only when the pattern changed (a contact opened or closed, or the
//! neighbour list was rebuilt: every load step's first iteration) and otherwise records the
//! new matrix; `solve` then runs CG on it preconditioned by the factor it has, and only when
//! CG does not reach its tolerance within [`ReuseConfig::max_iterations`] (or meets a
//! direction without positive curvature) is the current matrix factorised, and the system
//! solved with the new factor. A solve that needed more than half the budget also has the
//! next `factor` call factorise, before the stale factor costs more iterations still.
//!
//! Measured on the 1,000-sphere die run: under the same closed contacts CG converges in 5-6
//! iterations; under the factor of the previous load step (other contacts closed, after
//! relaxation) not in 40, nor in 100 on the jammed 40,000-sphere bed, which is why a changed
//! pattern factorises at once.
//!
//! With a tight tolerance (1e-10 of the right-hand side by default) Newton's steps are those
//! of the exact solve to well below its own tolerance, so its convergence is unchanged.
//! A matrix that is not positive definite is reported as Cholesky reports it
//! ([`LinearError::NotPositiveDefinite`]), from `factor` when it factorises and from
//! `solve` when CG meets negative curvature and the factorisation that follows fails.
//! All decisions depend on iteration counts only, never on timings, so results are
//! reproducible.

use std::sync::Arc;
use std::time::Instant;

use grainpress_core::Real;
use serde::{Deserialize, Serialize};

use crate::cg::{CgConfig, PcgWork, pcg};
use crate::linear::{FaerCholesky, LinearCounters, LinearError, LinearSolver, holds, solvable};
use crate::sparse::CscPattern;

/// Settings of [`ReusedCholesky`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReuseConfig {
    /// CG under an earlier factor stops when |b - A x| <= tolerance |b|.
    pub tolerance: Real,
    /// CG iterations under an earlier factor before the current matrix is factorised
    /// instead (each costs about one solve with the factor).
    pub max_iterations: usize,
    /// Smaller systems are factorised every time (plain Cholesky, the same arithmetic): a
    /// factorisation there costs only some tens of solves with the factor, and reuse does
    /// not pay (measured: 6,000 unknowns, neutral; 120,000 unknowns, a jammed load step
    /// 0.61 times as long).
    pub min_unknowns: usize,
}

impl Default for ReuseConfig {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 40,
            min_unknowns: 30_000,
        }
    }
}

/// Sparse Cholesky whose factor is reused as a CG preconditioner on the same pattern; see the
/// [module documentation](self).
#[derive(Default)]
pub struct ReusedCholesky {
    /// Settings.
    pub config: ReuseConfig,
    /// The factorisation (of the last matrix factorised) and its pattern.
    cholesky: FaerCholesky,
    /// The current matrix.
    pattern: Option<Arc<CscPattern>>,
    values: Vec<Real>,
    /// Whether the factor is that of the current matrix.
    fresh: bool,
    /// Whether the next `factor` call factorises.
    refactor: bool,
    /// Size of the factored matrix.
    factored_n: Option<usize>,
    counters: LinearCounters,
    work: PcgWork,
    /// The right-hand side, kept for an exact solve after CG.
    rhs: Vec<Real>,
}

impl ReusedCholesky {
    /// A solver with the given settings.
    pub fn new(config: ReuseConfig) -> Self {
        Self {
            config,
            ..Default::default()
        }
    }

    /// Factorises the current matrix.
    fn factorise(&mut self) -> Result<(), LinearError> {
        let pattern = self
            .pattern
            .as_ref()
            .ok_or(LinearError::Usage("factor before analyze"))?;
        let pattern_n = pattern.n();
        self.cholesky.analyze(pattern)?;
        let res = self.cholesky.factor(&self.values);
        // The analyses and factorisations are the inner Cholesky's; the solves are this
        // solver's own.
        self.counters = LinearCounters::iterating_over(self.cholesky.counters(), &self.counters);
        self.fresh = res.is_ok();
        self.refactor = res.is_err();
        self.factored_n = res.is_ok().then_some(pattern_n);
        res
    }

    /// Whether the factor held may precondition the current matrix: one exists, of the
    /// same pattern and size, and the system is large enough for reuse.
    fn has_factor_for(&self, n: usize) -> bool {
        !self.refactor && self.factored_n == Some(n) && n >= self.config.min_unknowns
    }
}

impl LinearSolver for ReusedCholesky {
    fn name(&self) -> &'static str {
        if self.counters.reused > 0 {
            "faer-cholesky reused by CG"
        } else {
            self.cholesky.name()
        }
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if !holds(&self.pattern, pattern) {
            self.pattern = Some(pattern.clone());
            self.fresh = false;
            self.refactor = true;
        }
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        let n = match &self.pattern {
            Some(p) if p.nnz() == values.len() => p.n(),
            Some(_) => return Err(LinearError::Usage("value array does not match the pattern")),
            None => return Err(LinearError::Usage("factor before analyze")),
        };
        self.values.clear();
        self.values.extend_from_slice(values);
        self.fresh = false;
        if self.has_factor_for(n) {
            return Ok(());
        }
        self.factorise()
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        let pattern = solvable(&self.pattern, &self.values, rhs)?;
        let t = Instant::now();
        self.counters.solves += 1;
        if !self.fresh {
            self.counters.reused += 1;
            let mut work = std::mem::take(&mut self.work);
            self.rhs.clear();
            self.rhs.extend_from_slice(rhs);
            let cholesky = &mut self.cholesky;
            let cg = CgConfig {
                tolerance: self.config.tolerance,
                max_iterations: self.config.max_iterations,
            };
            let mut bad = false;
            let run = pcg(&pattern, &self.values, rhs, &mut work, cg, |r, z| {
                z.copy_from_slice(r);
                bad |= cholesky.solve(z).is_err();
            });
            self.work = work;
            self.counters.iterations += run.iterations as u64;
            tracing::debug!(
                iterations = run.iterations,
                converged = run.converged,
                positive_definite = run.result.is_ok(),
                "CG under an earlier factor"
            );
            if run.result.is_ok() && run.converged && !bad {
                self.refactor = 2 * run.iterations > self.config.max_iterations;
                self.counters.solve_s += t.elapsed().as_secs_f64();
                return Ok(());
            }
            // The earlier factor does not precondition this matrix well enough (or it is
            // not positive definite): factorise it and solve exactly.
            self.counters.unconverged += 1;
            rhs.copy_from_slice(&self.rhs);
            if let Err(e) = self.factorise() {
                self.counters.solve_s += t.elapsed().as_secs_f64();
                return Err(e);
            }
        }
        let res = self.cholesky.solve(rhs);
        self.counters.solve_s += t.elapsed().as_secs_f64();
        res
    }

    fn counters(&self) -> &LinearCounters {
        &self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A path of n unknowns with springs `k[i]` between neighbours and an on-site term:
    /// SPD for a positive on-site term (lower triangle).
    fn path(k: &[Real], onsite: Real) -> (Arc<CscPattern>, Vec<Real>) {
        let n = k.len() + 1;
        let mut entries = Vec::new();
        for c in 0..n {
            entries.push((c, c));
            if c + 1 < n {
                entries.push((c + 1, c));
            }
        }
        let p = CscPattern::from_entries(n, entries);
        let mut v = vec![0.0; p.nnz()];
        for c in 0..n {
            v[p.find(c, c).unwrap()] += onsite;
        }
        for (i, &ki) in k.iter().enumerate() {
            v[p.find(i, i).unwrap()] += ki;
            v[p.find(i + 1, i + 1).unwrap()] += ki;
            v[p.find(i + 1, i).unwrap()] -= ki;
        }
        (p, v)
    }

    fn residual(p: &CscPattern, v: &[Real], x: &[Real], b: &[Real]) -> Real {
        let mut ax = vec![0.0; x.len()];
        p.matvec(v, x, &mut ax, true);
        let r: Real = ax.iter().zip(b).map(|(a, b)| (a - b).powi(2)).sum();
        let bn: Real = b.iter().map(|b| b * b).sum();
        (r / bn).sqrt()
    }

    #[test]
    fn solves_nearby_matrices_under_the_first_factor_and_refactors_a_distant_one() {
        let n = 200;
        let k: Vec<Real> = (0..n - 1).map(|i| 1.0 + 0.5 * (i as Real).sin()).collect();
        let b: Vec<Real> = (0..n).map(|i| (0.3 * i as Real).cos()).collect();
        let mut s = ReusedCholesky::new(ReuseConfig {
            min_unknowns: 0,
            ..Default::default()
        });
        // The first matrix is factorised and solved exactly.
        let (p, v) = path(&k, 1e-2);
        s.analyze(&p).unwrap();
        s.factor(&v).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p, &v, &x, &b) < 1e-12);
        assert_eq!((s.counters().numeric, s.counters().reused), (1, 0));
        // Stiffer by a few per cent on the same pattern (Newton's next iteration): CG under
        // the first factor, no factorisation, to the tolerance.
        let k2: Vec<Real> = k
            .iter()
            .enumerate()
            .map(|(i, k)| k * (1.0 + 0.03 * (i % 5) as Real))
            .collect();
        let (_, v2) = path(&k2, 1e-2);
        let p2 = p.clone();
        s.analyze(&p2).unwrap();
        s.factor(&v2).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p2, &v2, &x, &b) < 1e-10);
        let c = s.counters();
        assert_eq!((c.numeric, c.reused, c.unconverged), (1, 1, 0));
        assert!(c.iterations >= 2 && c.iterations <= 20, "{}", c.iterations);
        // Springs cut (contacts opened): the old factor no longer preconditions within
        // the budget, the matrix is factorised and solved exactly.
        let mut k3 = k2.clone();
        for ki in k3.iter_mut().step_by(3) {
            *ki *= 1e-4;
        }
        let (_, v3) = path(&k3, 1e-2);
        let p3 = p.clone();
        s.config.max_iterations = 5;
        s.analyze(&p3).unwrap();
        s.factor(&v3).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p3, &v3, &x, &b) < 1e-12);
        let c = s.counters();
        assert_eq!((c.numeric, c.reused, c.unconverged), (2, 2, 1));
        // The new factor is the one reused next.
        s.factor(&v3).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p3, &v3, &x, &b) < 1e-10);
        assert_eq!(s.counters().numeric, 2);
        // A new pattern (other contacts closed) is factorised at once, even for the same
        // values.
        let (p4, v4) = path(&k3, 1e-2);
        s.analyze(&p4).unwrap();
        s.factor(&v4).unwrap();
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p4, &v4, &x, &b) < 1e-12);
        assert_eq!((s.counters().numeric, s.counters().reused), (3, 3));
        assert_eq!(s.counters().solves, 5);
    }

    #[test]
    fn reports_a_matrix_that_is_not_positive_definite_from_solve_when_it_reuses() {
        let k = vec![1.0; 30];
        let (p, v) = path(&k, 1e-2);
        let mut s = ReusedCholesky::new(ReuseConfig {
            min_unknowns: 0,
            ..Default::default()
        });
        s.analyze(&p).unwrap();
        s.factor(&v).unwrap();
        // Indefinite: a negative on-site term larger than the smallest eigenvalue.
        let (_, v2) = path(&k, -0.5);
        let p2 = p.clone();
        s.analyze(&p2).unwrap();
        assert_eq!(s.factor(&v2), Ok(()), "no factorisation yet");
        let mut x = vec![1.0; p2.n()];
        assert_eq!(s.solve(&mut x), Err(LinearError::NotPositiveDefinite));
        assert_eq!(s.counters().numeric_failed, 1);
        // Next time it factorises at once, and fails there, as Cholesky does.
        assert_eq!(s.factor(&v2), Err(LinearError::NotPositiveDefinite));
        // A positive definite matrix again is factorised and solved.
        s.factor(&v).unwrap();
        let b = vec![1.0; p.n()];
        let mut x = b.clone();
        s.solve(&mut x).unwrap();
        assert!(residual(&p, &v, &x, &b) < 1e-12);
    }

    #[test]
    fn below_its_size_it_factorises_every_matrix() {
        let k = vec![1.0; 30];
        let (p, v) = path(&k, 1e-2);
        let mut s = ReusedCholesky::default();
        let b = vec![1.0; p.n()];
        for _ in 0..3 {
            s.analyze(&p).unwrap();
            s.factor(&v).unwrap();
            let mut x = b.clone();
            s.solve(&mut x).unwrap();
            // The same bits as plain Cholesky.
            let mut y = b.clone();
            let mut chol = FaerCholesky::default();
            chol.analyze(&p).unwrap();
            chol.factor(&v).unwrap();
            chol.solve(&mut y).unwrap();
            assert_eq!(x, y);
        }
        let c = s.counters();
        assert_eq!((c.numeric, c.reused, c.iterations), (3, 0, 0));
    }
}
