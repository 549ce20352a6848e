//! The contact-law registry of grainpress.
//!
//! A contact law turns the overlap `h` of two bodies into a normal force. Laws live in their
//! own crates and plug in through two registries, as YADE functors and LAMMPS styles do:
//!
//! - a [`LawSpec`] is the configuration of a law (`[law.hertz]` in a config file), tagged
//!   through `typetag`, validated, and built into the runtime [`ContactLaw`];
//! - a [`LawEntry`] submitted through `inventory` names the law, summarises it in a line and
//!   gives an example configuration, so that `grainpress laws list` can enumerate the laws.
//!
//! Laws see bodies as radii, materials and wall curvatures ([`ContactPair`]); they never see
//! positions, neighbour search or parry3d. A pairwise law ([`Coupling::Pairwise`]) is a
//! function of one contact's overlap. A per-particle law ([`Coupling::PerParticle`]) adds one
//! unknown per contact (the nonlocal term `gamma`, which raises the overlap) and one equation
//! per contact coupling all contacts of both particles ([`NonlocalCoupling`]); the assembler
//! widens the system only for such laws.

#![warn(missing_docs)]

use std::fmt::Debug;

use grainpress_core::{InvalidParameter, Material, Real};

/// One side of a contact that is a particle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Particle {
    /// Radius, in metres.
    pub radius: Real,
    /// Elastic material.
    pub material: Material,
}

/// What a particle touches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Counterpart {
    /// Another particle.
    Particle(Particle),
    /// A rigid plane.
    Plane,
    /// The inside of a rigid cylinder of the given radius, in metres.
    CylinderInside {
        /// Cylinder radius.
        radius: Real,
    },
}

/// The static description of a contact between particle `a` and a counterpart `b`, with the
/// effective properties every law needs computed once, when the pair is made (a force
/// evaluation in the relaxation's inner loop would otherwise redo their divisions and
/// square roots for every contact at every iteration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPair {
    a: Particle,
    b: Counterpart,
    modulus: Real,
    radius: Real,
    hertz: Real,
}

impl ContactPair {
    /// The pair of particle `a` and counterpart `b`.
    pub fn new(a: Particle, b: Counterpart) -> Self {
        let ca = 1.0 / a.material.plane_strain_modulus();
        let modulus = match b {
            Counterpart::Particle(b) => 1.0 / (ca + 1.0 / b.material.plane_strain_modulus()),
            Counterpart::Plane | Counterpart::CylinderInside { .. } => 1.0 / ca,
        };
        let ra = a.radius;
        let radius = match b {
            Counterpart::Particle(b) => ra * b.radius / (ra + b.radius),
            Counterpart::Plane => ra,
            Counterpart::CylinderInside { radius } => (ra * ra * radius / (radius - ra)).sqrt(),
        };
        Self {
            a,
            b,
            modulus,
            radius,
            hertz: 4.0 / 3.0 * modulus * radius.sqrt(),
        }
    }

    /// The particle on the first side.
    pub fn a(&self) -> &Particle {
        &self.a
    }

    /// What it touches.
    pub fn b(&self) -> &Counterpart {
        &self.b
    }

    /// Effective modulus E* of the pair: 1/E* = (1-nu_a^2)/E_a + (1-nu_b^2)/E_b, with rigid
    /// walls contributing nothing.
    pub fn effective_modulus(&self) -> Real {
        self.modulus
    }

    /// Effective radius R* of the pair (physics.md 3): 1/R* = 1/R_a + 1/R_b for two spheres,
    /// R_a on a plane, and for a sphere inside a cylinder of radius R_d the documented
    /// equivalent radius sqrt(R_a * R_a R_d / (R_d - R_a)) (geometric mean of the principal
    /// relative radii; within about 1 % of Hertz's elliptical solution at R_d = 40 R_a).
    pub fn effective_radius(&self) -> Real {
        self.radius
    }

    /// The Hertz coefficient nH = (4/3) E* sqrt(R*).
    pub fn hertz_coefficient(&self) -> Real {
        self.hertz
    }
}

/// Normal force of a contact and its derivative with respect to the overlap.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NormalForce {
    /// Compressive normal force P >= 0, in newtons.
    pub force: Real,
    /// dP/dh, in newtons per metre.
    pub stiffness: Real,
}

/// How a law couples the contacts of a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Coupling {
    /// The force of a contact depends on that contact's overlap only.
    Pairwise,
    /// The force of a contact depends on every contact of both particles, through one extra
    /// unknown per contact (see [`NonlocalCoupling`]).
    PerParticle,
}

