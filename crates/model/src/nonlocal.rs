//! Residual and Jacobian of the coupled equations (2a)-(2b) for laws that couple all
//! contacts of a particle ([`Coupling::PerParticle`](grainpress_contact::Coupling)).
//!
//! Unknowns: the centres (3 per sphere) followed by one gamma per candidate contact. The
//! force rows are those of the pairwise system with the overlap raised by gamma,
//! h_c = h_geom,c + gamma_c. Row c of the gamma block is, scaled by a stiffness kappa so that
//! every residual is a force,
//!
//! ```text
//! kappa [ gamma_c - sum_{p in particles of c} f_p ( sum_{k in C(p), k != c} T_ck + Self_c ) ]
//! T_ck = P_k (W_p(mu_ck) - sigma S_p(a_c/R_p) mu_ck),   Self_c = (1 - sigma) P_c S_p(a_c/R_p)
//! ```
//!
//! with f_p = scale/(E_p R_p), mu_ck the cosine of the angle at the centre of p between the
//! directions to contacts c and k, and sigma = 1 for the paper's form, 0 for the self-term
//! form. The Jacobian is assembled exactly (directions, contact radius, the law's tangent).
//!
//! Assembly is a fixed sequence of (row, column, value) triplets that depends only on the
//! candidate list, never on the state: the pattern is recorded once per list, and each
//! later evaluation scatters its values through the recorded slots.

use std::sync::Arc;

use grainpress_contact::{ContactLaw, NonlocalCoupling, NonlocalForm, Particle};
use grainpress_core::parallel::{both, both_if};
use grainpress_core::{Mat3, Real, Vec3};
use grainpress_solver::{CscPattern, NodeGeometry};

use crate::contacts::{Contact, ContactList, Other};
use crate::pairwise::{pair_stiffness, wall_stiffness};
use crate::scene::Scene;
use crate::system::Tangent;

/// One side of a contact seen from a particle.
#[derive(Clone, Copy, Debug)]
struct Side {
    contact: usize,
}

/// The layout of a nonlocal system: the contacts of each particle, and the Jacobian's
/// pattern with its assembly plan, recorded when a Jacobian is first asked for (relaxation
/// only evaluates residuals, and rebuilds the list far more often than Newton runs).
#[derive(Debug, Clone)]
pub struct NonlocalLayout {
    /// Contacts of each particle.
    sides: Vec<Vec<Side>>,
    /// Number of sphere unknowns (3 N); gamma of contact c is unknown `offset + c`.
    pub offset: usize,
    /// Number of candidate contacts (gamma unknowns).
    contacts: usize,
    plan: std::cell::OnceCell<Plan>,
    /// How a residual's gamma rows are split over threads.
    split: RowSplit,
}

/// From how many candidates on a residual's gamma rows are taken on rayon's threads, in
/// chunks of how many (fixed, so the chunks, and with them every result, do not depend on
/// the number of threads).
#[derive(Debug, Clone, Copy)]
struct RowSplit {
    from: usize,
    chunk: usize,
}

impl Default for RowSplit {
    /// From 20,000 candidates, a residual of several milliseconds against a hand-off of tens
    /// of microseconds; smaller beds (the default scene's 2,000 spheres have about 12,000)
    /// keep the serial pass and its timings.
    fn default() -> Self {
        Self {
            from: 20_000,
            chunk: 4_096,
        }
    }
}

/// The recorded pattern and where each emitted triplet goes.
#[derive(Debug, Clone)]
struct Plan {
    /// The pattern (full, unsymmetric).
    pattern: Arc<CscPattern>,
    /// Slot of every emitted triplet, in emission order.
    slots: Vec<usize>,
}

/// Per-contact quantities of one evaluation.
#[derive(Clone, Copy, Debug, Default)]
struct Geo {
    /// Geometric overlap.
    h_geom: Real,
    /// Force direction on particle i (unit).
    n: Vec3,
    /// Centre distance (pairs) or 0 (walls).
    dist: Real,
    /// For walls: Hessian of the signed distance.
    hess: Mat3,
    /// Force, stiffness, contact radius and its derivative at h = h_geom + gamma.
    p: Real,
    k: Real,
    a: Real,
    da: Real,
}

/// Where triplets go.
enum Sink<'a> {
    Record(&'a mut Vec<(usize, usize)>),
    Scatter {
        slots: &'a [usize],
        jac: &'a mut [Real],
        next: usize,
    },
    None,
}

impl Sink<'_> {
    #[inline]
    fn push(&mut self, row: usize, col: usize, v: Real) {
        match self {
            Sink::Record(e) => e.push((row, col)),
            Sink::Scatter { slots, jac, next } => {
                jac[slots[*next]] += v;
                *next += 1;
            }
            Sink::None => {}
        }
    }

    fn block(&mut self, row: usize, col: usize, m: &Mat3) {
        for a in 0..3 {
            for b in 0..3 {
                self.push(row + a, col + b, m[(a, b)]);
            }
        }
    }

    fn vec_col(&mut self, row: usize, col: usize, v: &Vec3) {
        for a in 0..3 {
            self.push(row + a, col, v[a]);
        }
    }

    fn vec_row(&mut self, row: usize, col: usize, v: &Vec3) {
        for b in 0..3 {
            self.push(row, col + b, v[b]);
        }
    }
}

