//! The Hertz contact law: P = nH h^(3/2), nH = (4/3) E* sqrt(R*).
//!
//! Classical Hertz theory of two elastic half-spaces in frictionless contact (physics.md 3):
//! sphere-sphere, sphere-plane and sphere inside a cylinder, with the effective radius and
//! modulus of [`ContactPair`]. It derives from the energy (2/5) nH h^(5/2), so the solver may
//! minimise energy. Cost: a square root per contact evaluation.
//!
//! Configuration: `[law.hertz]` (no parameters).

#![warn(missing_docs)]

use grainpress_contact::{
    ContactLaw, ContactPair, LawEntry, LawError, LawSpec, NormalForce, hertz_coefficient,
    hertz_contact_radius, hertz_energy, hertz_force,
};
use grainpress_core::Real;
use serde::{Deserialize, Serialize};

/// Configuration of the Hertz law: `[law.hertz]`, no parameters.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HertzSpec {}

#[typetag::serde(name = "hertz")]
impl LawSpec for HertzSpec {
    fn validate(&self) -> Result<(), LawError> {
        Ok(())
    }

    fn build(&self) -> Result<Box<dyn ContactLaw>, LawError> {
        self.validate()?;
        Ok(Box::new(Hertz))
    }
}

inventory::submit! {
    LawEntry {
        name: "hertz",
        summary: "Hertz theory: P = (4/3) E* sqrt(R*) h^(3/2), frictionless, pairwise",
        example: "[law.hertz]\n",
    }
}

/// The runtime Hertz law.
#[derive(Clone, Copy, Debug, Default)]
pub struct Hertz;

impl ContactLaw for Hertz {
    fn name(&self) -> &'static str {
        "hertz"
    }

    fn normal_force(&self, pair: &ContactPair, h: Real) -> NormalForce {
        hertz_force(pair, h)
    }

    fn hertz_form(&self, pair: &ContactPair) -> Option<Real> {
        Some(hertz_coefficient(pair))
    }

    fn energy(&self, pair: &ContactPair, h: Real) -> Option<Real> {
        Some(hertz_energy(pair, h))
    }

    fn contact_radius(&self, pair: &ContactPair, h: Real) -> (Real, Real) {
        hertz_contact_radius(pair, h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grainpress_contact::{Counterpart, Particle};
    use grainpress_core::Material;
    use proptest::prelude::*;

    fn pair(ra: Real, rb: Option<Real>, nu: Real) -> ContactPair {
        let m = Material {
            young_modulus: 7e9,
            poisson_ratio: nu,
        };
        let a = Particle {
            radius: ra,
            material: m,
        };
        let b = match rb {
            Some(r) => Counterpart::Particle(Particle {
                radius: r,
                material: m,
            }),
            None => Counterpart::Plane,
        };
        ContactPair::new(a, b)
    }

    #[test]
    fn two_equal_spheres_closed_form() {
        // Two spheres R, E, nu: E* = E/(2(1-nu^2)), R* = R/2, P = (4/3) E* sqrt(R*) h^1.5.
        let (r, nu, h) = (1.25e-4, 0.35, 1e-6);
        let p = Hertz.normal_force(&pair(r, Some(r), nu), h).force;
        let es = 7e9 / (2.0 * (1.0 - nu * nu));
        let expect = 4.0 / 3.0 * es * (r / 2.0).sqrt() * h.powf(1.5);
        assert!((p - expect).abs() <= 1e-13 * expect);
    }

    #[test]
    fn open_contact_carries_nothing() {
        let p = pair(1e-4, None, 0.3);
        assert_eq!(Hertz.normal_force(&p, -1e-9), NormalForce::default());
        assert_eq!(Hertz.energy(&p, 0.0), Some(0.0));
        assert_eq!(Hertz.contact_radius(&p, 0.0).0, 0.0);
    }

    #[test]
    fn spec_round_trips_through_toml_and_rejects_unknown_fields() {
        #[derive(Deserialize)]
        struct Doc {
            law: Box<dyn LawSpec>,
        }
        let doc: Doc = toml::from_str("[law.hertz]\n").unwrap();
        assert!(doc.law.build().is_ok());
        let err = toml::from_str::<Doc>("[law.hertz]\nstiffness = 2\n")
            .err()
            .unwrap();
        assert!(err.to_string().contains("stiffness"), "{err}");
    }

    proptest! {
        #[test]
        fn stiffness_and_force_match_energy_derivatives(
            h in 1e-9f64..1e-5, ra in 5e-5f64..2e-4, rb in 5e-5f64..2e-4, nu in 0.0f64..0.5,
        ) {
            let p = pair(ra, Some(rb), nu);
            let d = 1e-4 * h;
            let e = |x| Hertz.energy(&p, x).unwrap();
            let f = |x| Hertz.normal_force(&p, x).force;
            let fd_force = (e(h + d) - e(h - d)) / (2.0 * d);
            let fd_stiff = (f(h + d) - f(h - d)) / (2.0 * d);
            let nf = Hertz.normal_force(&p, h);
            prop_assert!((fd_force - nf.force).abs() <= 1e-6 * nf.force);
            prop_assert!((fd_stiff - nf.stiffness).abs() <= 1e-6 * nf.stiffness);
            let (a, da) = Hertz.contact_radius(&p, h);
            let fd_a = (Hertz.contact_radius(&p, h + d).0 - Hertz.contact_radius(&p, h - d).0) / (2.0 * d);
            prop_assert!((a * a - p.effective_radius() * h).abs() <= 1e-12 * a * a);
            prop_assert!((fd_a - da).abs() <= 1e-6 * da);
        }
    }
}
