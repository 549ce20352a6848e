//! The Gonzalez–Cuitiño nonlocal contact law for grainpress (physics.md 2 and 4).
//!
//! [`law`] registers `nonlocal`; [`kernel`] and [`self_term`] evaluate the cross kernel
//! k(theta, nu) and the self term s(a/R, nu) of a free elastic sphere; [`modes`] holds the
//! sphere's Legendre modes.

#![warn(missing_docs)]

pub mod kernel;
pub mod law;
pub mod modes;
pub mod self_term;

pub use law::{Nonlocal, NonlocalSpec};
