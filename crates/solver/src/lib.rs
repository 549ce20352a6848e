//! The nonlinear solver of grainpress: Newton with line search over sparse Jacobians.
//!
//! The solver sees residuals and sparse Jacobians, never particles. A [`Problem`] supplies
//! r(u) and J(u) on a fixed [`CscPattern`]; a [`LinearSolver`] factorises (faer's sparse
//! Cholesky or LU, that Cholesky factor reused across matrices as the preconditioner of
//! conjugate gradients, block-Jacobi conjugate gradients, or GMRES preconditioned by the
//! Cholesky factor of the position block for the coupled systems; a multigrid solver fits
//! the same trait); [`Newton`]
//! iterates with Levenberg-Marquardt damping and a [`LineSearch`], and returns an
//! [`Outcome`] whatever happens.

#![warn(missing_docs)]

pub mod cg;
pub mod gmres;
pub mod line_search;
pub mod linear;
pub mod newton;
pub mod ordering;
pub mod reuse;
pub mod sparse;

pub use cg::{BlockJacobiCg, CgConfig};
pub use gmres::{BlockGmres, GmresConfig};
pub use line_search::{Backtracking, LineSearch, Trial};
pub use linear::{
    FaerCholesky, FaerLu, LinearCounters, LinearError, LinearSolver, LinearSolvers, Pruned,
};
pub use newton::{Damping, Evaluation, Newton, NewtonConfig, Outcome, PhaseTimes, Problem, Status};
pub use ordering::NodeGeometry;
pub use reuse::{ReuseConfig, ReusedCholesky};
pub use sparse::CscPattern;
