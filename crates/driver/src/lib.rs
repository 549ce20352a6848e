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

#[cfg(test)]
mod tests {
    use grainpress_contact::{ContactPair, Counterpart, Particle, hertz_form_force};
    use grainpress_core::{Material, Real};

    use super::*;

    /// A law that declares Hertz's form (`ContactLaw::hertz_form`) is evaluated through it in
    /// the relaxation: for every registered law, the declared form gives the law's own force
    /// and stiffness bit for bit, on particle pairs of unlike sizes and materials, planes and
    /// the die's cylinder, at overlaps from round-off to a tenth of a radius.
    #[test]
    fn every_registered_law_that_declares_hertz_form_has_its_forces() {
        let mat = |e: Real, nu: Real| Material {
            young_modulus: e,
            poisson_ratio: nu,
        };
        let (m1, m2) = (mat(7e9, 0.35), mat(2.1e11, 0.45));
        let p = |radius: Real, material: Material| Particle { radius, material };
        let pairs = [
            ContactPair::new(p(1.25e-4, m1), Counterpart::Particle(p(1.25e-4, m1))),
            ContactPair::new(p(1.0e-4, m1), Counterpart::Particle(p(3.0e-4, m2))),
            ContactPair::new(p(2.0e-4, m2), Counterpart::Plane),
            ContactPair::new(p(1.25e-4, m1), Counterpart::CylinderInside { radius: 5e-3 }),
        ];
        let mut declared = 0;
        for entry in registered_laws() {
            let mut law = law_by_name(entry.name).unwrap().build().unwrap();
            law.prepare(&[m1, m2]);
            for pair in &pairs {
                let Some(c) = law.hertz_form(pair) else {
                    continue;
                };
                declared += 1;
                for h in [-1e-6, 0.0, 1e-18, 3e-12, 1e-9, 2.5e-7, 1.3e-5] {
                    let (own, form) = (law.normal_force(pair, h), hertz_form_force(c, h));
                    assert_eq!(
                        (own.force.to_bits(), own.stiffness.to_bits()),
                        (form.force.to_bits(), form.stiffness.to_bits()),
                        "law `{}` at h = {h:e}: {own:?} against its declared form {form:?}",
                        entry.name
                    );
                }
            }
        }
        assert!(declared > 0, "no registered law declares Hertz's form");
    }
}
