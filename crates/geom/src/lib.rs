//! Geometry of a granular scene: rigid walls and neighbour search.
//!
//! This crate knows nothing about contact laws. It answers geometric questions: which
//! spheres are within a margin of each other or of a wall ([`NeighbourSearch`]), and which
//! body a sphere moving along a ray hits first ([`FrozenSpheres`], used by deposition).

#![warn(missing_docs)]

pub mod frozen;
pub mod neighbour;
pub mod wall;

pub use frozen::{Body, FrozenSpheres, Hit};
pub use neighbour::{NeighbourSearch, sphere_pairs_brute_force};
pub use wall::{Wall, WallShape};

use grainpress_core::{Real, Vec3};

/// A geometric input that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// A sphere with a non-finite centre or a radius that is not finite and positive.
    #[error(
        "sphere {index} has centre {center:?} and radius {radius}: the centre must be finite and the radius finite and > 0"
    )]
    InvalidSphere {
        /// Index the sphere would have had.
        index: usize,
        /// Its centre.
        center: Vec3,
        /// Its radius.
        radius: Real,
    },
    /// More spheres than a `u32` index can address.
    #[error("{count} spheres is more than the 2^32 - 1 a sphere index can address")]
    TooManySpheres {
        /// Number of spheres already stored.
        count: usize,
    },
}
