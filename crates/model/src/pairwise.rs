//! Residual and Jacobian of the equilibrium equations (2a) for pairwise laws.
//!
//! Unknowns: the sphere centres, `u[3i..3i+3] = x_i`. The residual is minus the net force on
//! each sphere, which is the gradient of the contact energy; the Jacobian is its Hessian,
//! symmetric, stored as its lower triangle. For a sphere pair with n = (x_i - x_j)/r,
//! overlap h = R_i + R_j - r and normal force P(h), stiffness k = dP/dh:
//!
//! ```text
//! K_ii = K_jj = -K_ij = k n n^T - (P / r) (I - n n^T)
//! ```
//!
//! and for a wall of signed distance g (gradient nu, Hessian G), h = R_i - g:
//! K_ii += k nu nu^T - P G.

use std::sync::Arc;

use grainpress_contact::ContactLaw;
use grainpress_core::{Mat3, Real, Vec3};
use grainpress_solver::{CscPattern, NodeGeometry};

use crate::contacts::{ContactList, Other};
use crate::scene::Scene;
use crate::system::Tangent;

/// Lower-triangle slots of the symmetric Jacobian, per particle and per pair candidate.
#[derive(Debug, Clone)]
pub struct PairwiseLayout {
    /// The pattern.
    pub pattern: Arc<CscPattern>,
    /// Slots of the lower triangle of each diagonal block, order (0,0),(1,0),(2,0),(1,1),(2,1),(2,2).
    pub diag: Vec<[usize; 6]>,
    /// Slots of block (j, i) of each pair candidate (rows of j, columns of i), row-major.
    pub off: Vec<[usize; 9]>,
}