/// Which of the two equivalent forms of the nonlocal equations (physics.md 4.4) to solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NonlocalForm {
    /// gamma_ij = sum_{k != j} P_ik k(theta)/(E R) + P_ij s(a_ij/R)/(E R) + (j's side).
    SelfTerm,
    /// The paper's form (2b): gamma_ij = sum_{k != j} P_ik [k(theta) - s(a_ij/R) cos theta]/(E R)
    /// + (j's side); the self part rewritten through the equilibrium of the particle.
    Paper,
}

/// Value and derivative of an influence function.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Influence {
    /// The value.
    pub value: Real,
    /// Its derivative with respect to the argument.
    pub derivative: Real,
    /// True when the argument was outside the function's range and was clamped.
    pub clamped: bool,
}

/// The many-body part of a [`Coupling::PerParticle`] law.
///
/// Each contact c carries an unknown gamma_c that adds to its overlap, h_c = h_geom + gamma_c,
/// and one equation. For every particle side p of c (walls have none), with the other contacts
/// k of p at angle theta_ck (at the centre of p, between the directions to the contacts):
///
/// ```text
/// gamma_c = sum_p scale/(E_p R_p) [ sum_{k != c} P_k W_p(cos theta_ck) + P_c S_p(a_c/R_p) ]   (self_term form)
/// gamma_c = sum_p scale/(E_p R_p) [ sum_{k != c} P_k (W_p(cos theta_ck) - S_p(a_c/R_p) cos theta_ck) ]  (paper form)
/// ```
pub trait NonlocalCoupling: Send + Sync + Debug {
    /// Cross influence W(cos theta) of a force on the particle, and dW/d(cos theta).
    fn cross(&self, particle: &Particle, cos_theta: Real) -> Influence;
    /// W(cos theta) alone and whether it was clamped, without the derivative: what a
    /// residual needs (the same values as [`NonlocalCoupling::cross`]'s). Default: through
    /// `cross`.
    fn cross_value(&self, particle: &Particle, cos_theta: Real) -> (Real, bool) {
        let w = self.cross(particle, cos_theta);
        (w.value, w.clamped)
    }
    /// Self influence S(a/R) and dS/d(a/R).
    fn self_term(&self, particle: &Particle, a_over_r: Real) -> Influence;
    /// The form of the equations to solve.
    fn form(&self) -> NonlocalForm;
    /// Multiplier on all nonlocal terms (1 = the law; 0 = Hertz exactly).
    fn scale(&self) -> Real;
    /// An upper bound of |W(cos theta)| + |S(a/R)| over every angle and contact radius, for
    /// this particle's material: a contact's nonlocal term is then at most
    /// `scale * bound / (E R)` times the summed force on each of its particles, which tells
    /// the solver which open candidates no nonlocal term can close. Default: no bound (every
    /// candidate is evaluated).
    fn influence_bound(&self, particle: &Particle) -> Real {
        let _ = particle;
        Real::INFINITY
    }
}

/// A runtime contact law.
///
/// Force, stiffness and energy come from one code path per law so that what is solved and
/// what is reported cannot disagree.
pub trait ContactLaw: Send + Sync + Debug {
    /// The registered name (`hertz`, `nonlocal`, ...).
    fn name(&self) -> &'static str;

    /// How this law couples contacts.
    fn coupling(&self) -> Coupling {
        Coupling::Pairwise
    }

    /// Normal force and stiffness at overlap `h` (metres; `h <= 0` is an open contact).
    fn normal_force(&self, pair: &ContactPair, h: Real) -> NormalForce;

    /// The pair's Hertz coefficient `c`, if this law's normal force is Hertz's form
    /// P = c h^(3/2) with `c` a constant of the pair: then `normal_force(pair, h)` must equal
    /// [`hertz_form_force`]`(c, h)` bit for bit (the driver's test checks every registered
    /// law on sample pairs). The loops that evaluate every contact many times over (the
    /// relaxation) keep one number per candidate and evaluate that form inline, instead of
    /// calling the law through its trait object and reading the whole pair. A law of any
    /// other form keeps `None`.
    fn hertz_form(&self, pair: &ContactPair) -> Option<Real> {
        let _ = pair;
        None
    }

    /// Stored energy at overlap `h`, if the law derives from one (then `normal_force` is its
    /// derivative and the solver can minimise energy). For a per-particle law, the energy of
    /// its pairwise part at the overlap given (raised by the nonlocal terms), if that part
    /// derives from one: the solver minimises it where it holds the nonlocal terms fixed.
    fn energy(&self, pair: &ContactPair, h: Real) -> Option<Real>;

    /// Radius of the contact area at overlap `h`, in metres, and its derivative d a / d h.
    fn contact_radius(&self, pair: &ContactPair, h: Real) -> (Real, Real);

    /// The many-body part, for [`Coupling::PerParticle`] laws.
    fn nonlocal(&self) -> Option<&dyn NonlocalCoupling> {
        None
    }

