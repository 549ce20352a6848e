//! Per-step statistics of a granular state: forces, pressures, coordination, distributions.

#![warn(missing_docs)]
