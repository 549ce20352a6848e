//! End-to-end tests of the grainpress command line (filled as the driver grows).
