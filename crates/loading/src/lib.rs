//! Loading protocols: die compaction, two plates, box compression.

#![warn(missing_docs)]