const LOWER: [(usize, usize); 6] = [(0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (2, 2)];

impl PairwiseLayout {
    /// Builds the pattern for the particles at `centers` and the candidates of `list`; the
    /// pattern carries the centres, for a nested-dissection ordering.
    pub fn new(centers: &[Vec3], list: &ContactList) -> Self {
        let n = centers.len();
        let mut e = Vec::with_capacity(6 * n + 9 * list.n_pairs);
        for i in 0..n {
            e.extend(LOWER.iter().map(|&(a, b)| (3 * i + a, 3 * i + b)));
        }
        for c in &list.contacts()[..list.n_pairs] {
            let (i, j) = match c.other {
                Other::Particle(j) => (c.i as usize, j as usize),
                Other::Wall(_) => unreachable!("walls come after pairs"),
            };
            for a in 0..3 {
                for b in 0..3 {
                    e.push((3 * j + a, 3 * i + b));
                }
            }
        }
        let pattern = CscPattern::from_entries(3 * n, e).with_geometry(Arc::new(NodeGeometry {
            block: 3,
            points: centers.to_vec(),
        }));
        let find = |r, c| pattern.find(r, c).expect("entry in pattern");
        let diag = (0..n)
            .map(|i| LOWER.map(|(a, b)| find(3 * i + a, 3 * i + b)))
            .collect();
        let off = list.contacts()[..list.n_pairs]
            .iter()
            .map(|c| {
                let (i, j) = (
                    c.i as usize,
                    match c.other {
                        Other::Particle(j) => j as usize,
                        Other::Wall(_) => unreachable!(),
                    },
                );
                let mut s = [0; 9];
                for a in 0..3 {
                    for b in 0..3 {
                        s[3 * a + b] = find(3 * j + a, 3 * i + b);
                    }
                }
                s
            })
            .collect();
        Self { pattern, diag, off }
    }
}

fn add_lower(jac: &mut [Real], slots: &[usize; 6], k: &Mat3) {
    for (s, &(a, b)) in slots.iter().zip(LOWER.iter()) {
        jac[*s] += k[(a, b)];
    }
}

/// Tangent of a normal force P n along a unit direction n between points at distance r.
pub(crate) fn pair_tangent(n: &Vec3, r: Real, p: Real, k: Real) -> Mat3 {
    let nn = n * n.transpose();
    nn * k - (Mat3::identity() - nn) * (p / r)
}

/// The stiffness block of a particle-particle contact for the chosen tangent: the exact one
/// of [`pair_tangent`], or its material part k n n^T.
pub(crate) fn pair_stiffness(tangent: Tangent, n: &Vec3, r: Real, p: Real, k: Real) -> Mat3 {
    match tangent {
        Tangent::Exact | Tangent::Auto => pair_tangent(n, r, p, k),
        Tangent::Material => n * n.transpose() * k,
    }
}

/// The stiffness block of a particle-wall contact: k n n^T minus P times the Hessian of the
/// wall's distance (exact), or k n n^T alone (material).
pub(crate) fn wall_stiffness(tangent: Tangent, n: &Vec3, hess: &Mat3, p: Real, k: Real) -> Mat3 {
    match tangent {
        Tangent::Exact | Tangent::Auto => n * n.transpose() * k - hess * p,
        Tangent::Material => n * n.transpose() * k,
    }
}

/// Totals of one evaluation.
#[derive(Clone, Copy, Debug, Default)]
pub struct Totals {
    /// Stored energy, if every contact's law has one.
    pub energy: Option<Real>,
    /// Sum of contact forces of closed contacts.
    pub force_sum: Real,
    /// Number of closed contacts.
    pub closed: usize,
}

/// Evaluates residual (minus the net force per sphere) and, if asked, the Jacobian values
/// for the given layout. `shift[c]`, if not empty, raises the overlap of candidate `c` (the
/// gammas of a per-particle law held fixed: the law is then pairwise on the raised overlaps).
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    scene: &Scene,
    law: &dyn ContactLaw,
    list: &ContactList,
    shift: &[Real],
    tangent: Tangent,
    u: &[Real],
    r: &mut [Real],
    mut jac: Option<(&mut [Real], &PairwiseLayout)>,
) -> Totals {
    r.iter_mut().for_each(|v| *v = 0.0);
    if let Some((j, _)) = jac.as_mut() {
        j.iter_mut().for_each(|v| *v = 0.0);
    }
    let x = |i: usize| Vec3::new(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    let mut tot = Totals {
        energy: Some(0.0),
        ..Default::default()
    };
    for (ci, c) in list.contacts().iter().enumerate() {
        let i = c.i as usize;
        let xi = x(i);
        match c.other {
            Other::Particle(j) => {
                let j = j as usize;
                let d = xi - x(j);
                let dist = d.norm();
                let h = scene.radii[i] + scene.radii[j] - dist + shift_of(shift, ci);
                if h <= 0.0 || dist == 0.0 {
                    continue;
                }
                let n = d / dist;
                let nf = law.normal_force(&c.pair, h);
                tot.energy = tot.energy.zip(law.energy(&c.pair, h)).map(|(a, b)| a + b);
                tot.force_sum += nf.force;
                tot.closed += 1;
                for a in 0..3 {
                    r[3 * i + a] -= nf.force * n[a];
                    r[3 * j + a] += nf.force * n[a];
                }
                if let Some((jm, layout)) = jac.as_mut() {
                    let k = pair_stiffness(tangent, &n, dist, nf.force, nf.stiffness);
                    add_lower(jm, &layout.diag[i], &k);
                    add_lower(jm, &layout.diag[j], &k);
                    for (s, v) in layout.off[ci].iter().zip(k.transpose().iter()) {
                        jm[*s] -= v;
                    }
                }
            }
            Other::Wall(w) => {
                let wall = &scene.walls[w as usize];
                let h = scene.radii[i] - wall.signed_distance(&xi) + shift_of(shift, ci);
                if h <= 0.0 {
                    continue;
                }
                let nu = wall.normal_at(&xi);
                let nf = law.normal_force(&c.pair, h);
                tot.energy = tot.energy.zip(law.energy(&c.pair, h)).map(|(a, b)| a + b);
                tot.force_sum += nf.force;
                tot.closed += 1;
                for a in 0..3 {
                    r[3 * i + a] -= nf.force * nu[a];
                }
                if let Some((jm, layout)) = jac.as_mut() {
                    let hess = wall.distance_hessian(&xi);
                    let k = wall_stiffness(tangent, &nu, &hess, nf.force, nf.stiffness);
                    add_lower(jm, &layout.diag[i], &k);
                }
            }
        }
    }
    tot
}

/// The overlap shift of candidate `c` (its gamma), or zero without shifts.
#[inline]
pub(crate) fn shift_of(shift: &[Real], c: usize) -> Real {
    shift.get(c).copied().unwrap_or(0.0)
}