/// The right-hand side of (2b) as a linear map of the contact forces, gamma = W P, with the
/// directions and contact radii of the state it was taken at. Relaxation updates the gammas
/// through it at every iteration and retakes it at every convergence check: the weights
/// change with the angles and contact radii, slowly, while the forces change at once.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GammaWeights {
    /// Start of each contact's row in `cols`/`values`.
    row_ptr: Vec<usize>,
    cols: Vec<u32>,
    values: Vec<Real>,
    /// Coefficient of the contact's own force (the self term).
    own: Vec<Real>,
}

impl GammaWeights {
    /// True when no weights were taken (a pairwise law).
    pub fn is_empty(&self) -> bool {
        self.own.is_empty()
    }

    /// Sets `gammas` to W `forces` (both by candidate contact); does nothing when empty.
    /// Each gamma is its own row's work: from [`RowSplit`]'s size on, the rows run in two
    /// halves on two threads (the same values).
    pub fn apply(&self, forces: &[Real], gammas: &mut [Real]) {
        let n = self.own.len().min(gammas.len());
        let rows = |first: usize, out: &mut [Real]| {
            for (c, g) in (first..).zip(out) {
                let (a, b) = (self.row_ptr[c], self.row_ptr[c + 1]);
                *g = self.own[c] * forces[c]
                    + self.cols[a..b]
                        .iter()
                        .zip(&self.values[a..b])
                        .map(|(k, w)| w * forces[*k as usize])
                        .sum::<Real>();
            }
        };
        let mid = n / 2;
        let (lo, hi) = gammas[..n].split_at_mut(mid);
        both_if(
            n >= RowSplit::default().from,
            || rows(0, lo),
            || rows(mid, hi),
        );
    }

    fn clear(&mut self) {
        self.row_ptr.clear();
        self.cols.clear();
        self.values.clear();
        self.own.clear();
    }
}

/// Totals of one evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NonlocalTotals {
    /// Sum of forces of closed contacts.
    pub force_sum: Real,
    /// Number of closed contacts.
    pub closed: usize,
    /// Largest stiffness-weighted gamma residual, newtons.
    pub gamma_force_residual: Real,
    /// Largest absolute gamma residual, metres.
    pub gamma_residual: Real,
    /// Number of angle evaluations that were clamped (contacts nearly at one spot).
    pub clamped: usize,
    /// A particle with a clamped angle, for the warning.
    pub clamped_particle: Option<u32>,
}

fn particle(scene: &Scene, i: usize) -> Particle {
    Particle {
        radius: scene.radii[i],
        material: scene.materials[i],
    }
}

impl NonlocalLayout {
    /// The layout of the candidate list (cheap: no pattern yet).
    pub fn new(n_particles: usize, list: &ContactList) -> Self {
        let mut sides = vec![Vec::new(); n_particles];
        for (ci, c) in list.contacts().iter().enumerate() {
            sides[c.i as usize].push(Side { contact: ci });
            if let Other::Particle(j) = c.other {
                sides[j as usize].push(Side { contact: ci });
            }
        }
        Self {
            sides,
            offset: 3 * n_particles,
            contacts: list.len(),
            plan: std::cell::OnceCell::new(),
            split: RowSplit::default(),
        }
    }

    /// The Jacobian's pattern, recorded on first use.
    pub fn pattern(
        &self,
        scene: &Scene,
        law: &dyn ContactLaw,
        nl: &dyn NonlocalCoupling,
        list: &ContactList,
        kappa: Real,
    ) -> &Arc<CscPattern> {
        &self.plan(scene, law, nl, list, kappa).pattern
    }

