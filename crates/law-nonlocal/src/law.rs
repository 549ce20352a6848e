//! The registered `nonlocal` law: Hertz's force on the overlap raised by the nonlocal term,
//! h = R_i + R_j - |x_i - x_j| + gamma_ij, with gamma from physics.md (2b) and 4.4.
//!
//! Configuration:
//!
//! ```toml
//! [law.nonlocal]
//! form = "self_term"   # or "paper": the two equivalent forms of physics.md 4.4
//! scale = 1.0          # multiplier of the nonlocal terms; 0 gives Hertz exactly
//! ```
//!
//! The cross kernel k(theta, nu) and the self term s(a/R, nu) are tabulated once per
//! Poisson ratio when a scene is set up ([`ContactLaw::prepare`]).

use std::sync::{Arc, RwLock};

use grainpress_contact::{
    ContactLaw, ContactPair, Coupling, Influence, LawEntry, LawError, LawSpec, NonlocalCoupling,
    NonlocalForm, NormalForce, Particle, hertz_coefficient, hertz_contact_radius, hertz_energy,
    hertz_force,
};
use grainpress_core::{InvalidParameter, Material, Real};
use serde::{Deserialize, Serialize};

use crate::kernel::CrossKernel;
use crate::self_term::{A_OVER_R_MAX, A_OVER_R_MIN, SelfTerm};

fn default_scale() -> Real {
    1.0
}

fn default_form() -> NonlocalForm {
    NonlocalForm::SelfTerm
}

/// Configuration of the nonlocal law: `[law.nonlocal]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NonlocalSpec {
    /// Which of the two equivalent forms of the equations to solve.
    #[serde(default = "default_form")]
    pub form: NonlocalForm,
    /// Multiplier of the nonlocal terms (1 = the law, 0 = Hertz).
    #[serde(default = "default_scale")]
    pub scale: Real,
}

impl Default for NonlocalSpec {
    fn default() -> Self {
        Self {
            form: default_form(),
            scale: default_scale(),
        }
    }
}

#[typetag::serde(name = "nonlocal")]
impl LawSpec for NonlocalSpec {
    fn validate(&self) -> Result<(), LawError> {
        if !(self.scale.is_finite() && (0.0..=10.0).contains(&self.scale)) {
            return Err(LawError::Invalid {
                law: "nonlocal",
                source: InvalidParameter::new("scale", self.scale, "expected 0 <= scale <= 10"),
            });
        }
        Ok(())
    }

    fn build(&self) -> Result<Box<dyn ContactLaw>, LawError> {
        self.validate()?;
        Ok(Box::new(Nonlocal::new(self.form, self.scale)))
    }
}

inventory::submit! {
    LawEntry {
        name: "nonlocal",
        summary: "Gonzalez–Cuitiño nonlocal contact formulation",
        example: "[law.nonlocal]\nform = \"self_term\"\nscale = 1.0\n",
    }
}

/// The tables of one Poisson ratio.
#[derive(Debug)]
struct Tables {
    nu: Real,
    kernel: CrossKernel,
    self_term: SelfTerm,
    /// [`NonlocalCoupling::influence_bound`].
    bound: Real,
}

impl Tables {
    fn new(nu: Real) -> Self {
        let kernel = CrossKernel::new(nu);
        let self_term = SelfTerm::new(nu);
        let bound = influence_bound(&kernel, &self_term);
        Self {
            nu,
            kernel,
            self_term,
            bound,
        }
    }
}

/// max |k| + max |s| over the tabulated ranges (both clamp outside them), from 4,001 samples
/// of each, uniform in cos theta and in ln(a/R), with a 10 % margin: both functions are
/// smooth on their ranges and k's only steep part, towards its clamp, is monotone, so the
/// samples miss the maximum by far less than the margin.
fn influence_bound(kernel: &CrossKernel, self_term: &SelfTerm) -> Real {
    const SAMPLES: usize = 4000;
    let sampled_max = |lo: Real, hi: Real, f: &dyn Fn(Real) -> Real| {
        (0..=SAMPLES)
            .map(|i| f(lo + (hi - lo) * i as Real / SAMPLES as Real).abs())
            .fold(0.0, Real::max)
    };
    let k_max = sampled_max(-1.0, kernel.cos_theta_max(), &|c| kernel.eval(c).k);
    let s_max = sampled_max(A_OVER_R_MIN.ln(), A_OVER_R_MAX.ln(), &|v| {
        self_term.eval(v.exp()).s
    });
    1.1 * (k_max + s_max)
}

/// The runtime nonlocal law.
#[derive(Debug)]
pub struct Nonlocal {
    form: NonlocalForm,
    scale: Real,
    /// Tables built by [`ContactLaw::prepare`]: looked up without a lock on every kernel
    /// evaluation.
    prepared: Vec<Arc<Tables>>,
    /// Tables of materials met without `prepare` (built on first use).
    tables: RwLock<Vec<Arc<Tables>>>,
}

