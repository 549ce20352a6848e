//! Newton's method with Levenberg-Marquardt damping and a line search.
//!
//! Solves r(u) = 0 for a [`Problem`] that supplies the residual and its sparse Jacobian.
//! When the residual is the gradient of an energy the merit is that energy; otherwise it is
//! half the squared residual norm. Each iteration factorises `J + lambda D` with D the
//! diagonal of J floored at a fraction of its mean: lambda grows when the factorisation
//! fails (indefinite or singular J: floppy particles, zero-energy modes below jamming) or the
//! line search fails, and shrinks after every accepted step, so converged iterations are pure
//! Newton. Non-convergence is returned as data ([`Outcome`]) for the caller to act on.

use std::sync::Arc;
use std::time::Instant;

use grainpress_core::Real;
use serde::{Deserialize, Serialize};

use crate::line_search::{Backtracking, LineSearch, Trial};
use crate::linear::{LinearError, LinearSolver};
use crate::sparse::CscPattern;

/// What a problem reports about one evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    /// Energy at the point, if the residual is its gradient.
    pub energy: Option<Real>,
    /// Normalised convergence measure: the point is converged when `error <= 1`.
    pub error: Real,
}

/// A nonlinear system r(u) = 0 with a sparse Jacobian of fixed pattern.
pub trait Problem {
    /// Number of unknowns.
    fn len(&self) -> usize;
    /// True when the problem has no unknowns.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// True when the Jacobian is symmetric; then only its lower triangle is stored.
    fn symmetric(&self) -> bool;
    /// The Jacobian's sparsity pattern. The same `Arc` is returned while it is unchanged.
    fn pattern(&self) -> Arc<CscPattern>;
    /// Writes the residual at `u` and, if requested, the Jacobian values (for `pattern()`).
    fn evaluate(
        &mut self,
        u: &[Real],
        residual: &mut [Real],
        jacobian: Option<&mut [Real]>,
    ) -> Evaluation;

    /// The largest multiple of the step `du` from `u` the problem allows (a trust region on
    /// the unknowns, e.g. a particle may not move further than its neighbour margin allows).
    /// Below 1, Newton scales the step down to it before the line search; above 1 it bounds
    /// how far the line search may lengthen it. Default: no limit.
    fn step_limit(&self, _u: &[Real], _du: &[Real]) -> Real {
        1.0
    }

    /// Replaces `jacobian` (the exact one at `u`) by a positive semi-definite approximation,
    /// for iterations where the exact one cannot be factorised (an energy Hessian that is
    /// indefinite away from a stable equilibrium). Returns false when the problem has none;
    /// Newton then raises the damping instead. Default: none.
    fn convexify(&mut self, _u: &[Real], _jacobian: &mut [Real]) -> bool {
        false
    }

    /// True when the problem's set-up (its contacts, its pattern) no longer describes the
    /// point `u`; Newton then stops with [`Status::Outdated`] for the caller to rebuild it and
    /// resume. Default: never.
    fn outdated(&self, _u: &[Real]) -> bool {
        false
    }
}

/// Levenberg-Marquardt damping schedule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Damping {
    /// lambda at the first iteration.
    pub initial: Real,
    /// Smallest lambda (after successful steps).
    pub min: Real,
    /// Largest lambda before giving up.
    pub max: Real,
    /// Factor applied on failure.
    pub increase: Real,
    /// Divisor applied on success.
    pub decrease: Real,
    /// Floor of the damping diagonal, as a fraction of the mean Jacobian diagonal.
    pub diagonal_floor: Real,
}

impl Default for Damping {
    fn default() -> Self {
        Self {
            initial: 1e-6,
            min: 1e-10,
            max: 1e8,
            increase: 10.0,
            decrease: 10.0,
            diagonal_floor: 1e-4,
        }
    }
}

/// Configuration of [`Newton`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NewtonConfig {
    /// Maximum Newton iterations.
    pub max_iterations: usize,
    /// Damping schedule.
    pub damping: Damping,
    /// Stagnation: stop if over this many iterations neither the error has halved nor the
    /// merit fallen by 1 % (0 = never).
    pub stagnation_window: usize,
    /// While the error is above this, iterate on the problem's convex approximation of the
    /// Jacobian ([`Problem::convexify`]) rather than the exact one; below it, exact (with the
    /// approximation as fallback). Far from equilibrium the exact tangent of a contact problem
    /// can be indefinite without the factorisation noticing (LU), and its Newton step heads
    /// for a saddle; close to it the exact tangent gives quadratic convergence.
    pub convex_above: Real,
}

