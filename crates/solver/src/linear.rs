//! The linear-solver seam: symbolic analysis once per pattern, numeric factorisation per
//! Newton iteration, solves.
//!
//! [`FaerCholesky`] (symmetric positive definite, lower triangle) and [`FaerLu`] (general)
//! fill it with faer's sparse direct solvers. An iterative or multigrid solver implements the
//! same trait: `factor` then builds its preconditioner, `solve` iterates.

use std::sync::Arc;
use std::time::Instant;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::linalg::solvers::SolveCore;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Side};
use grainpress_core::Real;
use serde::Serialize;

use crate::sparse::CscPattern;

/// A linear-solver failure.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinearError {
    /// The matrix is not positive definite (a Cholesky pivot was not positive).
    #[error("matrix is not positive definite")]
    NotPositiveDefinite,
    /// The matrix is numerically singular.
    #[error("matrix is singular")]
    Singular,
    /// `factor` or `solve` was called before `analyze`, or sizes disagree.
    #[error("linear solver misuse: {0}")]
    Usage(&'static str),
    /// The backend failed for another reason (out of memory, ...).
    #[error("linear solver failed: {0}")]
    Backend(String),
}

/// Work counters of a linear solver, reported in run summaries.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct LinearCounters {
    /// Symbolic analyses (orderings) performed.
    pub symbolic: u64,
    /// Numeric factorisations attempted.
    pub numeric: u64,
    /// Numeric factorisations that failed (not positive definite, singular).
    pub numeric_failed: u64,
    /// Solves performed.
    pub solves: u64,
    /// Seconds spent in symbolic analysis.
    pub symbolic_s: f64,
    /// Seconds spent in numeric factorisation.
    pub numeric_s: f64,
    /// Seconds spent in solves.
    pub solve_s: f64,
    /// Iterations of an iterative solver, over all solves.
    pub iterations: u64,
    /// Solves of an iterative solver that stopped at their iteration budget.
    pub unconverged: u64,
    /// Solves preconditioned by the factor of an earlier matrix ([`crate::ReusedCholesky`]).
    pub reused: u64,
    /// Symbolic analyses that kept the nested-dissection ordering ([`crate::ordering`]).
    pub dissected: u64,
}

impl LinearCounters {
    /// Adds `other` into `self`.
    pub fn accumulate(&mut self, other: &LinearCounters) {
        self.symbolic += other.symbolic;
        self.numeric += other.numeric;
        self.numeric_failed += other.numeric_failed;
        self.solves += other.solves;
        self.symbolic_s += other.symbolic_s;
        self.numeric_s += other.numeric_s;
        self.solve_s += other.solve_s;
        self.iterations += other.iterations;
        self.unconverged += other.unconverged;
        self.reused += other.reused;
        self.dissected += other.dissected;
    }

    /// The analyses and factorisations of `inner` with the solves of `own`: the counters of
    /// a solver that iterates on top of an inner factorisation, whose own solves are
    /// preconditioner applications.
    pub(crate) fn iterating_over(inner: &LinearCounters, own: &LinearCounters) -> Self {
        Self {
            solves: own.solves,
            solve_s: own.solve_s,
            iterations: own.iterations,
            unconverged: own.unconverged,
            reused: own.reused,
            ..inner.clone()
        }
    }
}

/// A sparse linear solver for A x = b with A of a fixed pattern.
pub trait LinearSolver: Send {
    /// Short name for reports.
    fn name(&self) -> &'static str;
    /// Symbolic analysis of `pattern`; skipped when the same pattern was analysed last.
    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError>;
    /// Numeric factorisation (or preconditioner set-up) of the matrix with `values`.
    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError>;
    /// Solves in place: `rhs` becomes the solution.
    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError>;
    /// Work counters so far.
    fn counters(&self) -> &LinearCounters;
}

/// Whether `held` is this very pattern (the same allocation: patterns are shared, never
/// edited, so that is how a solver knows its analysis still applies).
pub(crate) fn holds(held: &Option<Arc<CscPattern>>, pattern: &Arc<CscPattern>) -> bool {
    held.as_ref().is_some_and(|p| Arc::ptr_eq(p, pattern))
}

/// The pattern an iterative solve runs on, once `analyze` and `factor` have given it one
/// and values of its size, for a right-hand side of its dimension.
pub(crate) fn solvable(
    pattern: &Option<Arc<CscPattern>>,
    values: &[Real],
    rhs: &[Real],
) -> Result<Arc<CscPattern>, LinearError> {
    let pattern = pattern
        .clone()
        .ok_or(LinearError::Usage("solve before analyze"))?;
    if rhs.len() != pattern.n() || values.len() != pattern.nnz() {
        return Err(LinearError::Usage("solve before factor, or sizes disagree"));
    }
    Ok(pattern)
}

