//! The one place grainpress reads and writes files: packings, tables, atomic writes.

#![warn(missing_docs)]
