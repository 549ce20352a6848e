//! The mechanical system: a scene, a law, its candidate contacts and the equilibrium
//! problem handed to the solver.

use std::sync::Arc;
use std::time::Instant;

use grainpress_contact::{ContactLaw, Coupling};
use grainpress_core::{Real, Vec3};
use grainpress_geom::NeighbourSearch;
use grainpress_solver::{
    CscPattern, Evaluation, LinearSolver, Newton, Outcome, PhaseTimes, Problem,
};
use serde::{Deserialize, Serialize};

use crate::contacts::{ContactList, Other};
use crate::pairwise::{self, PairwiseLayout};
use crate::scene::Scene;

/// When an equilibrium counts as reached.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerance {
    /// Largest force imbalance of any particle, relative to the mean contact force.
    pub relative: Real,
    /// Absolute floor of the imbalance, as a fraction of the force scale E* R^2: governs
    /// steps that carry (almost) no load.
    pub absolute: Real,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self { relative: 1e-8, absolute: 1e-12 }
    }
}

/// Settings of the system that do not belong to the law.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemConfig {
    /// Convergence tolerance.
    pub tolerance: Tolerance,
    /// Neighbour-list margin (gap below which a pair is a candidate), in mean radii.
    pub neighbour_margin: Real,
}

impl Default for SystemConfig {
    fn default() -> Self {
        Self { tolerance: Tolerance::default(), neighbour_margin: 0.15 }
    }
}

/// Measured work of the system, accumulated over solves.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct SystemCounters {
    /// Neighbour-list builds.
    pub neighbour_builds: u64,
    /// Seconds in neighbour search.
    pub neighbour_s: f64,
    /// Newton phase times.
    pub newton: PhaseTimes,
}

/// The result of [`System::solve`].
#[derive(Clone, Debug, Serialize)]
pub struct SolveReport {
    /// The last Newton outcome.
    pub outcome: Outcome,
    /// Newton iterations over all re-solves.
    pub iterations: usize,
    /// Times the neighbour list was rebuilt because bodies moved during the solve.
    pub rebuilds: usize,
}

/// A scene with its law and contacts, ready to be solved for static equilibrium.
#[derive(Debug)]
pub struct System {
    /// The bodies; `scene.centers` hold the current (last solved) positions.
    pub scene: Scene,
    law: Box<dyn ContactLaw>,
    config: SystemConfig,
    search: NeighbourSearch,
    list: ContactList,
    layout: Option<PairwiseLayout>,
    /// Work counters.
    pub counters: SystemCounters,
}

/// Everything that evolves during a run: enough to resume it exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Sphere centres.
    pub centers: Vec<Vec3>,
    /// Walls (positions of moving walls).
    pub walls: Vec<grainpress_geom::Wall>,
}

/// Converged state of one contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactState {
    /// The particle.
    pub i: u32,
    /// What it touches.
    pub other: Other,
    /// Geometric overlap, metres.
    pub overlap: Real,
    /// Nonlocal term gamma (zero for pairwise laws), metres.
    pub gamma: Real,
    /// Normal force, newtons.
    pub force: Real,
    /// Contact radius, metres.
    pub radius: Real,
    /// Unit direction of the force on particle `i`.
    pub normal: Vec3,
}

impl System {
    /// Builds the system; finds the initial contacts.
    pub fn new(scene: Scene, law: Box<dyn ContactLaw>, config: SystemConfig) -> Self {
        let mut s = Self {
            scene,
            law,
            config,
            search: NeighbourSearch::new(),
            list: ContactList::default(),
            layout: None,
            counters: SystemCounters::default(),
        };
        s.rebuild();
        s
    }

    /// A copy of the evolving state.
    pub fn save_state(&self) -> State {
        State { centers: self.scene.centers.clone(), walls: self.scene.walls.clone() }
    }

    /// Restores a state saved by [`System::save_state`].
    pub fn restore_state(&mut self, state: &State) {
        self.scene.centers.clone_from(&state.centers);
        self.scene.walls.clone_from(&state.walls);
    }

    /// The contact law.
    pub fn law(&self) -> &dyn ContactLaw {
        self.law.as_ref()
    }

    /// The candidate contacts.
    pub fn contacts(&self) -> &ContactList {
        &self.list
    }

    /// The configuration.
    pub fn config(&self) -> &SystemConfig {
        &self.config
    }

    fn rebuild(&mut self) {
        let t = Instant::now();
        let margin = self.config.neighbour_margin * self.scene.mean_radius();
        self.list = ContactList::build(&self.scene, &mut self.search, margin);
        self.layout = match self.law.coupling() {
            Coupling::Pairwise => Some(PairwiseLayout::new(self.scene.len(), &self.list)),
            Coupling::PerParticle => None,
        };
        self.counters.neighbour_builds += 1;
        self.counters.neighbour_s += t.elapsed().as_secs_f64();
    }