fn symbolic_view(p: &CscPattern) -> SymbolicSparseColMatRef<'_, usize> {
    SymbolicSparseColMatRef::new_checked(p.n(), p.n(), p.col_ptr(), None, p.row_idx())
}

/// Sparse Cholesky LL^T of a symmetric positive definite matrix stored as its lower triangle.
///
/// The fill-reducing ordering is approximate minimum degree, or nested dissection
/// ([`crate::ordering`]) when the pattern knows where its unknowns sit, has at least
/// [`MIN_NODES`](crate::ordering::MIN_NODES) nodes, and the dissection's factor is the
/// smaller of the two (both symbolic analyses together cost a few per cent of one numeric
/// factorisation).
#[derive(Default)]
pub struct FaerCholesky {
    pattern: Option<Arc<CscPattern>>,
    symbolic: Option<SymbolicCholesky<usize>>,
    /// The factor's values (empty until a factorisation succeeds).
    factor: Vec<Real>,
    factored: bool,
    counters: LinearCounters,
}

impl FaerCholesky {
    /// Entries of the factor of the analysed pattern (0 before `analyze`): its memory is
    /// eight bytes each.
    pub fn factor_entries(&self) -> usize {
        self.symbolic.as_ref().map_or(0, |s| s.len_val())
    }
}

impl LinearSolver for FaerCholesky {
    fn name(&self) -> &'static str {
        "faer-cholesky"
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if holds(&self.pattern, pattern) {
            return Ok(());
        }
        let t = Instant::now();
        let analyse = |ordering| {
            factorize_symbolic_cholesky(
                symbolic_view(pattern),
                Side::Lower,
                ordering,
                CholeskySymbolicParams::default(),
            )
            .map_err(|e| LinearError::Backend(format!("{e:?}")))
        };
        let mut sym = analyse(SymmetricOrdering::Amd)?;
        if let Some(g) = pattern.geometry()
            && g.points.len() >= crate::ordering::MIN_NODES
        {
            let fwd = crate::ordering::nested_dissection(pattern, g);
            let mut inv = vec![0; fwd.len()];
            for (new, &old) in fwd.iter().enumerate() {
                inv[old] = new;
            }
            let perm = PermRef::new_checked(&fwd, &inv, pattern.n());
            let dissected = analyse(SymmetricOrdering::Custom(perm))?;
            if dissected.len_val() < sym.len_val() {
                sym = dissected;
                self.counters.dissected += 1;
            }
        }
        self.counters.symbolic += 1;
        self.counters.symbolic_s += t.elapsed().as_secs_f64();
        self.symbolic = Some(sym);
        self.pattern = Some(pattern.clone());
        self.factored = false;
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        let (Some(p), Some(sym)) = (&self.pattern, &self.symbolic) else {
            return Err(LinearError::Usage("factor before analyze"));
        };
        if values.len() != p.nnz() {
            return Err(LinearError::Usage("value array does not match the pattern"));
        }
        let t = Instant::now();
        self.counters.numeric += 1;
        self.factored = false;
        let mat = SparseColMatRef::new(symbolic_view(p), values);
        let par = faer::get_global_parallelism();
        self.factor.clear();
        self.factor
            .try_reserve_exact(sym.len_val())
            .map_err(|_| LinearError::Backend("out of memory for the Cholesky factor".into()))?;
        self.factor.resize(sym.len_val(), 0.0);
        let mut scratch =
            MemBuffer::try_new(sym.factorize_numeric_llt_scratch::<Real>(par, Default::default()))
                .map_err(|_| LinearError::Backend("out of memory for the factorisation".into()))?;
        let res = sym.factorize_numeric_llt(
            &mut self.factor,
            mat,
            Side::Lower,
            LltRegularization::default(),
            par,
            MemStack::new(&mut scratch),
            Default::default(),
        );
        self.counters.numeric_s += t.elapsed().as_secs_f64();
        match res {
            Ok(_) => {
                self.factored = true;
                Ok(())
            }
            Err(_) => {
                self.counters.numeric_failed += 1;
                Err(LinearError::NotPositiveDefinite)
            }
        }
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        let sym = match (&self.symbolic, self.factored) {
            (Some(sym), true) => sym,
            _ => return Err(LinearError::Usage("solve before factor")),
        };
        let t = Instant::now();
        let n = rhs.len();
        let par = faer::get_global_parallelism();
        let mut scratch = MemBuffer::new(sym.solve_in_place_scratch::<Real>(1, par));
        LltRef::new(sym, &self.factor).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            par,
            MemStack::new(&mut scratch),
        );
        self.counters.solves += 1;
        self.counters.solve_s += t.elapsed().as_secs_f64();
        Ok(())
    }

    fn counters(&self) -> &LinearCounters {
        &self.counters
    }
}