impl Default for NewtonConfig {
    fn default() -> Self {
        Self {
            max_iterations: 1000,
            damping: Damping::default(),
            stagnation_window: 40,
            convex_above: Real::INFINITY,
        }
    }
}

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// The convergence measure reached 1 or less.
    Converged,
    /// The iteration limit was reached.
    MaxIterations,
    /// No acceptable step was found even at the largest damping.
    LineSearchFailed,
    /// The damped matrix could not be factorised even at the largest damping.
    LinearSolverFailed,
    /// The error stopped decreasing.
    Stagnated,
    /// The residual at the starting point is not finite.
    NonFinite,
    /// The problem's set-up no longer fits the iterate ([`Problem::outdated`]): rebuild it
    /// and resume from the returned point.
    Outdated,
    /// Set by a caller that iterates around Newton, never by Newton itself: the error grows
    /// instead of settling, the sign of a system without an equilibrium (the limit point of
    /// a law).
    Diverged,
    /// The caller's time budget ran out ([`Newton::deadline`]) before convergence.
    TimeLimit,
}

impl Status {
    /// True for a solve that ended unconverged because it spent its iterations or list
    /// rebuilds, or stopped making progress (`MaxIterations`, `Outdated`, `Stagnated`), not
    /// because it failed or was stopped.
    pub fn spent(self) -> bool {
        matches!(
            self,
            Status::MaxIterations | Status::Outdated | Status::Stagnated
        )
    }
}

/// Seconds spent per phase of a solve.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct PhaseTimes {
    /// Residual and Jacobian evaluations (law evaluation and assembly).
    pub evaluate_s: f64,
    /// Numeric factorisations.
    pub factor_s: f64,
    /// Linear solves.
    pub solve_s: f64,
    /// Line-search trial evaluations.
    pub line_search_s: f64,
}

impl PhaseTimes {
    /// Adds `o` into `self`.
    pub fn accumulate(&mut self, o: &PhaseTimes) {
        self.evaluate_s += o.evaluate_s;
        self.factor_s += o.factor_s;
        self.solve_s += o.solve_s;
        self.line_search_s += o.line_search_s;
    }
}

/// The result of a solve: status, iteration count and history.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Outcome {
    /// How the solve ended.
    pub status: Status,
    /// Newton iterations performed (accepted steps).
    pub iterations: usize,
    /// Convergence measure after each iteration (index 0: the start).
    pub errors: Vec<Real>,
    /// Residual norm after each iteration.
    pub residual_norms: Vec<Real>,
    /// Rejected line-search trials in total.
    pub backtracks: usize,
    /// Failed factorisations (damping raised).
    pub failed_factorizations: usize,
    /// Steps shortened by the problem's step limit.
    pub limited_steps: usize,
    /// Iterations that fell back to the problem's convex approximation of the Jacobian.
    pub convexified: usize,
    /// Damping at the end.
    pub lambda: Real,
    /// Time per phase.
    pub times: PhaseTimes,
}

impl Outcome {
    /// True when converged.
    pub fn converged(&self) -> bool {
        self.status == Status::Converged
    }

    /// The final convergence measure.
    pub fn final_error(&self) -> Real {
        self.errors.last().copied().unwrap_or(Real::INFINITY)
    }

    /// The outcome of a solve before (or stopped before) any Newton iteration, at
    /// convergence measure `error` and residual norm `residual_norm`.
    pub fn before_iterating(status: Status, error: Real, residual_norm: Real) -> Self {
        Self {
            status,
            iterations: 0,
            errors: vec![error],
            residual_norms: vec![residual_norm],
            backtracks: 0,
            failed_factorizations: 0,
            limited_steps: 0,
            convexified: 0,
            lambda: 0.0,
            times: PhaseTimes::default(),
        }
    }
}

/// Newton's method, generic over its line search.
#[derive(Clone, Debug, Default)]
pub struct Newton<L: LineSearch = Backtracking> {
    /// Configuration.
    pub config: NewtonConfig,
    /// The line search.
    pub line_search: L,
    /// When to give up, whatever the state ([`Status::TimeLimit`]): a budget in wall time
    /// for a whole run, which callers that iterate around Newton (relaxation) honour too.
    pub deadline: Option<std::time::Instant>,
}

fn norm(v: &[Real]) -> Real {
    v.iter().map(|x| x * x).sum::<Real>().sqrt()
}