    /// Records the emission sequence of one assembly (it depends on the list only).
    fn plan(
        &self,
        scene: &Scene,
        law: &dyn ContactLaw,
        nl: &dyn NonlocalCoupling,
        list: &ContactList,
        kappa: Real,
    ) -> &Plan {
        self.plan.get_or_init(|| {
            let dim = self.len();
            let mut entries: Vec<(usize, usize)> = (0..dim).map(|i| (i, i)).collect();
            let u: Vec<Real> = scene
                .centers
                .iter()
                .flat_map(|x| [x.x, x.y, x.z])
                .chain(std::iter::repeat_n(0.0, self.contacts))
                .collect();
            let mut r = vec![0.0; dim];
            self.assemble(
                scene,
                law,
                nl,
                list,
                kappa,
                &u,
                &mut r,
                &mut Sink::Record(&mut entries),
                Tangent::Exact,
                None,
            );
            let recorded = entries[dim..].to_vec();
            // The positions come first, three per sphere: the geometry tells an ordering
            // where they sit and a block solver where the position block ends.
            let pattern =
                CscPattern::from_entries(dim, entries).with_geometry(Arc::new(NodeGeometry {
                    block: 3,
                    points: scene.centers.clone(),
                }));
            let slots = recorded
                .iter()
                .map(|&(r, c)| pattern.find(r, c).expect("recorded entry"))
                .collect();
            Plan { pattern, slots }
        })
    }

    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.offset + self.contacts
    }

    /// True when there are no unknowns.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Evaluates the residual and, if asked, the Jacobian values.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &self,
        scene: &Scene,
        law: &dyn ContactLaw,
        nl: &dyn NonlocalCoupling,
        list: &ContactList,
        kappa: Real,
        u: &[Real],
        r: &mut [Real],
        jac: Option<&mut [Real]>,
        tangent: Tangent,
    ) -> NonlocalTotals {
        let Some(j) = jac else {
            return self.residual(scene, law, nl, list, kappa, u, r, None);
        };
        j.iter_mut().for_each(|v| *v = 0.0);
        let plan = self.plan(scene, law, nl, list, kappa);
        let mut sink = Sink::Scatter {
            slots: &plan.slots,
            jac: j,
            next: 0,
        };
        let t = self.assemble(scene, law, nl, list, kappa, u, r, &mut sink, tangent, None);
        if let Sink::Scatter { next, .. } = sink {
            debug_assert_eq!(next, plan.slots.len());
        }
        t
    }

    /// The residual alone (no derivative is computed), also taking the [`GammaWeights`] of
    /// the state (over the contacts closed in it) if asked.
    #[allow(clippy::too_many_arguments)]
    pub fn residual(
        &self,
        scene: &Scene,
        law: &dyn ContactLaw,
        nl: &dyn NonlocalCoupling,
        list: &ContactList,
        kappa: Real,
        u: &[Real],
        r: &mut [Real],
        weights: Option<&mut GammaWeights>,
    ) -> NonlocalTotals {
        // The tangent only shapes Jacobian entries, which a residual does not emit.
        let tangent = Tangent::Exact;
        self.assemble(
            scene,
            law,
            nl,
            list,
            kappa,
            u,
            r,
            &mut Sink::None,
            tangent,
            weights,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        scene: &Scene,
        law: &dyn ContactLaw,
        nl: &dyn NonlocalCoupling,
        list: &ContactList,
        kappa: Real,
        u: &[Real],
        r: &mut [Real],
        sink: &mut Sink<'_>,
        tangent: Tangent,
        mut weights: Option<&mut GammaWeights>,
    ) -> NonlocalTotals {
        let off = self.offset;
        let x = |i: usize| Vec3::new(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
        let gamma = |c: usize| u[off + c];
        let mut tot = NonlocalTotals::default();
        r.iter_mut().for_each(|v| *v = 0.0);
        // Pass 1: geometry and forces of every candidate (on rayon's threads for a large
        // list: each candidate's own, in order either way).
        let geo_of = |(ci, c): (usize, &Contact)| {
            let i = c.i as usize;
            let xi = x(i);
            let mut g = match c.other {
                Other::Particle(j) => {
                    let d = xi - x(j as usize);
                    let dist = d.norm();
                    Geo {
                        h_geom: scene.radii[i] + scene.radii[j as usize] - dist,
                        n: if dist > 0.0 { d / dist } else { Vec3::z() },
                        dist: dist.max(Real::MIN_POSITIVE),
                        ..Default::default()
                    }
                }
                Other::Wall(w) => {
                    let wall = &scene.walls[w as usize];
                    Geo {
                        h_geom: scene.radii[i] - wall.signed_distance(&xi),
                        n: wall.normal_at(&xi),
                        hess: wall.distance_hessian(&xi),
                        ..Default::default()
                    }
                }
            };
            let h = g.h_geom + gamma(ci);
            let f = law.normal_force(&c.pair, h);
            let (a, da) = law.contact_radius(&c.pair, h);
            g.p = f.force;
            g.k = f.stiffness;
            g.a = a;
            g.da = da;
            g
        };
        let parallel = list.len() >= self.split.from && rayon::current_num_threads() > 1;
        let geo: Vec<Geo> = if parallel {
            use rayon::prelude::*;
            list.contacts().par_iter().enumerate().map(geo_of).collect()
        } else {
            list.contacts().iter().enumerate().map(geo_of).collect()
        };
        // A residual alone skips every derivative.
        let jacobian = !matches!(sink, Sink::None);
        // The closed contacts' totals, in the candidates' order; `sound` unless a force is
        // negative or not a number (the closed sides below then hold every force there is).
        let mut sound = true;
        for g in &geo {
            if g.p > 0.0 {
                tot.force_sum += g.p;
                tot.closed += 1;
            } else if g.p != 0.0 {
                sound = false;
            }
        }
        // A residual reads only the closed contacts of each particle: gathered once (in one
        // array, or one for each half of the candidates), rather than looked up through the
        // candidates (and their large records) for every contact of the particle.
        let closed = (!jacobian).then(|| self.closed_sides(list, &geo, parallel));
        // Pass 2: force rows (2a). A large residual takes each particle's row from its closed
        // sides (with its load), the particles in two halves on two threads; a contact's
        // force adds to its particles' rows in the candidates' order either way, so the rows
        // are those of the pass over the candidates, bit for bit.
        let fast_rows = parallel && sound && closed.is_some();
        // The loads only for the fast rows, which take them in the same pass, or for the
        // reach.
        let load = closed
            .as_ref()
            .filter(|_| fast_rows || weights.is_some())
            .map(|c| c.rows_and_loads(fast_rows.then_some(&mut r[..off]), parallel));
        if !fast_rows {
            self.force_rows(list, &geo, r, sink, tangent);
        }
        // In relaxation's checks (weights asked, no Jacobian), the open candidates no
        // nonlocal term can close are skipped: how far each particle's loads can raise an
        // overlap, |gamma| <= sum over its particles of scale bound/(E R) times their load.
        let reach = load
            .filter(|_| weights.is_some())
            .and_then(|load| reach(scene, nl, load));
        // Pass 3: gamma rows (2b).
        let sigma = match nl.form() {
            NonlocalForm::SelfTerm => 0.0,
            NonlocalForm::Paper => 1.0,
        };
        let scale = nl.scale();
        if let Some(w) = weights.as_deref_mut() {
            w.clear();
            w.own.resize(list.len(), 0.0);
        }
        let rows = GammaRows {
            sides: &self.sides,
            scene,
            nl,
            list,
            geo: &geo,
            gammas: &u[off..],
            offset: off,
            kappa,
            sigma,
            scale,
            jacobian,
            reach,
            closed,
        };
        if parallel && !jacobian {
            let chunk = self.split.chunk;
            rows.residual_rows_in_parallel(chunk, &mut r[off..], weights.as_deref_mut(), &mut tot);
        } else {
            for ci in 0..list.len() {
                let entries = weights.as_deref_mut().map(|w| {
                    w.row_ptr.push(w.cols.len());
                    (&mut w.cols, &mut w.values)
                });
                let (value, own) = rows.row(ci, sink, entries, &mut tot);
                if let Some(w) = weights.as_deref_mut() {
                    w.own[ci] = own;
                }
                r[off + ci] = value;
            }
        }
        if let Some(w) = weights {
            w.row_ptr.push(w.cols.len());
        }
        tot
    }

    /// The force rows (2a) of every candidate, in order, into `r`, and their Jacobian
    /// entries into `sink` (none for a residual).
    fn force_rows(
        &self,
        list: &ContactList,
        geo: &[Geo],
        r: &mut [Real],
        sink: &mut Sink<'_>,
        tangent: Tangent,
    ) {
        let jacobian = !matches!(sink, Sink::None);
        for (ci, (c, g)) in list.contacts().iter().zip(geo).enumerate() {
            let i = c.i as usize;
            let col_g = self.offset + ci;
            match c.other {
                Other::Particle(j) => {
                    let j = j as usize;
                    for a in 0..3 {
                        r[3 * i + a] -= g.p * g.n[a];
                        r[3 * j + a] += g.p * g.n[a];
                    }
                    if !jacobian {
                        continue;
                    }
                    let k = pair_stiffness(tangent, &g.n, g.dist, g.p, g.k);
                    sink.block(3 * i, 3 * i, &k);
                    sink.block(3 * j, 3 * j, &k);
                    sink.block(3 * i, 3 * j, &(-k));
                    sink.block(3 * j, 3 * i, &(-k));
                    sink.vec_col(3 * i, col_g, &(-g.n * g.k));
                    sink.vec_col(3 * j, col_g, &(g.n * g.k));
                }
                Other::Wall(_) => {
                    for a in 0..3 {
                        r[3 * i + a] -= g.p * g.n[a];
                    }
                    if !jacobian {
                        continue;
                    }
                    let k = wall_stiffness(tangent, &g.n, &g.hess, g.p, g.k);
                    sink.block(3 * i, 3 * i, &k);
                    sink.vec_col(3 * i, col_g, &(-g.n * g.k));
                }
            }
        }
    }
}

/// One chunk's rows of a parallel residual: residuals, own-force coefficients, weights
/// (row starts within the chunk) and totals.
#[derive(Default)]
struct RowChunk {
    r: Vec<Real>,
    own: Vec<Real>,
    row_ptr: Vec<usize>,
    cols: Vec<u32>,
    values: Vec<Real>,
    tot: NonlocalTotals,
}

/// What the gamma rows (2b) of one evaluation read: the state, its per-candidate geometry,
/// and for a residual the closed sides and the reach of each particle's loads.
struct GammaRows<'a> {
    /// Each particle's candidates ([`NonlocalLayout`]'s).
    sides: &'a [Vec<Side>],
    scene: &'a Scene,
    nl: &'a dyn NonlocalCoupling,
    list: &'a ContactList,
    geo: &'a [Geo],
    gammas: &'a [Real],
    offset: usize,
    kappa: Real,
    sigma: Real,
    scale: Real,
    jacobian: bool,
    reach: Option<Vec<Real>>,
    closed: Option<ClosedSides>,
}

