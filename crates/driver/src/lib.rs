//! The grainpress driver: the command line's composition of packing, law, solver, protocol
//! and statistics from a config. Only the driver prints.

#![warn(missing_docs)]

// Name every law crate, or the linker drops their registrations silently.
use grainpress_law_hertz as _;
use grainpress_law_nonlocal as _;

pub mod config;
pub mod output;
pub mod pack;
pub mod plates;
pub mod run;

use std::fmt::Write;

use grainpress_contact::{LawSpec, registered_laws};

/// The text of `grainpress laws list`.
pub fn laws_list() -> String {
    let mut s = String::new();
    for e in registered_laws() {
        let _ = writeln!(s, "{:<10} {}", e.name, e.summary);
    }
    s
}

/// Builds the spec of a law from its name with default parameters; an unknown name is an
/// error listing the registered laws.
pub fn law_by_name(name: &str) -> anyhow::Result<Box<dyn LawSpec>> {
    #[derive(serde::Deserialize)]
    struct Doc {
        law: Box<dyn LawSpec>,
    }
    if !registered_laws().iter().any(|e| e.name == name) {
        let names: Vec<_> = registered_laws().iter().map(|e| e.name).collect();
        anyhow::bail!(
            "unknown law `{name}`; registered laws: {}",
            names.join(", ")
        );
    }
    let doc: Doc = toml::from_str(&format!("[law.{name}]\n"))?;
    Ok(doc.law)
}
