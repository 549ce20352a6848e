//! Hertz contact law for grainpress.

#![warn(missing_docs)]