impl GammaRows<'_> {
    /// The rows of a residual (no Jacobian), in chunks of `chunk` candidates on rayon's
    /// threads, each chunk into its own arrays, joined in order: the same values, weights
    /// and totals as one pass in order, whatever the number of threads.
    fn residual_rows_in_parallel(
        &self,
        chunk: usize,
        r: &mut [Real],
        mut weights: Option<&mut GammaWeights>,
        tot: &mut NonlocalTotals,
    ) {
        use rayon::prelude::*;
        let n = self.list.len();
        let want = weights.is_some();
        let chunks: Vec<_> = (0..n)
            .step_by(chunk)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|a| {
                let b = (a + chunk).min(n);
                let mut part = RowChunk::default();
                for ci in a..b {
                    part.row_ptr.push(part.cols.len());
                    let entries = want.then_some((&mut part.cols, &mut part.values));
                    let (value, own) = self.row(ci, &mut Sink::None, entries, &mut part.tot);
                    part.r.push(value);
                    part.own.push(own);
                }
                (a, part)
            })
            .collect();
        for (a, part) in chunks {
            r[a..a + part.r.len()].copy_from_slice(&part.r);
            if let Some(w) = weights.as_deref_mut() {
                let base = w.cols.len();
                w.row_ptr.extend(part.row_ptr.iter().map(|p| p + base));
                w.cols.extend_from_slice(&part.cols);
                w.values.extend_from_slice(&part.values);
                w.own[a..a + part.own.len()].copy_from_slice(&part.own);
            }
            tot.clamped += part.tot.clamped;
            tot.clamped_particle = tot.clamped_particle.or(part.tot.clamped_particle);
            tot.gamma_residual = tot.gamma_residual.max(part.tot.gamma_residual);
            tot.gamma_force_residual = tot.gamma_force_residual.max(part.tot.gamma_force_residual);
        }
    }

    /// The gamma row of candidate `ci`: its residual and the coefficient of its own force
    /// in the right-hand side; its Jacobian entries go to `sink`, its weights on the other
    /// contacts' forces to `entries` (if asked), its maxima and clamped angles to `tot`.
    fn row(
        &self,
        ci: usize,
        sink: &mut Sink<'_>,
        mut entries: Option<(&mut Vec<u32>, &mut Vec<Real>)>,
        tot: &mut NonlocalTotals,
    ) -> (Real, Real) {
        let (scene, nl, list, geo) = (self.scene, self.nl, self.list, self.geo);
        let (kappa, sigma, scale, jacobian) = (self.kappa, self.sigma, self.scale, self.jacobian);
        let c = &list.contacts()[ci];
        let gc = &geo[ci];
        let row = self.offset + ci;
        let mut own = 0.0;
        let mut value = self.gammas[ci];
        sink.push(row, row, kappa);
        let mut sides = [None, None];
        sides[0] = Some(c.i as usize);
        if let Other::Particle(j) = c.other {
            sides[1] = Some(j as usize);
        }
        if let Some(reach) = &self.reach
            && gc.p <= 0.0
            && gc.h_geom + sides.iter().flatten().map(|&p| reach[p]).sum::<Real>() < 0.0
        {
            // Open whatever its gamma: the row reads as if the right-hand side were
            // zero (relaxation sets this gamma to zero, with empty weights).
            return (kappa * value, own);
        }
        for p in sides.into_iter().flatten() {
            let pp = particle(scene, p);
            let f = scale / (pp.material.young_modulus * pp.radius);
            // Direction from p's centre to contact c, and its derivative data.
            let (e_c, q_c) = direction(list, geo, ci, p);
            let alpha = gc.a / pp.radius;
            let s = nl.self_term(&pp, alpha);
            // d alpha / d h_c
            let dalpha = gc.da / pp.radius;
            let mut d_gamma_c = 0.0; // d(bracket)/d gamma_c, also d/dh_geom,c
            // Self part (self-term form).
            if sigma == 0.0 {
                value -= f * gc.p * s.value;
                own += f * s.value;
                d_gamma_c += gc.k * s.value + gc.p * s.derivative * dalpha;
            }
            if let Some(closed) = &self.closed {
                for &(k, e_k, p_k) in closed.of(p) {
                    let k = k as usize;
                    if k == ci {
                        continue;
                    }
                    let mu = e_c.dot(&e_k);
                    let (w, clamped) = nl.cross_value(&pp, mu);
                    if clamped {
                        tot.clamped += 1;
                        tot.clamped_particle.get_or_insert(p as u32);
                    }
                    let coef = w - sigma * s.value * mu;
                    value -= f * p_k * coef;
                    if let Some((cols, values)) = entries.as_mut() {
                        cols.push(k as u32);
                        values.push(f * coef);
                    }
                }
                continue;
            }
            for side in &self.sides[p] {
                let k = side.contact;
                if k == ci {
                    continue;
                }
                let gk = &geo[k];
                // An open contact adds nothing to the residual; a Jacobian still emits
                // its (zero) entries, to keep the recorded sequence.
                if !jacobian && gk.p <= 0.0 {
                    continue;
                }
                let (e_k, q_k) = direction(list, geo, k, p);
                let mu = e_c.dot(&e_k);
                let closed = gk.p > 0.0 || gk.k > 0.0;
                let (w, wd) = if closed {
                    let w = nl.cross(&pp, mu);
                    if w.clamped {
                        tot.clamped += 1;
                        tot.clamped_particle.get_or_insert(p as u32);
                    }
                    (w.value, w.derivative)
                } else {
                    (0.0, 0.0)
                };
                let coef = w - sigma * s.value * mu;
                value -= f * gk.p * coef;
                if let Some((cols, values)) = entries.as_mut() {
                    cols.push(k as u32);
                    values.push(f * coef);
                }
                if !jacobian {
                    continue;
                }
                // d/d gamma_k and d/dh_geom,k
                let d_pk = coef * gk.k;
                sink.push(row, self.offset + k, -kappa * f * d_pk);
                // d/d mu
                let d_mu = gk.p * (wd - sigma * s.value);
                // d/d alpha_c (paper form)
                d_gamma_c += -sigma * gk.p * mu * s.derivative * dalpha;
                // Gradients with respect to centres: p, q_c (other body of c), q_k.
                let mut g_p = Vec3::zeros();
                let mut g_qc = Vec3::zeros();
                let mut g_qk = Vec3::zeros();
                // h_geom,k through P_k.
                dh_geom(list, geo, k, p, d_pk, &mut g_p, &mut g_qk);
                // mu through e_c and e_k.
                de_dot(geo, ci, q_c, &e_k, d_mu, &mut g_p, &mut g_qc);
                de_dot(geo, k, q_k, &e_c, d_mu, &mut g_p, &mut g_qk);
                sink.vec_row(row, 3 * p, &(-g_p * (kappa * f)));
                // Other bodies: walls have no unknowns; emit anyway on p to keep the
                // sequence fixed (zero values).
                sink.vec_row(row, 3 * q_c.unwrap_or(p), &(-g_qc * (kappa * f)));
                sink.vec_row(row, 3 * q_k.unwrap_or(p), &(-g_qk * (kappa * f)));
            }
            if !jacobian {
                continue;
            }
            // Everything that depends on h_c: gamma_c and the centres of c.
            sink.push(row, row, -kappa * f * d_gamma_c);
            let mut g_i = Vec3::zeros();
            let mut g_j = Vec3::zeros();
            dh_geom_first(list, geo, ci, d_gamma_c, &mut g_i, &mut g_j);
            sink.vec_row(row, 3 * c.i as usize, &(-g_i * (kappa * f)));
            let j_or_i = match c.other {
                Other::Particle(j) => j as usize,
                Other::Wall(_) => c.i as usize,
            };
            sink.vec_row(row, 3 * j_or_i, &(-g_j * (kappa * f)));
        }
        tot.gamma_residual = tot.gamma_residual.max(value.abs());
        tot.gamma_force_residual = tot.gamma_force_residual.max(value.abs() * gc.k);
        (kappa * value, own)
    }
}