/// Sparse LU with partial pivoting of a general square matrix (full pattern stored).
#[derive(Default)]
pub struct FaerLu {
    pattern: Option<Arc<CscPattern>>,
    symbolic: Option<SymbolicLu<usize>>,
    numeric: Option<Lu<usize, Real>>,
    counters: LinearCounters,
}

impl LinearSolver for FaerLu {
    fn name(&self) -> &'static str {
        "faer-lu"
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if holds(&self.pattern, pattern) {
            return Ok(());
        }
        let t = Instant::now();
        let sym = SymbolicLu::try_new(symbolic_view(pattern))
            .map_err(|e| LinearError::Backend(format!("{e:?}")))?;
        self.counters.symbolic += 1;
        self.counters.symbolic_s += t.elapsed().as_secs_f64();
        self.symbolic = Some(sym);
        self.pattern = Some(pattern.clone());
        self.numeric = None;
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        let (Some(p), Some(sym)) = (&self.pattern, &self.symbolic) else {
            return Err(LinearError::Usage("factor before analyze"));
        };
        if values.len() != p.nnz() {
            return Err(LinearError::Usage("value array does not match the pattern"));
        }
        let t = Instant::now();
        self.counters.numeric += 1;
        let mat = SparseColMatRef::new(symbolic_view(p), values);
        let res = Lu::try_new_with_symbolic(sym.clone(), mat);
        self.counters.numeric_s += t.elapsed().as_secs_f64();
        match res {
            Ok(f) => {
                self.numeric = Some(f);
                Ok(())
            }
            Err(_) => {
                self.counters.numeric_failed += 1;
                self.numeric = None;
                Err(LinearError::Singular)
            }
        }
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        let f = self
            .numeric
            .as_ref()
            .ok_or(LinearError::Usage("solve before factor"))?;
        let t = Instant::now();
        let n = rhs.len();
        f.solve_in_place_with_conj(Conj::No, MatMut::from_column_major_slice_mut(rhs, n, 1));
        self.counters.solves += 1;
        self.counters.solve_s += t.elapsed().as_secs_f64();
        if rhs.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(LinearError::Singular)
        }
    }

    fn counters(&self) -> &LinearCounters {
        &self.counters
    }
}

/// The linear solvers of a run, one for each kind of system: a problem gets the one for its
/// symmetry ([`LinearSolvers::for_problem`]). A pairwise law needs only the symmetric one;
/// a law that couples all contacts of a particle uses both (Newton at fixed gammas, then the
/// coupled Newton).
pub struct LinearSolvers {
    /// For symmetric systems stored as their lower triangle.
    pub symmetric: Box<dyn LinearSolver>,
    /// For general systems stored in full.
    pub general: Box<dyn LinearSolver>,
}

impl Default for LinearSolvers {
    /// faer's sparse Cholesky and LU, each on the closed contacts only ([`Pruned`]).
    fn default() -> Self {
        Self {
            symmetric: Box::new(Pruned::new(FaerCholesky::default())),
            general: Box::new(Pruned::new(FaerLu::default())),
        }
    }
}

impl LinearSolvers {
    /// The solver for a system of the given symmetry.
    pub fn for_problem(&mut self, symmetric: bool) -> &mut dyn LinearSolver {
        if symmetric {
            self.symmetric.as_mut()
        } else {
            self.general.as_mut()
        }
    }

    /// Work of both solvers together.
    pub fn counters(&self) -> LinearCounters {
        let mut c = self.symmetric.counters().clone();
        c.accumulate(self.general.counters());
        c
    }

    /// Names of the solvers that did any work, for reports.
    pub fn names(&self) -> String {
        let used: Vec<&str> = [self.symmetric.as_ref(), self.general.as_ref()]
            .into_iter()
            .filter(|l| l.counters().numeric > 0)
            .map(|l| l.name())
            .collect();
        if used.is_empty() {
            self.symmetric.name().to_string()
        } else {
            used.join("+")
        }
    }
}

/// Factorises only the structurally needed part of the matrix: the entries that are
/// nonzero in the values handed to `factor`, plus the diagonal.
///
/// A contact problem's pattern holds every candidate pair of the neighbour list, but only
/// closed contacts contribute; below jamming most candidates are open and the matrix is
/// nearly diagonal, while the full pattern's fill costs as much as a jammed bed. The symbolic
/// analysis of the inner solver is redone only when the set of nonzeros changes, so near
/// convergence (fixed contact set) it is reused as before.
pub struct Pruned<L> {
    inner: L,
    full: Option<Arc<CscPattern>>,
    /// Positions in the full value array of the kept entries, and the kept pattern.
    kept: Vec<usize>,
    pattern: Option<Arc<CscPattern>>,
    values: Vec<Real>,
}

