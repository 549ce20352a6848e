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
    /// the trial point is not admissible (non-finite residual).
    fn search(
        &self,
        start: Trial,
        slope: Real,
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
}

impl Default for Backtracking {
    fn default() -> Self {
        Self {
            c1: 1e-4,
            shrink: 0.5,
            max_trials: 12,
        }
    }
}

impl LineSearch for Backtracking {
    fn search(
        &self,
        start: Trial,
        slope: Real,
        trial: &mut dyn FnMut(Real) -> Option<Trial>,
    ) -> Result<(Real, usize), usize> {
        let mut alpha = 1.0;
        for k in 0..self.max_trials {
            if let Some(t) = trial(alpha) {
                let armijo =
                    t.merit <= start.merit + self.c1 * alpha * slope.min(0.0) && slope < 0.0;
                let residual = t.residual_norm <= (1.0 - self.c1 * alpha) * start.residual_norm;
                if armijo || residual {
                    return Ok((alpha, k));
                }
            }
            alpha *= self.shrink;
        }
        Err(self.max_trials)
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
        let (alpha, rejected) = ls.search(start, -0.6, &mut f).unwrap();
        assert_eq!((alpha, rejected), (0.5, 1));
        let mut never = |_a: Real| None;
        assert_eq!(ls.search(start, -0.6, &mut never), Err(12));
    }
}
