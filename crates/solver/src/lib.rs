//! Newton solver with line search and sparse linear solvers (faer) for grainpress.

#![warn(missing_docs)]