/// The closed contacts of each particle at one state: (contact, unit direction from the
/// particle's centre to the contact, force), particle by particle, in increasing order of
/// the contact. Gathered from the candidates in one part, or in two (the first and the
/// second half of the candidates, at the same time): a particle's contacts are then those
/// of the first part, followed by those of the second.
struct ClosedSides {
    first: SidesPart,
    second: Option<SidesPart>,
}

/// One part of [`ClosedSides`]: particle p's items at `items[start[p]..start[p + 1]]`.
struct SidesPart {
    start: Vec<usize>,
    items: Vec<(u32, Vec3, Real)>,
}

impl SidesPart {
    fn of(&self, p: usize) -> &[(u32, Vec3, Real)] {
        &self.items[self.start[p]..self.start[p + 1]]
    }
}

impl ClosedSides {
    fn of(&self, p: usize) -> impl Iterator<Item = &(u32, Vec3, Real)> {
        let second = self.second.as_ref().map_or(&[][..], |s| s.of(p));
        self.first.of(p).iter().chain(second)
    }

    /// The sum of each particle's contact forces, in the order of its contacts, and, if
    /// `r` is given, its force row (2a) there (three per particle, zeroed); the particles
    /// in two halves on two threads if `halves`. The rows are those of
    /// [`NonlocalLayout::force_rows`] on a residual whose every candidate is closed or
    /// carries no force: each adds its contacts' forces in the same order, and `r + P e`
    /// with e = -n is `r - P n` to the bit.
    fn rows_and_loads(&self, r: Option<&mut [Real]>, halves: bool) -> Vec<Real> {
        let n = self.first.start.len() - 1;
        let mut load = vec![0.0; n];
        let sums = |first: usize, mut r: Option<&mut [Real]>, load: &mut [Real]| {
            for (p, load) in (first..).zip(load) {
                let row = r.as_deref_mut().map(|r| &mut r[3 * (p - first)..][..3]);
                match row {
                    Some(row) => {
                        row.fill(0.0);
                        for &(_, e, f) in self.of(p) {
                            for a in 0..3 {
                                row[a] += f * e[a];
                            }
                            *load += f;
                        }
                    }
                    None => self.of(p).for_each(|&(_, _, f)| *load += f),
                }
            }
        };
        let mid = n / 2;
        let (r_lo, r_hi) = match r {
            Some(r) => {
                let (lo, hi) = r.split_at_mut(3 * mid);
                (Some(lo), Some(hi))
            }
            None => (None, None),
        };
        let (load_lo, load_hi) = load.split_at_mut(mid);
        both_if(
            halves,
            || sums(0, r_lo, load_lo),
            || sums(mid, r_hi, load_hi),
        );
        load
    }
}

