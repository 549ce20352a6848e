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
    NonlocalForm, NormalForce, Particle, hertz_contact_radius, hertz_force,
};
use grainpress_core::{InvalidParameter, Material, Real};
use serde::{Deserialize, Serialize};

use crate::kernel::CrossKernel;
use crate::self_term::SelfTerm;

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
        let built = Arc::new(Tables {
            nu,
            kernel: CrossKernel::new(nu),
            self_term: SelfTerm::new(nu),
        });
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

    fn energy(&self, _pair: &ContactPair, _h: Real) -> Option<Real> {
        None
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

    fn scale(&self) -> Real {
        self.scale
    }
}
