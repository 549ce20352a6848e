//! The grainpress command line: composes packing, law, solver, protocol and statistics from a config.

#![warn(missing_docs)]