impl<L: LinearSolver> Pruned<L> {
    /// Wraps `inner`.
    pub fn new(inner: L) -> Self {
        Self {
            inner,
            full: None,
            kept: Vec::new(),
            pattern: None,
            values: Vec::new(),
        }
    }

    /// Rebuilds the kept pattern if the nonzeros of `values` differ from it.
    fn prune(&mut self, values: &[Real]) -> Result<(), LinearError> {
        let full = self
            .full
            .as_ref()
            .ok_or(LinearError::Usage("factor before analyze"))?;
        let (cp, ri) = (full.col_ptr(), full.row_idx());
        let keep = |k: usize, c: usize| values[k] != 0.0 || ri[k] == c;
        let same = self.pattern.is_some() && {
            let mut it = self.kept.iter();
            (0..full.n()).all(|c| {
                (cp[c]..cp[c + 1])
                    .filter(|&k| keep(k, c))
                    .all(|k| it.next() == Some(&k))
            }) && it.next().is_none()
        };
        if !same {
            self.kept.clear();
            let mut entries = Vec::new();
            for c in 0..full.n() {
                // CSC loop: k indexes rows and values together.
                #[allow(clippy::needless_range_loop)]
                for k in cp[c]..cp[c + 1] {
                    if keep(k, c) {
                        self.kept.push(k);
                        entries.push((ri[k], c));
                    }
                }
            }
            let mut p = CscPattern::from_entries(full.n(), entries);
            if let Some(g) = full.geometry() {
                p = p.with_geometry(g.clone());
            }
            self.inner.analyze(&p)?;
            self.pattern = Some(p);
        }
        Ok(())
    }
}

impl<L: LinearSolver> LinearSolver for Pruned<L> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn analyze(&mut self, pattern: &Arc<CscPattern>) -> Result<(), LinearError> {
        if !holds(&self.full, pattern) {
            self.full = Some(pattern.clone());
            self.pattern = None;
        }
        Ok(())
    }

    fn factor(&mut self, values: &[Real]) -> Result<(), LinearError> {
        if self.full.as_ref().map(|p| p.nnz()) != Some(values.len()) {
            return Err(LinearError::Usage("value array does not match the pattern"));
        }
        self.prune(values)?;
        self.values.clear();
        self.values.extend(self.kept.iter().map(|&k| values[k]));
        self.inner.factor(&self.values)
    }

    fn solve(&mut self, rhs: &mut [Real]) -> Result<(), LinearError> {
        self.inner.solve(rhs)
    }

    fn counters(&self) -> &LinearCounters {
        self.inner.counters()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn laplacian(n: usize, lower_only: bool) -> (Arc<CscPattern>, Vec<(usize, usize, Real)>) {
        let mut e = vec![];
        for i in 0..n {
            e.push((i, i, 2.5));
            if i + 1 < n {
                e.push((i + 1, i, -1.0));
                if !lower_only {
                    e.push((i, i + 1, -1.0));
                }
            }
        }
        (
            CscPattern::from_entries(n, e.iter().map(|&(r, c, _)| (r, c)).collect()),
            e,
        )
    }

    fn values(p: &CscPattern, e: &[(usize, usize, Real)]) -> Vec<Real> {
        let mut v = vec![0.0; p.nnz()];
        for &(r, c, a) in e {
            v[p.find(r, c).unwrap()] += a;
        }
        v
    }

    #[test]
    fn cholesky_and_lu_solve_and_reuse_symbolic() {
        for lower in [true, false] {
            let (p, e) = laplacian(50, lower);
            let v = values(&p, &e);
            let x: Vec<Real> = (0..50).map(|i| (i as Real * 0.37).sin()).collect();
            let mut b = vec![0.0; 50];
            p.matvec(&v, &x, &mut b, lower);
            let mut solver: Box<dyn LinearSolver> = if lower {
                Box::new(FaerCholesky::default())
            } else {
                Box::new(FaerLu::default())
            };
            for _ in 0..2 {
                solver.analyze(&p).unwrap();
                solver.factor(&v).unwrap();
                let mut y = b.clone();
                solver.solve(&mut y).unwrap();
                let err = x
                    .iter()
                    .zip(&y)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, Real::max);
                assert!(err < 1e-12, "{err}");
            }
            assert_eq!(solver.counters().symbolic, 1);
            assert_eq!(solver.counters().numeric, 2);
        }
    }

    #[test]
    fn cholesky_reports_indefinite_matrix() {
        let (p, mut e) = laplacian(10, true);
        e[0].2 = -3.0;
        let v = values(&p, &e);
        let mut s = FaerCholesky::default();
        s.analyze(&p).unwrap();
        assert_eq!(s.factor(&v), Err(LinearError::NotPositiveDefinite));
        assert_eq!(s.counters().numeric_failed, 1);
    }
}
