//! Candidate contacts: pairs of bodies closer than a margin, kept until bodies have moved
//! by half the margin (a Verlet list), so the Jacobian pattern stays fixed in between.

use grainpress_contact::{ContactLaw, ContactPair, Counterpart, Particle};
use grainpress_core::{Real, Vec3};
use grainpress_geom::{NeighbourSearch, Wall, WallShape};

use crate::scene::Scene;

/// What particle `i` of a contact touches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Other {
    /// Particle `j` (always `j > i`).
    Particle(u32),
    /// Wall with this index in [`Scene::walls`].
    Wall(u32),
}

/// A candidate contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// The particle.
    pub i: u32,
    /// What it may touch.
    pub other: Other,
    /// What the contact law sees of the two bodies.
    pub pair: ContactPair,
}

/// The candidate contacts of a scene and the positions they were found at.
#[derive(Clone, Debug, Default)]
pub struct ContactList {
    /// Particle-particle candidates first (sorted by (i, j)), then particle-wall ones
    /// ([`ContactList::contacts`]): made from `reach`, `particles` and `walls` when first
    /// asked for. FIRE's rebuilds, every 15 iterations or so on a jammed bed, do not ask:
    /// its loops read `reach`, `hertz_form` and `walls` only.
    records: std::sync::OnceLock<Vec<Contact>>,
    /// The particles at `build`, from which the records are made.
    particles: Vec<Particle>,
    /// The particle-wall candidates, the tail of [`ContactList::contacts`].
    walls: Vec<Contact>,
    /// Number of particle-particle candidates at the front of [`ContactList::contacts`].
    pub n_pairs: usize,
    /// The particle-particle candidates again, compactly: (i, j, R_i + R_j). Loops that
    /// visit every candidate to find the few closed ones (relaxation's force evaluation)
    /// read these 16 bytes per candidate, not the whole [`Contact`].
    pub reach: Vec<(u32, u32, Real)>,
    /// The Hertz coefficient of each particle-particle candidate, in the order of `reach`,
    /// when the law declares Hertz's form for all of them ([`ContactLaw::hertz_form`],
    /// [`ContactList::take_hertz_form`]); empty otherwise. The relaxation then evaluates the
    /// force from these 8 bytes per candidate.
    pub hertz_form: Vec<Real>,
    /// Where the particle-particle candidates split into two halves that the relaxation
    /// takes on two threads, for a list of at least [`Halves::FROM`] of them; `None` below.
    /// The split depends on the list alone, never on the number of threads, so a run gives
    /// the same bits on one thread as on two.
    pub halves: Option<Halves>,
    margin: Real,
    ref_centers: Vec<Vec3>,
    ref_walls: Vec<Wall>,
}

/// Two halves of the particle-particle candidates (sorted by (i, j), i < j): the first
/// `at` candidates, whose first particle is below `particle`, and the rest, whose
/// particles are all at or above it. The second half touches only particles from
/// `particle` on; the first one touches those below it and, as second particle, those from
/// `particle` up to `spill_end` (exclusive), whose sums the two halves then add.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Halves {
    /// The first candidate of the second half.
    pub at: usize,
    /// The first particle of the second half.
    pub particle: usize,
    /// One past the largest second particle of the first half.
    pub spill_end: usize,
}

impl Halves {
    /// Candidates from which a list is split: 20,000 (about 4,000 spheres); measured, the
    /// force loop of 28,220 pairs takes 0.72 of its one-pass time in halves. Split from
    /// 4,096, the 1,000-sphere run was faster on an idle machine but took twice as long
    /// beside one busy thread, each of its short passes waiting for a core (ARCHITECTURE.md).
    pub const FROM: usize = 20_000;

    /// The halves of `reach`, split at the first particle boundary from its middle on.
    fn of(reach: &[(u32, u32, Real)]) -> Option<Self> {
        if reach.len() < Self::FROM {
            return None;
        }
        let first = reach[reach.len() / 2].0;
        let at = reach.partition_point(|c| c.0 <= first);
        let (&(particle, ..), head) = (reach.get(at)?, &reach[..at]);
        let spill_end = head.iter().map(|c| c.1 as usize + 1).max()?;
        Some(Self {
            at,
            particle: particle as usize,
            spill_end: spill_end.max(particle as usize),
        })
    }
}

/// The pair constants (and a law's Hertz form) of the last pair of particles asked for,
/// reused while the pairs are alike: their divisions and square root are then taken once
/// per kind of pair (every pair of a monodisperse bed of one material).
#[derive(Default)]
struct PairsAlike {
    last: Option<(Particle, Particle, ContactPair)>,
    form: Option<(Particle, Particle, Option<Real>)>,
}

impl PairsAlike {
    fn pair(&mut self, a: Particle, b: Particle) -> ContactPair {
        match self.last {
            Some((la, lb, pair)) if la == a && lb == b => pair,
            _ => {
                let pair = ContactPair::new(a, Counterpart::Particle(b));
                self.last = Some((a, b, pair));
                pair
            }
        }
    }