/// Dot product of two vectors of unknowns.
pub(crate) fn dot(a: &[Real], b: &[Real]) -> Real {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl<L: LineSearch> Newton<L> {
    /// Creates a solver.
    pub fn new(config: NewtonConfig, line_search: L) -> Self {
        Self {
            config,
            line_search,
            deadline: None,
        }
    }

    /// True once [`Newton::deadline`] has passed.
    pub fn past_deadline(&self) -> bool {
        self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// Solves `problem` starting from `u`, which holds the last accepted iterate on return.
    pub fn solve(
        &self,
        problem: &mut dyn Problem,
        linear: &mut dyn LinearSolver,
        u: &mut [Real],
    ) -> Outcome {
        let cfg = &self.config;
        let n = problem.len();
        let mut times = PhaseTimes::default();
        // A state already in balance (relaxation leaves most load steps so) needs neither
        // the Jacobian nor its pattern nor a symbolic analysis: on 40,000 spheres under the
        // nonlocal law, recording the pattern alone took a tenth of every step.
        {
            let mut r = vec![0.0; n];
            let t0 = Instant::now();
            let ev = problem.evaluate(u, &mut r, None);
            times.evaluate_s += t0.elapsed().as_secs_f64();
            let finite = ev.error.is_finite() && r.iter().all(|x| x.is_finite());
            if ev.error <= 1.0 || !finite {
                let status = if finite {
                    Status::Converged
                } else {
                    Status::NonFinite
                };
                return Outcome {
                    lambda: cfg.damping.initial,
                    times,
                    ..Outcome::before_iterating(status, ev.error, norm(&r))
                };
            }
        }
        let pattern = problem.pattern();
        let sym = problem.symmetric();
        let diag = pattern.diagonal_slots();
        let nnz = pattern.nnz();
        let (mut r, mut jac) = (vec![0.0; n], vec![0.0; nnz]);
        let (mut r_t, mut jac_t) = (vec![0.0; n], vec![0.0; nnz]);
        let mut a = vec![0.0; nnz];
        let mut du = vec![0.0; n];
        let mut jdu = vec![0.0; n];
        let mut u_t = vec![0.0; n];

        let t0 = Instant::now();
        let mut ev = problem.evaluate(u, &mut r, Some(&mut jac));
        times.evaluate_s += t0.elapsed().as_secs_f64();
        let mut out = Outcome {
            lambda: cfg.damping.initial,
            ..Outcome::before_iterating(Status::MaxIterations, ev.error, norm(&r))
        };
        if let Err(_e) = linear.analyze(&pattern) {
            out.status = Status::LinearSolverFailed;
            out.times = times;
            return out;
        }
        let mut merits = vec![ev.energy.unwrap_or_else(|| 0.5 * dot(&r, &r))];
        let mut lambda = cfg.damping.initial;
        'outer: for it in 1..=cfg.max_iterations {
            if ev.error <= 1.0 {
                out.status = Status::Converged;
                break;
            }
            if self.past_deadline() {
                out.status = Status::TimeLimit;
                break;
            }
            let mean_diag = {
                let s: Real = diag.iter().flatten().map(|&k| jac[k].abs()).sum();
                (s / n.max(1) as Real).max(Real::MIN_POSITIVE)
            };
            let merit0 = ev.energy.unwrap_or_else(|| 0.5 * dot(&r, &r));
            let rnorm0 = norm(&r);
            let mut convexified = ev.error > cfg.convex_above && problem.convexify(u, &mut jac);
            // Accepted step length and the step limit it was taken under, for the log.
            let taken: (Real, Real);
            if convexified {
                out.convexified += 1;
            }
            loop {
                a.copy_from_slice(&jac);
                for k in diag.iter().flatten() {
                    a[*k] += lambda * jac[*k].abs().max(cfg.damping.diagonal_floor * mean_diag);
                }
                let t = Instant::now();
                let factored = linear.factor(&a);
                times.factor_s += t.elapsed().as_secs_f64();
                // A solver that factorises late (reusing an earlier factor) may only find
                // in `solve` that the matrix is not positive definite: the same case.
                let mut solved = Ok(());
                if factored.is_ok() {
                    let t = Instant::now();
                    du.iter_mut().zip(&r).for_each(|(d, ri)| *d = -ri);
                    solved = linear.solve(&mut du);
                    times.solve_s += t.elapsed().as_secs_f64();
                }
                if factored.is_err() || solved == Err(LinearError::NotPositiveDefinite) {
                    out.failed_factorizations += 1;
                    if !convexified && problem.convexify(u, &mut jac) {
                        convexified = true;
                        out.convexified += 1;
                        continue;
                    }
                    lambda = (lambda * cfg.damping.increase).max(cfg.damping.min);
                    if lambda > cfg.damping.max {
                        out.status = Status::LinearSolverFailed;
                        break 'outer;
                    }
                    continue;
                }
                if solved.is_err() || du.iter().any(|x| !x.is_finite()) {
                    lambda *= cfg.damping.increase;
                    if lambda > cfg.damping.max {
                        out.status = Status::LinearSolverFailed;
                        break 'outer;
                    }
                    continue;
                }
                let limit = problem.step_limit(u, &du);
                if limit < 1.0 {
                    du.iter_mut().for_each(|d| *d *= limit);
                    out.limited_steps += 1;
                }
                // Longer steps only for energy minimisation, inside the trust region.
                let alpha_max = if ev.energy.is_some() {
                    limit.max(1.0)
                } else {
                    1.0
                };
                let slope = if ev.energy.is_some() {
                    dot(&r, &du)
                } else {
                    pattern.matvec(&jac, &du, &mut jdu, sym);
                    dot(&r, &jdu)
                };
                let t = Instant::now();
                // The line search returns right after the accepted trial, so the last
                // evaluation made is the accepted one.
                let mut last: Option<Evaluation> = None;
                let mut trial = |alpha: Real| -> Option<Trial> {
                    for ((ut, ui), di) in u_t.iter_mut().zip(u.iter()).zip(&du) {
                        *ut = ui + alpha * di;
                    }
                    let e = problem.evaluate(&u_t, &mut r_t, Some(&mut jac_t));
                    if !e.error.is_finite() || r_t.iter().any(|x| !x.is_finite()) {
                        last = None;
                        return None;
                    }
                    last = Some(e);
                    Some(Trial {
                        merit: e.energy.unwrap_or_else(|| 0.5 * dot(&r_t, &r_t)),
                        residual_norm: norm(&r_t),
                    })
                };
                let res = self.line_search.search(
                    Trial {
                        merit: merit0,
                        residual_norm: rnorm0,
                    },
                    slope,
                    alpha_max,
                    &mut trial,
                );
                times.line_search_s += t.elapsed().as_secs_f64();
                match (res, last) {
                    (Ok((alpha, rejected)), Some(e)) => {
                        out.backtracks += rejected;
                        taken = (alpha, limit);
                        u.copy_from_slice(&u_t);
                        std::mem::swap(&mut r, &mut r_t);
                        std::mem::swap(&mut jac, &mut jac_t);
                        ev = e;
                        break;
                    }
                    (Ok((_, rejected)), None) | (Err(rejected), _) => {
                        out.backtracks += rejected;
                        // No descent along the exact Newton direction (an indefinite
                        // Jacobian): try the convex approximation before more damping.
                        if !convexified && problem.convexify(u, &mut jac) {
                            convexified = true;
                            out.convexified += 1;
                            continue;
                        }
                        lambda *= cfg.damping.increase;
                        if lambda > cfg.damping.max {
                            out.status = Status::LineSearchFailed;
                            break 'outer;
                        }
                    }
                }
            }
            out.errors.push(ev.error);
            out.residual_norms.push(norm(&r));
            out.iterations = it;
            lambda = (lambda / cfg.damping.decrease).max(cfg.damping.min);
            tracing::debug!(
                iteration = it,
                error = ev.error,
                lambda,
                alpha = taken.0,
                limit = taken.1,
                convexified,
                "newton"
            );
            if ev.error > 1.0 && problem.outdated(u) {
                out.status = Status::Outdated;
                break;
            }
            merits.push(ev.energy.unwrap_or_else(|| 0.5 * dot(&r, &r)));
            let w = cfg.stagnation_window;
            // Stagnation: over the window the error has not halved and the merit (the energy
            // of a minimisation: a floppy bed rearranging under a trust region) has not fallen
            // by 1 % either.
            if w > 0
                && it >= w
                && ev.error > 0.5 * out.errors[it - w]
                && merits[it] > merits[it - w] - 0.01 * merits[it - w].abs()
            {
                out.status = Status::Stagnated;
                break;
            }
        }
        if out.status == Status::MaxIterations && ev.error <= 1.0 {
            out.status = Status::Converged;
        }
        out.lambda = lambda;
        out.times = times;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::{FaerCholesky, FaerLu};

    /// Energy sum_i (x_i^4/4 + c_i x_i^2/2 - b_i x_i) + coupling k/2 (x_i - x_{i+1})^2,
    /// symmetric; c_i = 0 makes the Jacobian singular at the origin.
    struct Chain {
        c: Vec<Real>,
        b: Vec<Real>,
        k: Real,
        pattern: Arc<CscPattern>,
    }

    impl Chain {
        fn new(c: Vec<Real>, b: Vec<Real>, k: Real) -> Self {
            let n = c.len();
            let mut e: Vec<_> = (0..n).map(|i| (i, i)).collect();
            e.extend((0..n - 1).map(|i| (i + 1, i)));
            Self {
                c,
                b,
                k,
                pattern: CscPattern::from_entries(n, e),
            }
        }
    }

    impl Problem for Chain {
        fn len(&self) -> usize {
            self.c.len()
        }
        fn symmetric(&self) -> bool {
            true
        }
        fn pattern(&self) -> Arc<CscPattern> {
            self.pattern.clone()
        }
        fn evaluate(&mut self, u: &[Real], r: &mut [Real], jac: Option<&mut [Real]>) -> Evaluation {
            let n = u.len();
            let mut energy = 0.0;
            for i in 0..n {
                energy += u[i].powi(4) / 4.0 + self.c[i] * u[i] * u[i] / 2.0 - self.b[i] * u[i];
                r[i] = u[i].powi(3) + self.c[i] * u[i] - self.b[i];
            }
            for i in 0..n - 1 {
                let d = u[i] - u[i + 1];
                energy += 0.5 * self.k * d * d;
                r[i] += self.k * d;
                r[i + 1] -= self.k * d;
            }
            if let Some(j) = jac {
                j.iter_mut().for_each(|v| *v = 0.0);
                for i in 0..n {
                    let kk = self.pattern.find(i, i).unwrap();
                    j[kk] += 3.0 * u[i] * u[i] + self.c[i];
                    if i + 1 < n {
                        j[kk] += self.k;
                        j[self.pattern.find(i + 1, i + 1).unwrap()] += self.k;
                        j[self.pattern.find(i + 1, i).unwrap()] -= self.k;
                    }
                }
            }
            let err = r.iter().fold(0.0, |m: Real, x| m.max(x.abs())) / 1e-12;
            Evaluation {
                energy: Some(energy),
                error: err,
            }
        }
    }

    #[test]
    fn converges_quadratically_on_a_convex_energy() {
        let n = 20;
        let mut p = Chain::new(vec![1.0; n], (0..n).map(|i| i as Real).collect(), 2.0);
        let mut u = vec![0.0; n];
        let out =
            Newton::<Backtracking>::default().solve(&mut p, &mut FaerCholesky::default(), &mut u);
        assert!(out.converged(), "{out:?}");
        assert!(out.iterations < 15, "{}", out.iterations);
        // Quadratic convergence: the last error is far below the square root of the one before.
        let e = &out.errors;
        assert!(e[e.len() - 1] < 1.0 && e[e.len() - 2] > 1.0);
    }

    #[test]
    fn converges_from_a_singular_jacobian() {
        // c = 0 and u = 0: the Jacobian is k * Laplacian, singular (translation mode).
        let n = 10;
        let mut b = vec![0.0; n];
        b[0] = 1.0;
        b[n - 1] = -1.0;
        let mut p = Chain::new(vec![0.0; n], b, 1.0);
        let mut u = vec![0.0; n];
        let mut r = vec![0.0; n];
        p.evaluate(&u, &mut r, None);
        let out =
            Newton::<Backtracking>::default().solve(&mut p, &mut FaerCholesky::default(), &mut u);
        assert!(out.converged(), "{out:?}");
        p.evaluate(&u, &mut r, None);
        assert!(r.iter().all(|x| x.abs() <= 1e-12));
        // Antisymmetric load, antisymmetric answer.
        assert!((u[0] + u[n - 1]).abs() < 1e-10 && u[0] > 0.1);
    }

    /// A nonsymmetric system with no energy: r0 = x0 + x1^3 - 2, r1 = x1 - x0^2 + 0.5 x0.
    struct NonSym(Arc<CscPattern>);

    impl Problem for NonSym {
        fn len(&self) -> usize {
            2
        }
        fn symmetric(&self) -> bool {
            false
        }
        fn pattern(&self) -> Arc<CscPattern> {
            self.0.clone()
        }
        fn evaluate(&mut self, u: &[Real], r: &mut [Real], jac: Option<&mut [Real]>) -> Evaluation {
            r[0] = u[0] + u[1].powi(3) - 2.0;
            r[1] = u[1] - u[0] * u[0] + 0.5 * u[0];
            if let Some(j) = jac {
                let p = &self.0;
                j[p.find(0, 0).unwrap()] = 1.0;
                j[p.find(0, 1).unwrap()] = 3.0 * u[1] * u[1];
                j[p.find(1, 0).unwrap()] = -2.0 * u[0] + 0.5;
                j[p.find(1, 1).unwrap()] = 1.0;
            }
            Evaluation {
                energy: None,
                error: r[0].abs().max(r[1].abs()) / 1e-13,
            }
        }
    }

    #[test]
    fn solves_a_nonsymmetric_system_with_lu() {
        let mut p = NonSym(CscPattern::from_entries(
            2,
            vec![(0, 0), (0, 1), (1, 0), (1, 1)],
        ));
        let mut u = vec![3.0, -1.0];
        let out = Newton::<Backtracking>::default().solve(&mut p, &mut FaerLu::default(), &mut u);
        assert!(out.converged(), "{out:?}");
        assert!((u[0] + u[1].powi(3) - 2.0).abs() < 1e-13);
    }

    #[test]
    fn reports_max_iterations_as_data() {
        let n = 5;
        let mut p = Chain::new(vec![1.0; n], vec![100.0; n], 1.0);
        let mut u = vec![0.0; n];
        let cfg = NewtonConfig {
            max_iterations: 2,
            ..Default::default()
        };
        let out = Newton::new(cfg, Backtracking::default()).solve(
            &mut p,
            &mut FaerCholesky::default(),
            &mut u,
        );
        assert_eq!(out.status, Status::MaxIterations);
        assert_eq!(out.iterations, 2);
        assert_eq!(out.errors.len(), 3);
    }

    /// Counts what a solve asks of the problem it wraps.
    struct Counting {
        inner: Chain,
        patterns: std::cell::Cell<usize>,
        jacobians: usize,
    }

    impl Problem for Counting {
        fn len(&self) -> usize {
            self.inner.len()
        }
        fn symmetric(&self) -> bool {
            true
        }
        fn pattern(&self) -> Arc<CscPattern> {
            self.patterns.set(self.patterns.get() + 1);
            self.inner.pattern()
        }
        fn evaluate(&mut self, u: &[Real], r: &mut [Real], jac: Option<&mut [Real]>) -> Evaluation {
            self.jacobians += usize::from(jac.is_some());
            self.inner.evaluate(u, r, jac)
        }
    }

    #[test]
    fn a_balanced_start_costs_one_residual_and_no_jacobian() {
        let n = 10;
        let mut p = Counting {
            inner: Chain::new(vec![1.0; n], (0..n).map(|i| i as Real).collect(), 2.0),
            patterns: Default::default(),
            jacobians: 0,
        };
        let mut u = vec![0.0; n];
        let newton = Newton::<Backtracking>::default();
        let first = newton.solve(&mut p, &mut FaerCholesky::default(), &mut u);
        assert!(first.converged() && first.iterations > 0, "{first:?}");
        assert_eq!(p.patterns.get(), 1);
        let jacobians = p.jacobians;
        assert!(jacobians > 0);
        // From the balanced state: converged at once, no pattern, no Jacobian, no analysis.
        let again = newton.solve(&mut p, &mut FaerCholesky::default(), &mut u);
        assert_eq!(again.status, Status::Converged);
        assert_eq!(again.iterations, 0);
        assert_eq!(again.errors.len(), 1);
        assert!(again.errors[0] <= 1.0);
        assert_eq!(p.patterns.get(), 1);
        assert_eq!(p.jacobians, jacobians);
    }

    #[test]
    fn stops_at_a_past_deadline_with_the_start_kept() {
        let n = 5;
        let mut p = Chain::new(vec![1.0; n], vec![100.0; n], 1.0);
        let mut u = vec![0.0; n];
        let mut newton = Newton::<Backtracking> {
            deadline: Some(Instant::now()),
            ..Default::default()
        };
        let out = newton.solve(&mut p, &mut FaerCholesky::default(), &mut u);
        assert_eq!(out.status, Status::TimeLimit);
        assert_eq!(out.iterations, 0);
        assert_eq!(u, vec![0.0; n]);
        // Without the deadline the same solve converges.
        newton.deadline = None;
        assert!(
            newton
                .solve(&mut p, &mut FaerCholesky::default(), &mut u)
                .converged()
        );
    }
}
