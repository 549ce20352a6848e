//! Ballistic deposition of sphere beds into a rigid die.

#![warn(missing_docs)]
