//! Geometry of a granular scene: rigid walls and neighbour search.
//!
//! This crate knows nothing about contact laws. It answers geometric questions: which
//! spheres are within a margin of each other or of a wall, and which body a sphere moving
//! along a ray hits first.

#![warn(missing_docs)]

pub mod wall;

pub use wall::{Wall, WallShape};