    fn form(&mut self, a: Particle, b: Particle, law: &dyn ContactLaw) -> Option<Real> {
        match self.form {
            Some((la, lb, form)) if la == a && lb == b => form,
            _ => {
                let form = law.hertz_form(&self.pair(a, b));
                self.form = Some((a, b, form));
                form
            }
        }
    }
}

fn particle(scene: &Scene, i: usize) -> Particle {
    Particle {
        radius: scene.radii[i],
        material: scene.materials[i],
    }
}

impl ContactList {
    /// Finds all pairs whose gap is below `margin`.
    pub fn build(scene: &Scene, search: &mut NeighbourSearch, margin: Real) -> Self {
        let pairs = search.sphere_pairs(&scene.centers, &scene.radii, margin);
        let walls = search.wall_pairs(&scene.centers, &scene.radii, &scene.walls, margin);
        let reach: Vec<_> = pairs
            .iter()
            .map(|&[i, j]| (i, j, scene.radii[i as usize] + scene.radii[j as usize]))
            .collect();
        let walls = walls
            .into_iter()
            .map(|(i, w)| {
                let b = match scene.walls[w as usize].shape {
                    WallShape::Plane { .. } => Counterpart::Plane,
                    WallShape::CylinderInside { radius } => Counterpart::CylinderInside { radius },
                };
                Contact {
                    i,
                    other: Other::Wall(w),
                    pair: ContactPair::new(particle(scene, i as usize), b),
                }
            })
            .collect();
        Self {
            records: std::sync::OnceLock::new(),
            particles: (0..scene.len()).map(|i| particle(scene, i)).collect(),
            walls,
            n_pairs: reach.len(),
            halves: Halves::of(&reach),
            reach,
            hertz_form: Vec::new(),
            margin,
            ref_centers: scene.centers.clone(),
            ref_walls: scene.walls.clone(),
        }
    }

    /// Records the Hertz coefficients of the particle-particle candidates under `law`
    /// ([`ContactList::hertz_form`]): all of them if the law declares the form for every
    /// pair, none otherwise.
    pub fn take_hertz_form(&mut self, law: &dyn ContactLaw) {
        let mut pairs = PairsAlike::default();
        if let [first, rest @ ..] = &self.particles[..]
            && rest.iter().all(|p| p == first)
        {
            // Particles all alike: one pair, one answer.
            self.hertz_form = match pairs.form(*first, *first, law) {
                Some(form) => vec![form; self.n_pairs],
                None => Vec::new(),
            };
            return;
        }
        self.hertz_form = self
            .reach
            .iter()
            .map(|&(i, j, _)| {
                let (a, b) = (self.particles[i as usize], self.particles[j as usize]);
                pairs.form(a, b, law)
            })
            .collect::<Option<Vec<_>>>()
            .unwrap_or_default();
    }

    /// The candidates: particle pairs first (sorted by (i, j)), then particle-wall ones.
    pub fn contacts(&self) -> &[Contact] {
        self.records.get_or_init(|| {
            let mut pairs = PairsAlike::default();
            let mut records = Vec::with_capacity(self.reach.len() + self.walls.len());
            records.extend(self.reach.iter().map(|&(i, j, _)| {
                let (a, b) = (self.particles[i as usize], self.particles[j as usize]);
                Contact {
                    i,
                    other: Other::Particle(j),
                    pair: pairs.pair(a, b),
                }
            }));
            records.extend_from_slice(&self.walls);
            records
        })
    }

    /// The particle-wall candidates: [`ContactList::contacts`] from `n_pairs` on.
    pub fn walls(&self) -> &[Contact] {
        &self.walls
    }

    /// True when some body may have moved far enough for a contact to be missing: two
    /// particles can have closed a gap by twice the largest particle displacement since
    /// `build`, a particle and a wall by that displacement plus the wall's; stale when either
    /// reaches 90 % of the margin (or the scene changed size).
    pub fn is_stale(&self, scene: &Scene) -> bool {
        if self.ref_centers.len() != scene.len() || self.ref_walls.len() != scene.walls.len() {
            return true;
        }
        let dx = self.drift(scene.centers.iter().copied());
        let dw = self
            .ref_walls
            .iter()
            .zip(&scene.walls)
            .map(|(a, b)| match (a.shape, b.shape) {
                (WallShape::Plane { point: p, .. }, WallShape::Plane { point: q, .. }) => {
                    (p - q).norm()
                }
                (
                    WallShape::CylinderInside { radius: r },
                    WallShape::CylinderInside { radius: s },
                ) => (r - s).abs(),
                _ => Real::INFINITY,
            })
            .fold(0.0, Real::max);
        (2.0 * dx).max(dx + dw) > 0.9 * self.margin
    }

    /// True when, with the walls where they were at `build`, particles at the flattened
    /// positions `u` (x0, y0, z0, x1, ...) may miss a contact (the criterion of
    /// [`ContactList::is_stale`]).
    pub fn is_stale_at(&self, u: &[Real]) -> bool {
        let dx = self.drift(u.chunks_exact(3).map(|b| Vec3::new(b[0], b[1], b[2])));
        2.0 * dx > 0.9 * self.margin
    }