    /// Called once when a scene is set up, with the materials it holds, so that a law can
    /// build its per-material tables before any evaluation.
    fn prepare(&mut self, materials: &[Material]) {
        let _ = materials;
    }
}

/// A law could not be built from its configuration.
#[derive(Debug, thiserror::Error)]
pub enum LawError {
    /// A parameter is out of range.
    #[error("law `{law}`: {source}")]
    Invalid {
        /// Name of the law.
        law: &'static str,
        /// The parameter problem.
        #[source]
        source: InvalidParameter,
    },
}

/// The configuration of a contact law, as written in a config file under `[law.<name>]`.
///
/// Implementations use `#[typetag::serde(name = "snake_case_name")]` and
/// `#[serde(deny_unknown_fields)]`.
#[typetag::serde]
pub trait LawSpec: Debug + Send + Sync {
    /// Checks every parameter, naming the field and the value on failure.
    fn validate(&self) -> Result<(), LawError>;
    /// Builds the runtime law. Calls [`LawSpec::validate`] first.
    fn build(&self) -> Result<Box<dyn ContactLaw>, LawError>;
}

/// A registered law, for listing and auditing.
#[derive(Debug)]
pub struct LawEntry {
    /// The configuration tag (`hertz`).
    pub name: &'static str,
    /// One line describing the law.
    pub summary: &'static str,
    /// An example `[law.<name>]` section.
    pub example: &'static str,
}

inventory::collect!(LawEntry);

/// Every registered law, sorted by name. A law crate is registered only if the final binary
/// links it: the driver names every law crate (`use grainpress_law_hertz as _;`).
pub fn registered_laws() -> Vec<&'static LawEntry> {
    let mut laws: Vec<_> = inventory::iter::<LawEntry>.into_iter().collect();
    laws.sort_by_key(|e| e.name);
    laws
}

/// Hertz's force law P = nH h^(3/2), nH = (4/3) E* sqrt(R*), shared by every law that builds
/// on Hertz. Returns force and dP/dh; zero for h <= 0.
pub fn hertz_force(pair: &ContactPair, h: Real) -> NormalForce {
    hertz_form_force(hertz_coefficient(pair), h)
}

/// The force P = c h^(3/2) and its derivative 1.5 c h^(1/2) at overlap `h`, zero for
/// h <= 0: [`hertz_force`] with the pair's coefficient `c` given (see
/// [`ContactLaw::hertz_form`]).
#[inline]
pub fn hertz_form_force(c: Real, h: Real) -> NormalForce {
    if h <= 0.0 {
        return NormalForce::default();
    }
    let sh = h.sqrt();
    NormalForce {
        force: c * h * sh,
        stiffness: 1.5 * c * sh,
    }
}

/// Hertz's stored energy (2/5) nH h^(5/2), whose derivative is [`hertz_force`]; zero for
/// h <= 0.
pub fn hertz_energy(pair: &ContactPair, h: Real) -> Real {
    if h > 0.0 {
        0.4 * hertz_coefficient(pair) * h * h * h.sqrt()
    } else {
        0.0
    }
}

/// Hertz's contact radius a = sqrt(R* h) and da/dh; zero for h <= 0.
pub fn hertz_contact_radius(pair: &ContactPair, h: Real) -> (Real, Real) {
    if h <= 0.0 {
        return (0.0, 0.0);
    }
    let rs = pair.effective_radius();
    let a = (rs * h).sqrt();
    (a, 0.5 * rs / a)
}

/// The Hertz coefficient nH = (4/3) E* sqrt(R*) (see [`ContactPair::hertz_coefficient`]).
pub fn hertz_coefficient(pair: &ContactPair) -> Real {
    pair.hertz_coefficient()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn particle(radius: Real, nu: Real) -> Particle {
        Particle {
            radius,
            material: Material {
                young_modulus: 7e9,
                poisson_ratio: nu,
            },
        }
    }

    #[test]
    fn effective_properties() {
        let a = particle(1.0, 0.35);
        let pp = ContactPair::new(a, Counterpart::Particle(a));
        assert!((pp.effective_radius() - 0.5).abs() < 1e-15);
        let es = 7e9 / (1.0 - 0.35f64.powi(2));
        assert!((pp.effective_modulus() - es / 2.0).abs() < 1e-3);
        let pw = ContactPair::new(a, Counterpart::Plane);
        assert_eq!(pw.effective_radius(), 1.0);
        assert!((pw.effective_modulus() - es).abs() < 1e-3);
        let cyl = ContactPair::new(a, Counterpart::CylinderInside { radius: 40.0 });
        // Between the plane (R) and the doubly curved value; about 1.3 % above R at 40 R.
        let r = cyl.effective_radius();
        assert!(r > 1.0 && r < 1.02, "{r}");
    }
}
