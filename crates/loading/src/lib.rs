//! Loading protocols: they move walls, ask the system for equilibrium, and decide when to
//! take statistics.
//!
//! - [`die`]: die compaction by a flat punch (physics.md 5.1), the main job;
//! - [`plates`]: one sphere between two plates, and one sphere in a closing cube of six
//!   planes (physics.md 5.2, 5.3), the single-sphere validations.

#![warn(missing_docs)]

pub mod die;
pub mod plates;

use grainpress_core::{InvalidParameter, Real};

/// A protocol could not run.
#[derive(Debug, thiserror::Error)]
pub enum LoadingError {
    /// A protocol parameter is out of range.
    #[error("protocol: {0}")]
    Config(#[source] InvalidParameter),
    /// The target density is not above the starting one.
    #[error("protocol: rho_end = {rho_end} is not above the initial relative density {rho0:.4}")]
    NothingToDo {
        /// Requested end density.
        rho_end: Real,
        /// Density of the initial bed.
        rho0: Real,
    },
    /// The step observer failed (writing outputs, ...).
    #[error("{0}")]
    Observer(String),
}