impl NonlocalLayout {
    /// Gathered by a counting sort over the candidates in order, each closed one written to
    /// both its particles: the same items in the same order as walking each particle's
    /// sides, whose contacts are in increasing order too, without the random reads of the
    /// candidates' records that walk makes. In two parts at the same time if `halves`.
    fn closed_sides(&self, list: &ContactList, geo: &[Geo], halves: bool) -> ClosedSides {
        let n = self.sides.len();
        let part = |range: std::ops::Range<usize>| {
            let candidates = list.contacts()[range.clone()]
                .iter()
                .zip(&geo[range.clone()]);
            let mut start = vec![0; n + 1];
            for (c, g) in candidates.clone() {
                if g.p > 0.0 {
                    start[c.i as usize + 1] += 1;
                    if let Other::Particle(j) = c.other {
                        start[j as usize + 1] += 1;
                    }
                }
            }
            for p in 0..n {
                start[p + 1] += start[p];
            }
            let mut next = start[..n].to_vec();
            let mut items = vec![(0, Vec3::zeros(), 0.0); start[n]];
            for (k, (c, g)) in range.zip(candidates) {
                if g.p > 0.0 {
                    let i = c.i as usize;
                    items[next[i]] = (k as u32, direction_of(c, g, i).0, g.p);
                    next[i] += 1;
                    if let Other::Particle(j) = c.other {
                        let j = j as usize;
                        items[next[j]] = (k as u32, direction_of(c, g, j).0, g.p);
                        next[j] += 1;
                    }
                }
            }
            SidesPart { start, items }
        };
        let len = list.len();
        if halves {
            let (first, second) = both(|| part(0..len / 2), || part(len / 2..len));
            ClosedSides {
                first,
                second: Some(second),
            }
        } else {
            ClosedSides {
                first: part(0..len),
                second: None,
            }
        }
    }
}