impl Nonlocal {
    /// A law with the given form and scale (tables are built on first use or in `prepare`).
    pub fn new(form: NonlocalForm, scale: Real) -> Self {
        Self {
            form,
            scale,
            prepared: Vec::new(),
            tables: Default::default(),
        }
    }

    /// Calls `f` with the tables of Poisson ratio `nu`.
    #[inline]
    fn with_tables<T>(&self, nu: Real, f: impl FnOnce(&Tables) -> T) -> T {
        match self.prepared.iter().find(|t| t.nu == nu) {
            Some(t) => f(t),
            None => f(&self.tables(nu)),
        }
    }

    fn tables(&self, nu: Real) -> Arc<Tables> {
        if let Ok(t) = self.tables.read()
            && let Some(found) = t.iter().find(|t| t.nu == nu)
        {
            return found.clone();
        }
        let built = Arc::new(Tables::new(nu));
        match self.tables.write() {
            Ok(mut t) => {
                if let Some(found) = t.iter().find(|t| t.nu == nu) {
                    return found.clone();
                }
                t.push(built.clone());
                built
            }
            Err(_) => built,
        }
    }
}

impl ContactLaw for Nonlocal {
    fn name(&self) -> &'static str {
        "nonlocal"
    }

    fn coupling(&self) -> Coupling {
        Coupling::PerParticle
    }

    fn normal_force(&self, pair: &ContactPair, h: Real) -> NormalForce {
        hertz_force(pair, h)
    }

    /// Hertz's, as `normal_force`: the overlap the solver hands it is already raised by the
    /// gammas.
    fn hertz_form(&self, pair: &ContactPair) -> Option<Real> {
        Some(hertz_coefficient(pair))
    }

    /// The coupled law has no energy (the gammas follow the forces), but its pairwise part is
    /// Hertz's on the raised overlap, whose energy the positions minimise at held gammas.
    fn energy(&self, pair: &ContactPair, h: Real) -> Option<Real> {
        Some(hertz_energy(pair, h))
    }

    fn contact_radius(&self, pair: &ContactPair, h: Real) -> (Real, Real) {
        hertz_contact_radius(pair, h)
    }

    fn nonlocal(&self) -> Option<&dyn NonlocalCoupling> {
        Some(self)
    }

    fn prepare(&mut self, materials: &[Material]) {
        for m in materials {
            let t = self.tables(m.poisson_ratio);
            if !self.prepared.iter().any(|p| p.nu == t.nu) {
                self.prepared.push(t);
            }
        }
    }
}

impl NonlocalCoupling for Nonlocal {
    fn cross(&self, particle: &Particle, cos_theta: Real) -> Influence {
        let k = self.with_tables(particle.material.poisson_ratio, |t| {
            t.kernel.eval(cos_theta)
        });
        Influence {
            value: k.k,
            derivative: k.dk_dcos,
            clamped: k.clamped,
        }
    }

    fn cross_value(&self, particle: &Particle, cos_theta: Real) -> (Real, bool) {
        self.with_tables(particle.material.poisson_ratio, |t| {
            t.kernel.value(cos_theta)
        })
    }

    fn self_term(&self, particle: &Particle, a_over_r: Real) -> Influence {
        let s = self.with_tables(particle.material.poisson_ratio, |t| {
            t.self_term.eval(a_over_r)
        });
        Influence {
            value: s.s,
            derivative: s.ds_da,
            clamped: s.clamped,
        }
    }

    fn form(&self) -> NonlocalForm {
        self.form
    }

    fn influence_bound(&self, particle: &Particle) -> Real {
        self.with_tables(particle.material.poisson_ratio, |t| t.bound)
    }

    fn scale(&self) -> Real {
        self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bound holds everywhere (dense samples other than its own, beyond both clamps)
    /// and is not loose by more than its margin.
    #[test]
    fn influence_bound_covers_kernel_and_self_term() {
        for nu in [0.0, 0.35, 0.45, 0.5] {
            let law = Nonlocal::new(NonlocalForm::Paper, 1.0);
            let p = Particle {
                radius: 1e-4,
                material: Material {
                    young_modulus: 7e9,
                    poisson_ratio: nu,
                },
            };
            let bound = law.influence_bound(&p);
            let k_max = (0..=99_991)
                .map(|i| law.cross(&p, -1.0 + 2.0 * i as Real / 99_991.0).value.abs())
                .fold(0.0, Real::max);
            let s_max = (0..=9_973)
                .map(|i| {
                    let a = 1e-3 * (1e3 as Real).powf(i as Real / 9_973.0);
                    law.self_term(&p, a).value.abs()
                })
                .fold(0.0, Real::max);
            assert!(bound.is_finite(), "nu {nu}");
            assert!(
                bound >= k_max + s_max,
                "nu {nu}: {bound} < {k_max} + {s_max}"
            );
            assert!(bound <= 1.11 * (k_max + s_max), "nu {nu}: {bound}");
        }
    }
}