    /// [`ContactList::is_stale_at`] for positions given as points.
    pub fn is_stale_for(&self, centers: &[Vec3]) -> bool {
        2.0 * self.drift(centers.iter().copied()) > 0.9 * self.margin
    }

    /// Largest distance of a particle from where it was at `build`.
    fn drift(&self, centers: impl Iterator<Item = Vec3>) -> Real {
        self.ref_centers
            .iter()
            .zip(centers)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, Real::max)
    }

    /// Where the bodies were when the candidates were found: centres and walls.
    pub fn origin(&self) -> (&[Vec3], &[Wall]) {
        (&self.ref_centers, &self.ref_walls)
    }

    /// The margin the candidates were found with, metres.
    pub fn margin(&self) -> Real {
        self.margin
    }

    /// Where a candidate comes in a list's order: particle pairs by (i, j), then walls by
    /// (i, wall). Every [`ContactList::build`] leaves its candidates in this order.
    pub fn order_key(i: u32, other: Other) -> (u8, u32, u32) {
        match other {
            Other::Particle(j) => (0, i, j),
            Other::Wall(w) => (1, i, w),
        }
    }

    /// True when the candidates are in the order of [`ContactList::order_key`], each once.
    pub fn is_in_order(&self) -> bool {
        (self.contacts().windows(2))
            .all(|w| Self::order_key(w[0].i, w[0].other) < Self::order_key(w[1].i, w[1].other))
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.n_pairs + self.walls.len()
    }

    /// True when there is no candidate.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The records, to be changed (tests of the order check).
    #[cfg(test)]
    fn contacts_mut(&mut self) -> &mut Vec<Contact> {
        self.contacts();
        self.records.get_mut().expect("made just now")
    }
}

#[cfg(test)]
mod tests {
    use grainpress_core::Material;

    use super::*;

    #[test]
    fn halves_split_at_a_particle_and_know_where_the_first_reaches_into_the_second() {
        // Five candidates per particle, reaching up to 13 particles on.
        let reach = |len: usize| -> Vec<(u32, u32, Real)> {
            (0..len as u32)
                .map(|k| (k / 5, k / 5 + 1 + (k % 5) * 3, 2e-4))
                .collect()
        };
        assert_eq!(Halves::of(&reach(Halves::FROM - 1)), None);
        for len in [Halves::FROM, Halves::FROM + 3, 3 * Halves::FROM] {
            let reach = reach(len);
            let h = Halves::of(&reach).expect("long enough");
            let (head, tail) = reach.split_at(h.at);
            assert!(h.at > len / 2 && h.at <= len / 2 + 5, "{h:?}");
            assert!(head.iter().all(|c| (c.0 as usize) < h.particle));
            assert!(tail.iter().all(|c| (c.0 as usize) >= h.particle));
            assert_eq!(tail[0].0 as usize, h.particle);
            let last = head.iter().map(|c| c.1 as usize).max().unwrap();
            assert_eq!(h.spill_end, last + 1);
        }
    }

    #[test]
    fn a_built_list_is_in_its_order_and_a_reordered_one_is_not() {
        let mat = Material {
            young_modulus: 7e9,
            poisson_ratio: 0.35,
        };
        // A loose lattice of spheres of two sizes in a cylinder on a floor, the neighbour
        // search's order scrambled by the positions' jitter.
        let (r, mut centers, mut radii) = (1e-4, Vec::new(), Vec::new());
        for k in 0..60u32 {
            let (a, b, c) = (k % 4, (k / 4) % 4, k / 16);
            let jitter = 1e-6 * ((k * 7919) % 13) as Real;
            centers.push(Vec3::new(
                (a as Real - 1.5) * 2.05 * r + jitter,
                (b as Real - 1.5) * 2.05 * r - jitter,
                r + c as Real * 2.05 * r,
            ));
            radii.push(if k % 3 == 0 { 0.9 * r } else { r });
        }
        let scene = Scene {
            materials: vec![mat; radii.len()],
            centers,
            radii,
            walls: vec![
                Wall::plane("floor", Vec3::zeros(), Vec3::z()),
                Wall::cylinder_inside("die", 4.2 * r),
            ],
        };
        let list = ContactList::build(&scene, &mut NeighbourSearch::new(), 0.2 * r);
        assert!(
            list.n_pairs > 60 && list.len() > list.n_pairs,
            "{}",
            list.len()
        );
        assert!(list.is_in_order());
        let mut swapped = list.clone();
        swapped.contacts_mut().swap(3, 4);
        assert!(!swapped.is_in_order());
        let mut twice = list.clone();
        let c = twice.contacts()[3];
        twice.contacts_mut()[4] = c;
        assert!(!twice.is_in_order());
        let mut wall_first = list;
        let last = wall_first.len() - 1;
        wall_first.contacts_mut().swap(0, last);
        assert!(!wall_first.is_in_order());
    }
}