/// For each particle, the largest overlap change its contact forces can make through the
/// nonlocal terms: scale bound / (E R) times `load`, the sum of its contact forces; None
/// when the law gives no finite bound.
fn reach(scene: &Scene, nl: &dyn NonlocalCoupling, mut load: Vec<Real>) -> Option<Vec<Real>> {
    let scale = nl.scale();
    for (p, l) in load.iter_mut().enumerate() {
        let pp = particle(scene, p);
        let bound = nl.influence_bound(&pp);
        if !bound.is_finite() {
            return None;
        }
        *l *= scale * bound / (pp.material.young_modulus * pp.radius);
    }
    Some(load)
}

/// Unit direction from the centre of particle `p` to contact `k`, and the other particle of
/// the contact (None for a wall).
fn direction(list: &ContactList, geo: &[Geo], k: usize, p: usize) -> (Vec3, Option<usize>) {
    direction_of(&list.contacts()[k], &geo[k], p)
}

/// [`direction`] of the candidate `c` with the geometry `g`.
fn direction_of(c: &Contact, g: &Geo, p: usize) -> (Vec3, Option<usize>) {
    match c.other {
        // n points from j to i; from i the contact is at -n, from j at +n.
        Other::Particle(j) if c.i as usize == p => (-g.n, Some(j as usize)),
        Other::Particle(_) => (g.n, Some(c.i as usize)),
        Other::Wall(_) => (-g.n, None),
    }
}

/// Adds `d * d h_geom,k / dx` to the gradients of `p` (a particle of k) and of k's other
/// particle.
fn dh_geom(
    list: &ContactList,
    geo: &[Geo],
    k: usize,
    p: usize,
    d: Real,
    g_p: &mut Vec3,
    g_q: &mut Vec3,
) {
    let c = &list.contacts()[k];
    let n = geo[k].n;
    match c.other {
        Other::Particle(_) => {
            // dh/dx_i = -n, dh/dx_j = +n.
            if c.i as usize == p {
                *g_p -= n * d;
                *g_q += n * d;
            } else {
                *g_p += n * d;
                *g_q -= n * d;
            }
        }
        Other::Wall(_) => *g_p -= n * d,
    }
}

/// Adds `d * d h_geom,c / dx` to the gradients of c's particle i and c's particle j.
fn dh_geom_first(
    list: &ContactList,
    geo: &[Geo],
    c: usize,
    d: Real,
    g_i: &mut Vec3,
    g_j: &mut Vec3,
) {
    let n = geo[c].n;
    *g_i -= n * d;
    if let Other::Particle(_) = list.contacts()[c].other {
        *g_j += n * d;
    }
}

