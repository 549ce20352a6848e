//! The mechanical system of a granular scene: unknowns, residual and Jacobian assembled from contact laws.

#![warn(missing_docs)]
