//! Line searches for Newton's method.
//!
//! A line search is handed the merit at the current point, its slope along the Newton
//! direction, and a function that evaluates a trial step. [`Backtracking`] halves the step
//! until the Armijo condition holds on the merit, or the residual norm has decreased
//! sufficiently; the second test keeps quadratic convergence once the energy differences
//! drop below round-off.

use grainpress_core::Real;
use serde::{Deserialize, Serialize};

/// What a trial step evaluated to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trial {
    /// Merit (energy, or half the squared residual norm).
    pub merit: Real,
    /// Euclidean norm of the residual.
    pub residual_norm: Real,
}

/// A line search strategy.
pub trait LineSearch: std::fmt::Debug + Send + Sync {
    /// Returns the accepted step length and the number of rejected trials, or `None` (with
    /// the trials made) when no acceptable step was found. `trial(alpha)` returns `None` when
    /// the trial point is not admissible (non-finite residual). The last trial evaluated is
    /// the accepted one. `alpha_max >= 1` allows steps longer than the full Newton step
    /// (an energy minimisation whose Newton steps fall short, see [`Backtracking::expand`]).
    fn search(
        &self,
        start: Trial,
        slope: Real,
        alpha_max: Real,
        trial: &mut dyn FnMut(Real) -> Option<Trial>,
    ) -> Result<(Real, usize), usize>;
}

/// Backtracking (Armijo) line search.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Backtracking {
    /// Sufficient-decrease constant c1 of the Armijo condition.
    pub c1: Real,
    /// Factor applied to the step after each rejection.
    pub shrink: Real,
    /// Maximum number of trials.
    pub max_trials: usize,
    /// Factor by which an accepted full step is lengthened while the merit keeps falling
    /// (up to `alpha_max`; 1 disables). Newton steps on Hertz contacts that are opening fall
    /// short by a factor 3 (the force vanishes like h^(3/2)), so below jamming, where most
    /// loaded contacts open, lengthening saves most iterations.
    pub expand: Real,
}

impl Default for Backtracking {
    fn default() -> Self {
        Self {
            c1: 1e-4,
            shrink: 0.5,
            max_trials: 12,
            expand: 1.5,
        }
    }
}

impl LineSearch for Backtracking {
    fn search(
        &self,
        start: Trial,
        slope: Real,
        alpha_max: Real,
        trial: &mut dyn FnMut(Real) -> Option<Trial>,
    ) -> Result<(Real, usize), usize> {
        let mut alpha = 1.0;
        for k in 0..self.max_trials {
            if let Some(t) = trial(alpha) {
                let armijo =
                    t.merit <= start.merit + self.c1 * alpha * slope.min(0.0) && slope < 0.0;
                if armijo && k == 0 && self.expand > 1.0 && alpha_max > 1.0 {
                    return Ok(self.lengthen(t, alpha_max, trial));
                }
                // The residual test applies only where the merit has not risen beyond its
                // round-off, so that an energy is never traded for a smaller residual.
                let flat = t.merit <= start.merit + 1e-12 * start.merit.abs();
                let residual =
                    flat && t.residual_norm <= (1.0 - self.c1 * alpha) * start.residual_norm;
                if armijo || residual {
                    return Ok((alpha, k));
                }
            }
            alpha *= self.shrink;
        }
        Err(self.max_trials)
    }
}

impl Backtracking {
    /// After an accepted full step: lengthens it by `expand` while the merit keeps falling
    /// and `alpha <= alpha_max`; re-evaluates the best step if a longer one was worse, so the
    /// last trial is the accepted one. Returns (alpha, 0).
    fn lengthen(
        &self,
        first: Trial,
        alpha_max: Real,
        trial: &mut dyn FnMut(Real) -> Option<Trial>,
    ) -> (Real, usize) {
        let (mut best, mut best_merit) = (1.0, first.merit);
        loop {
            let next = (best * self.expand).min(alpha_max);
            if next <= best {
                return (best, 0);
            }
            match trial(next) {
                Some(t) if t.merit < best_merit => {
                    best = next;
                    best_merit = t.merit;
                }
                _ => {
                    trial(best);
                    return (best, 0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backtracking_halves_until_armijo() {
        // merit(alpha) = (alpha - 0.3)^2 from 0.09, slope -0.6.
        let ls = Backtracking::default();
        let start = Trial {
            merit: 0.09,
            residual_norm: 1.0,
        };
        let mut f = |a: Real| {
            Some(Trial {
                merit: (a - 0.3) * (a - 0.3),
                residual_norm: 1.0,
            })
        };
        let (alpha, rejected) = ls.search(start, -0.6, 4.0, &mut f).unwrap();
        assert_eq!((alpha, rejected), (0.5, 1));
        let mut never = |_a: Real| None;
        assert_eq!(ls.search(start, -0.6, 4.0, &mut never), Err(12));
    }

    #[test]
    fn lengthens_a_short_step_up_to_the_limit_and_ends_on_the_best() {
        // merit(alpha) = (alpha - 3)^2: the full step falls short by a factor 3 (an opening
        // Hertz contact). Trials 1, 1.5, 2.25, 3.375, 5.0625 (worse), then 3.375 again.
        let ls = Backtracking::default();
        let start = Trial {
            merit: 9.0,
            residual_norm: 1.0,
        };
        let mut seen = Vec::new();
        let mut f = |a: Real| {
            seen.push(a);
            Some(Trial {
                merit: (a - 3.0) * (a - 3.0),
                residual_norm: 1.0,
            })
        };
        let (alpha, _) = ls.search(start, -6.0, 10.0, &mut f).unwrap();
        assert_eq!(alpha, 3.375);
        assert_eq!(seen, vec![1.0, 1.5, 2.25, 3.375, 5.0625, 3.375]);
        // With alpha_max = 1 the full step stands.
        let mut g = |a: Real| {
            Some(Trial {
                merit: (a - 3.0) * (a - 3.0),
                residual_norm: 1.0,
            })
        };
        assert_eq!(ls.search(start, -6.0, 1.0, &mut g).unwrap(), (1.0, 0));
    }
}