/// Adds `d * (d e_pk/dx)^T v` for the direction e_pk from particle p to contact k, to the
/// gradients of p and of k's other particle q (if any).
fn de_dot(
    geo: &[Geo],
    k: usize,
    q: Option<usize>,
    v: &Vec3,
    d: Real,
    g_p: &mut Vec3,
    g_q: &mut Vec3,
) {
    let g = &geo[k];
    match q {
        Some(_) => {
            // e = (x_q - x_p)/r (up to the sign convention of n, which the projector ignores
            // only if the sign of e is used consistently): D = (I - e e^T)/r is the same for
            // e and -e, and de/dx_q = D for e = (x_q - x_p)/r.
            let dm = (Mat3::identity() - g.n * g.n.transpose()) / g.dist;
            let t = dm * v * d;
            *g_q += t;
            *g_p -= t;
        }
        None => {
            // e = -nu(x_p): de/dx_p = -H.
            *g_p -= g.hess * v * d;
        }
    }
}

#[cfg(test)]
mod tests {
    use grainpress_core::Material;
    use grainpress_geom::{NeighbourSearch, Wall};
    use grainpress_law_nonlocal::Nonlocal;

    use super::*;

    /// A residual's gamma rows taken in parallel chunks give the serial pass's residual,
    /// weights and totals bit for bit, whatever the chunk size and the number of threads.
    #[test]
    fn parallel_residual_rows_match_the_serial_pass() {
        let (r0, n_side) = (1.0e-4, 5);
        let mut centers = Vec::new();
        let mut radii = Vec::new();
        for i in 0..n_side {
            for j in 0..n_side {
                for k in 0..2 {
                    let jitter = 3e-3 * r0 * ((i * 7 + j * 3 + k * 5) as Real).sin();
                    let r = r0 * (1.0 + 0.05 * (((i + 2 * j + 3 * k) % 4) as Real));
                    // A spacing a little below two radii: most neighbours overlap.
                    let x = 1.97 * r0 * Vec3::new(i as Real, j as Real, k as Real);
                    centers.push(x + Vec3::new(jitter, -jitter, 0.5 * jitter) + Vec3::z() * r);
                    radii.push(r);
                }
            }
        }
        let scene = Scene {
            materials: vec![
                Material {
                    young_modulus: 7e9,
                    poisson_ratio: 0.35,
                };
                centers.len()
            ],
            centers,
            radii,
            walls: vec![Wall::plane("floor", Vec3::zeros(), Vec3::z())],
        };
        let mut law = Nonlocal::new(NonlocalForm::SelfTerm, 1.0);
        law.prepare(&scene.materials[..1]);
        let list = ContactList::build(&scene, &mut NeighbourSearch::new(), 0.2 * r0);
        let mut u: Vec<Real> = scene.centers.iter().flat_map(|x| [x.x, x.y, x.z]).collect();
        // Gammas of both signs, some large enough to close an open candidate.
        u.extend((0..list.len()).map(|c| 2e-7 * r0 * ((c % 11) as Real - 3.0)));
        let residual = |split: RowSplit, threads: usize| {
            let mut r = vec![0.0; u.len()];
            let mut w = GammaWeights::default();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            let tot = pool.install(|| {
                let mut layout = NonlocalLayout::new(scene.len(), &list);
                layout.split = split;
                layout.residual(&scene, &law, &law, &list, 1e9, &u, &mut r, Some(&mut w))
            });
            (r, w, tot)
        };
        let serial = residual(
            RowSplit {
                from: usize::MAX,
                chunk: 1,
            },
            1,
        );
        assert!(
            list.len() > 100 && serial.2.closed > 50,
            "{} {}",
            list.len(),
            serial.2.closed
        );
        assert!(serial.1.cols.len() > 200 && serial.2.gamma_residual > 0.0);
        for (chunk, threads) in [
            (1, 2),
            (7, 2),
            (64, 3),
            (list.len(), 2),
            (10 * list.len(), 4),
        ] {
            let parallel = residual(RowSplit { from: 0, chunk }, threads);
            assert!(parallel == serial, "chunk {chunk}, {threads} threads");
        }
    }

    /// W P in two halves on two threads gives the values of one pass, and those of the
    /// rows written out.
    #[test]
    fn gamma_weights_apply_in_halves_as_in_one_pass() {
        let n = RowSplit::default().from + 1_001;
        let mut w = GammaWeights::default();
        for c in 0..n {
            w.row_ptr.push(w.cols.len());
            for k in 0..(c % 7) {
                w.cols.push(((c * 31 + k * 977) % n) as u32);
                w.values.push(1e-9 * ((c + k) as Real).sin());
            }
            w.own.push(2e-9 * (c as Real).cos());
        }
        w.row_ptr.push(w.cols.len());
        let forces: Vec<Real> = (0..n).map(|c| 1e-3 * ((c % 13) as Real + 0.5)).collect();
        let apply = |threads: usize| {
            let mut gammas = vec![Real::NAN; n];
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool")
                .install(|| w.apply(&forces, &mut gammas));
            gammas
        };
        let one = apply(1);
        let written_out: Vec<Real> = (0..n)
            .map(|c| {
                let (a, b) = (w.row_ptr[c], w.row_ptr[c + 1]);
                let mut g = 0.0;
                for (k, v) in w.cols[a..b].iter().zip(&w.values[a..b]) {
                    g += v * forces[*k as usize];
                }
                w.own[c] * forces[c] + g
            })
            .collect();
        assert_eq!(one, written_out);
        assert_eq!(apply(2), one);
    }
}
