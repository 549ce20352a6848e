//! Ballistic deposition of sphere beds into a rigid die (section 7 of physics.md).
//!
//! Spheres are dropped one at a time at a uniformly random position over the die, fall
//! vertically to the first contact, roll by steepest descent over the bodies they touch and
//! freeze once stable: on the floor, or on three supports with the centre above their
//! triangle ([`roll`] has the rules and their numerics). The bed is overlap-free by
//! construction and bitwise reproducible from its seed. [`analysis`] measures it: height,
//! relative density, bulk packing fraction and the near-wall profile.
//!
//! Spheres are weightless in the mechanics; gravity (along -z) only orders the geometry of
//! the deposition.

#![warn(missing_docs)]

pub mod analysis;
pub mod config;
mod deposit;
pub mod radii;
pub mod roll;

pub use analysis::{
    BulkRegion, ProfileBin, bed_height, bulk_packing_fraction, bulk_region, radial_profile,
    relative_density,
};
pub use config::{DepositionConfig, DistributionKind, RadiusDistribution, RadiusSpec};
pub use deposit::{DepositionStats, Packing, deposit};

use grainpress_core::InvalidParameter;

/// Why a deposition or a measurement failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PackingError {
    /// A configuration field is out of range; the message names field and value.
    #[error("invalid deposition configuration: {0}")]
    Config(#[from] InvalidParameter),
    /// Radii could not be drawn from the distribution.
    #[error("cannot draw the radius of sphere {index}: {message}")]
    Sampling {
        /// Index of the sphere being drawn.
        index: usize,
        /// What went wrong.
        message: String,
    },
    /// A settled sphere could not be stored (non-finite position).
    #[error("sphere {sphere} could not be frozen: {source}")]
    Geometry {
        /// Index of the sphere.
        sphere: usize,
        /// The geometric error.
        #[source]
        source: grainpress_geom::GeomError,
    },
    /// A measurement does not apply to this bed.
    #[error("cannot measure the bed: {message}")]
    Analysis {
        /// What is wrong, as a sentence.
        message: String,
    },
}