    /// Rebuilds the candidate contacts if bodies moved too far since they were found.
    pub fn refresh_contacts(&mut self) -> bool {
        if self.list.is_stale(&self.scene) {
            self.rebuild();
            true
        } else {
            false
        }
    }

    fn positions(&self) -> Vec<Real> {
        self.scene.centers.iter().flat_map(|x| [x.x, x.y, x.z]).collect()
    }

    fn set_positions(&mut self, u: &[Real]) {
        for (i, x) in self.scene.centers.iter_mut().enumerate() {
            *x = Vec3::new(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
        }
    }

    /// Solves for static equilibrium from the current positions. If bodies move beyond the
    /// neighbour margin during the solve, the contacts are rebuilt and the solve resumed.
    pub fn solve(&mut self, newton: &Newton, linear: &mut dyn LinearSolver) -> SolveReport {
        let mut rebuilds = 0;
        let mut iterations = 0;
        self.refresh_contacts();
        loop {
            let mut u = self.positions();
            let outcome = {
                let mut p = PairwiseProblem::new(self);
                newton.solve(&mut p, linear, &mut u)
            };
            self.counters.newton.accumulate(&outcome.times);
            iterations += outcome.iterations;
            self.set_positions(&u);
            if !outcome.converged() || !self.refresh_contacts() || rebuilds >= 20 {
                return SolveReport { outcome, iterations, rebuilds };
            }
            rebuilds += 1;
        }
    }

    /// The equilibrium problem at the current contacts, as the solver sees it (for external
    /// solvers and tangent checks). Unknowns: the centres, flattened (x0, y0, z0, x1, ...).
    pub fn problem(&self) -> impl Problem + '_ {
        PairwiseProblem::new(self)
    }

    /// Current positions flattened as the problem's unknowns.
    pub fn unknowns(&self) -> Vec<Real> {
        self.positions()
    }

    /// Net force on each particle at the current positions (zero at equilibrium).
    pub fn imbalance(&self) -> Vec<Vec3> {
        let u = self.positions();
        let mut r = vec![0.0; u.len()];
        let mut p = PairwiseProblem::new(self);
        p.evaluate(&u, &mut r, None);
        r.chunks(3).map(|c| -Vec3::new(c[0], c[1], c[2])).collect()
    }

    /// The closed contacts at the current positions.
    pub fn contact_states(&self) -> Vec<ContactState> {
        let law = self.law.as_ref();
        let s = &self.scene;
        let mut out = Vec::new();
        for c in &self.list.contacts {
            let i = c.i as usize;
            let xi = s.centers[i];
            let (h, normal) = match c.other {
                Other::Particle(j) => {
                    let d = xi - s.centers[j as usize];
                    let dist = d.norm();
                    (s.radii[i] + s.radii[j as usize] - dist, d / dist)
                }
                Other::Wall(w) => {
                    let wall = &s.walls[w as usize];
                    (s.radii[i] - wall.signed_distance(&xi), wall.normal_at(&xi))
                }
            };
            if h <= 0.0 {
                continue;
            }
            let force = law.normal_force(&c.pair, h).force;
            let radius = law.contact_radius(&c.pair, h).0;
            out.push(ContactState { i: c.i, other: c.other, overlap: h, gamma: 0.0, force, radius, normal });
        }
        out
    }
}

/// The equilibrium problem of a pairwise law, as the solver sees it.
struct PairwiseProblem<'a> {
    sys: &'a System,
    pattern: Arc<CscPattern>,
    force_floor: Real,
}

impl<'a> PairwiseProblem<'a> {
    fn new(sys: &'a System) -> Self {
        let layout = sys.layout.as_ref().expect("pairwise layout");
        let force_floor = sys.config.tolerance.absolute * sys.scene.force_scale();
        Self { sys, pattern: layout.pattern.clone(), force_floor }
    }
}

impl Problem for PairwiseProblem<'_> {
    fn len(&self) -> usize {
        3 * self.sys.scene.len()
    }

    fn symmetric(&self) -> bool {
        true
    }

    fn pattern(&self) -> Arc<CscPattern> {
        self.pattern.clone()
    }

    fn evaluate(&mut self, u: &[Real], r: &mut [Real], jac: Option<&mut [Real]>) -> Evaluation {
        let s = self.sys;
        let layout = s.layout.as_ref().expect("pairwise layout");
        let tot = pairwise::evaluate(&s.scene, s.law.as_ref(), &s.list, layout, u, r, jac);
        let max_imbalance =
            r.chunks(3).map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()).fold(0.0, Real::max);
        let mean = if tot.closed > 0 { tot.force_sum / tot.closed as Real } else { 0.0 };
        let tol = (s.config.tolerance.relative * mean).max(self.force_floor);
        Evaluation { energy: tot.energy, error: max_imbalance / tol }
    }
}
