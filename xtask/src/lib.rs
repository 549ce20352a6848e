//! Project automation behind `cargo xtask`: the physics validation (plate datasets against
//! every registered law, and the error-against-run-time study of die compaction) and the CI
//! test sequence. The binary only parses arguments and prints; the work lives here so tests
//! can call it.

#![warn(missing_docs)]

// Name every law crate through the driver, so their registrations are linked.
pub use grainpress_driver::law_by_name;

pub mod bench;
pub mod dataset;
pub mod die;
pub mod forces;
pub mod plates;
pub mod plot;
pub mod svg;
pub mod table;

use std::path::{Path, PathBuf};

/// The workspace root (the folder above `xtask/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask sits in the workspace")
        .to_path_buf()
}
