//! The mechanical system: a scene, a law, its candidate contacts and the equilibrium
//! problem handed to the solver.

use std::sync::Arc;
use std::time::Instant;

use grainpress_contact::{ContactLaw, Coupling};
use grainpress_core::{Real, Vec3};
use grainpress_geom::NeighbourSearch;
use grainpress_solver::{
    CscPattern, Evaluation, LinearSolvers, Newton, Outcome, PhaseTimes, Problem, Status,
};
use serde::{Deserialize, Serialize};

use crate::contacts::{ContactList, Other};
use crate::nonlocal::{GammaWeights, NonlocalLayout};
use crate::pairwise::{self, PairwiseLayout};
use crate::relax::{CHECK_EVERY, COUPLED_CHECK_EVERY, Fire, RelaxConfig, Stop};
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
        Self {
            relative: 1e-8,
            absolute: 1e-12,
        }
    }
}

/// Which Jacobian the Newton iteration factorises (pairwise laws).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tangent {
    /// The exact Hessian of the energy, including the geometric (initial-stress) terms
    /// -(P/r)(I - n n^T), which make it indefinite once contacts carry load.
    Exact,
    /// The material part only, sum k n n^T: positive semi-definite, so the damped matrix is
    /// always positive definite and Cholesky never fails; but the dropped terms matter in the
    /// soft modes of a bed near jamming, where it converges only linearly.
    Material,
    /// The exact Hessian, falling back to the material part for an iteration where the exact
    /// one is indefinite (away from a stable equilibrium): robust far from the solution,
    /// quadratic near it.
    #[default]
    Auto,
}

/// Settings of the system that do not belong to the law.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemConfig {
    /// Convergence tolerance.
    pub tolerance: Tolerance,
    /// Neighbour-list margin (gap below which a pair is a candidate), in mean radii.
    pub neighbour_margin: Real,
    /// Jacobian used by Newton for pairwise laws.
    pub tangent: Tangent,
    /// FIRE relaxation before each Newton solve.
    pub relax: RelaxConfig,
}

impl Default for SystemConfig {
    fn default() -> Self {
        Self {
            tolerance: Tolerance::default(),
            neighbour_margin: 0.15,
            tangent: Tangent::default(),
            relax: RelaxConfig::default(),
        }
    }
}

impl SystemConfig {
    /// The first setting `law` cannot take, as "field = value is invalid with this law:
    /// why" (`None`: it takes them all). [`System::new`] warns and ignores such a setting;
    /// the driver rejects it with the config's name.
    pub fn conflict(&self, law: &dyn ContactLaw) -> Option<&'static str> {
        (!self.relax.newton_far && law.nonlocal().is_some()).then_some(
            "relax.newton_far = false is invalid with this law: it applies to pairwise laws \
             only (a per-particle law's solve far from balance starts with Newton at held gammas)",
        )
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
    /// Seconds in FIRE relaxation.
    pub relax_s: f64,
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
    /// FIRE iterations made before Newton.
    pub relax_iterations: usize,
}

/// The balance of a bed at its current positions ([`System::balance`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Balance {
    /// Net force on each particle (zero at equilibrium).
    pub imbalance: Vec<Vec3>,
    /// Whether the relative part of the tolerance sets the imbalance the solver accepts
    /// ([`System::relative_tolerance_governs`]).
    pub relative_tolerance_governs: bool,
}

/// The state of least error a solve has passed through.
#[derive(Default)]
struct Best {
    kept: Option<(Real, State)>,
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
    /// Jacobian layout of a pairwise law, built when Newton first needs it after a rebuild
    /// (relaxation rebuilds the list often and never assembles a Jacobian).
    layout: std::cell::OnceCell<PairwiseLayout>,
    nonlocal: Option<NonlocalLayout>,
    /// Gamma of each candidate contact (per-particle laws only), aligned with the list.
    gammas: Vec<Real>,
    /// The state the last solve left (or the one built or restored) carried no load above
    /// the force floor: the bed is below jamming (per-particle laws only). A function of the
    /// state, so a resumed run sees what the uninterrupted one saw.
    unloaded: bool,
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
    /// Nonlocal term of each candidate contact, by contact (per-particle laws only).
    #[serde(default)]
    pub gammas: Vec<(u32, Other, Real)>,
    /// Centres at which the candidate contacts were found: a restored system finds the same
    /// candidates, in the same order, and so repeats the arithmetic of the saved one
    /// exactly. Empty: the candidates are found again where needed.
    #[serde(default)]
    pub list_centers: Vec<Vec3>,
    /// Walls at which the candidate contacts were found (with `list_centers`).
    #[serde(default)]
    pub list_walls: Vec<grainpress_geom::Wall>,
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
    pub fn new(scene: Scene, mut law: Box<dyn ContactLaw>, config: SystemConfig) -> Self {
        let mut materials = scene.materials.clone();
        materials.dedup();
        law.prepare(&materials);
        let mut s = Self {
            scene,
            law,
            config,
            search: NeighbourSearch::with_shell(),
            list: ContactList::default(),
            layout: std::cell::OnceCell::new(),
            nonlocal: None,
            gammas: Vec::new(),
            unloaded: true,
            counters: SystemCounters::default(),
        };
        s.rebuild();
        s.unloaded = s.unloaded_now();
        s
    }

    /// A copy of the evolving state.
    pub fn save_state(&self) -> State {
        let gammas = self.save_gammas();
        let (list_centers, list_walls) = self.list.origin();
        State {
            centers: self.scene.centers.clone(),
            walls: self.scene.walls.clone(),
            gammas,
            list_centers: list_centers.to_vec(),
            list_walls: list_walls.to_vec(),
        }
    }

    /// Restores a state saved by [`System::save_state`], with the candidate contacts it had.
    pub fn restore_state(&mut self, state: &State) {
        let fits = state.list_centers.len() == self.scene.len()
            && state.list_walls.len() == self.scene.walls.len();
        if fits && self.list.origin() != (&state.list_centers[..], &state.list_walls[..]) {
            self.scene.centers.clone_from(&state.list_centers);
            self.scene.walls.clone_from(&state.list_walls);
            self.rebuild();
        }
        self.scene.centers.clone_from(&state.centers);
        self.scene.walls.clone_from(&state.walls);
        if self.list.is_stale(&self.scene) {
            self.rebuild();
        }
        self.set_gammas(&state.gammas);
        self.unloaded = self.unloaded_now();
    }

    fn set_gammas(&mut self, by_contact: &[(u32, Other, Real)]) {
        if self.nonlocal.is_none() {
            return;
        }
        let key = ContactList::order_key;
        let sorted = by_contact
            .windows(2)
            .all(|w| key(w[0].0, w[0].1) < key(w[1].0, w[1].1))
            && self.list.is_in_order();
        if !sorted {
            // A state from elsewhere, in another order.
            let map: std::collections::HashMap<(u32, Other), Real> =
                by_contact.iter().map(|&(i, o, g)| ((i, o), g)).collect();
            self.gammas = self
                .list
                .contacts()
                .iter()
                .map(|c| map.get(&(c.i, c.other)).copied().unwrap_or(0.0))
                .collect();
            return;
        }
        // Both lists in the candidates' order (every rebuild): one merge, no hashing.
        let mut from = by_contact.iter().peekable();
        self.gammas = self
            .list
            .contacts()
            .iter()
            .map(|c| {
                let k = key(c.i, c.other);
                while from.next_if(|g| key(g.0, g.1) < k).is_some() {}
                from.next_if(|g| key(g.0, g.1) == k).map_or(0.0, |g| g.2)
            })
            .collect();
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
        let old = self.save_gammas();
        let margin = self.config.neighbour_margin * self.scene.mean_radius();
        self.list = ContactList::build(&self.scene, &mut self.search, margin);
        self.list.take_hertz_form(&*self.law);
        match (self.law.coupling(), self.law.nonlocal()) {
            (Coupling::PerParticle, Some(_)) => {
                self.layout = std::cell::OnceCell::new();
                self.nonlocal = Some(NonlocalLayout::new(self.scene.len(), &self.list));
                self.set_gammas(&old);
            }
            _ => {
                self.nonlocal = None;
                self.layout = std::cell::OnceCell::new();
            }
        }
        self.counters.neighbour_builds += 1;
        self.counters.neighbour_s += t.elapsed().as_secs_f64();
    }

    fn save_gammas(&self) -> Vec<(u32, Other, Real)> {
        if self.gammas.is_empty() {
            return Vec::new();
        }
        self.list
            .contacts()
            .iter()
            .zip(&self.gammas)
            .map(|(c, g)| (c.i, c.other, *g))
            .collect()
    }

    /// The Jacobian layout of a pairwise law at the current contacts.
    fn pairwise_layout(&self) -> &PairwiseLayout {
        self.layout
            .get_or_init(|| PairwiseLayout::new(&self.scene.centers, &self.list))
    }

    /// Stiffness that scales the gamma equations into forces: E* R.
    fn kappa(&self) -> Real {
        self.scene.force_scale() / self.scene.mean_radius()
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

    /// The unknowns: the centres, then the gammas of a per-particle law unless `frozen`.
    fn positions(&self, frozen: bool) -> Vec<Real> {
        let mut u: Vec<Real> = self
            .scene
            .centers
            .iter()
            .flat_map(|x| [x.x, x.y, x.z])
            .collect();
        if self.nonlocal.is_some() && !frozen {
            u.extend_from_slice(&self.gammas);
        }
        u
    }

    fn set_positions(&mut self, u: &[Real]) {
        let n = self.scene.len();
        for (i, x) in self.scene.centers.iter_mut().enumerate() {
            *x = Vec3::new(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
        }
        if self.nonlocal.is_some() && u.len() > 3 * n {
            self.gammas.clear();
            self.gammas.extend_from_slice(&u[3 * n..]);
        }
    }

    /// Solves for static equilibrium from the current positions. If bodies move beyond the
    /// neighbour margin during the solve, the contacts are rebuilt and the solve resumed.
    ///
    /// A solve that spends its iterations or rebuilds, or stagnates (`MaxIterations`,
    /// `Outdated`, `Stagnated`), leaves the system in the state of least error it passed
    /// through (after a relaxation or a Newton run), reported as its final error: Newton
    /// far from balance can raise the largest imbalance while it lowers the energy, and a
    /// caller that keeps an unconverged state should keep the best one.
    pub fn solve(&mut self, newton: &Newton, linear: &mut LinearSolvers) -> SolveReport {
        let mut best = Best::default();
        let mut report = self.solve_tracked(newton, linear, &mut best);
        if report.outcome.status.spent()
            && let Some((error, state)) = best.kept.take()
            && error < report.outcome.final_error()
        {
            self.restore_state(&state);
            let now = self.measure_now();
            tracing::debug!(
                from = report.outcome.final_error(),
                to = now.error,
                "unconverged solve: back to its state of least error"
            );
            report.outcome.errors.push(now.error);
            report.outcome.residual_norms.push(now.norm);
        }
        self.unloaded = self.unloaded_now();
        report
    }

    /// Keeps the current state in `best` if its error is the least so far.
    fn note(&self, best: &mut Best, error: Real) {
        if error.is_finite() && best.kept.as_ref().is_none_or(|(e, _)| error < *e) {
            best.kept = Some((error, self.save_state()));
        }
    }

    fn solve_tracked(
        &mut self,
        newton: &Newton,
        linear: &mut LinearSolvers,
        best: &mut Best,
    ) -> SolveReport {
        // Rebuilds interrupting Newton (bounded) and in all (reported).
        let (mut rebuilds, mut all_rebuilds) = (0, 0);
        let mut iterations = 0;
        self.refresh_contacts();
        // Below jamming (the bed's last balanced state carried no load above the force
        // floor), a per-particle law's nonlocal terms are far below the floor too: the
        // positions relax first with the gammas held, at a pairwise law's cost per
        // iteration, and the coupled relaxation goes on from there.
        let mut relax_iterations = if self.nonlocal.is_some() && self.unloaded {
            self.relax(&mut all_rebuilds, newton.deadline, Relaxation::HeldGammas)
        } else {
            0
        };
        relax_iterations += self.relax(&mut all_rebuilds, newton.deadline, Relaxation::HandOver);
        self.note(best, self.measure_now().error);
        // The run's time budget, checked after each relaxation (Newton checks it itself).
        let time_up = |sys: &Self, iterations, rebuilds, relax_iterations| {
            newton.past_deadline().then(|| SolveReport {
                outcome: {
                    let now = sys.measure_now();
                    Outcome::before_iterating(Status::TimeLimit, now.error, now.norm)
                },
                iterations,
                rebuilds,
                relax_iterations,
            })
        };
        if let Some(report) = time_up(self, iterations, all_rebuilds, relax_iterations) {
            return report;
        }
        let mut stagnations = 0;
        let mut frozen_solves = 0;
        loop {
            // A pairwise law's bed that relaxation left far from balance, with Newton kept
            // for beds nearer it (`newton_far` false): the solve ends here, unconverged.
            if self.nonlocal.is_none() && self.relaxes() && !self.config.relax.newton_far {
                let now = self.measure_now();
                if self.far_from_balance(&now) {
                    // At the level of the run log: it says why a step with Newton iterations
                    // to spend ends with none.
                    tracing::info!(
                        error = now.error,
                        ratio = now.ratio,
                        restart_ratio = self.config.relax.restart_ratio,
                        "relaxation left the bed far from balance: no Newton iteration (solver.relax.newton_far = false)"
                    );
                    return SolveReport {
                        outcome: Outcome::before_iterating(
                            Status::MaxIterations,
                            now.error,
                            now.norm,
                        ),
                        iterations,
                        rebuilds: all_rebuilds,
                        relax_iterations,
                    };
                }
            }
            // A per-particle law that relaxation left far from balance (at the jamming
            // onset, the largest imbalance above `restart_ratio` of the mean contact force,
            // where relaxation itself would restart rather than hand over): Newton on the
            // positions with the gammas held fixed first, a symmetric problem (Cholesky) as
            // cheap and robust as Hertz's, then relaxation again to move the gammas. Nearer
            // balance the coupled Newton takes over at once: a relaxation that handed over
            // leaves the imbalance a little above the hand-over level (its last check moved
            // the gammas), and a held-gamma Newton from there wanders off along the
            // network's soft modes while the coupled one converges in a few iterations.
            let frozen = self.nonlocal.is_some()
                && frozen_solves < MAX_FROZEN_SOLVES
                && self.far_from_balance(&self.measure_now());
            let mut u = self.positions(frozen);
            let mut outcome = {
                let mut p = EquilibriumProblem::new(self, frozen);
                let linear = linear.for_problem(p.symmetric());
                newton.solve(&mut p, linear, &mut u)
            };
            self.counters.newton.accumulate(&outcome.times);
            iterations += outcome.iterations;
            self.set_positions(&u);
            if !frozen {
                self.note(best, outcome.final_error());
            }
            if outcome.status == Status::TimeLimit {
                return SolveReport {
                    outcome,
                    iterations,
                    rebuilds: all_rebuilds,
                    relax_iterations,
                };
            }
            if self.nonlocal.is_some() && outcome.status == Status::NonFinite {
                // Relaxation let the gammas and forces grow without bound.
                tracing::warn!(
                    "no equilibrium: the nonlocal terms and the contact forces ran away to infinity (a limit point of the law)"
                );
                outcome.status = Status::Diverged;
                return SolveReport {
                    outcome,
                    iterations,
                    rebuilds: all_rebuilds,
                    relax_iterations,
                };
            }
            if frozen {
                frozen_solves += 1;
                tracing::debug!(status = ?outcome.status, iterations = outcome.iterations, "positions solved at fixed gammas");
                let failed = !(outcome.converged() || outcome.status == Status::Outdated);
                let before = self.measure_now();
                if self.refresh_contacts() {
                    all_rebuilds += 1;
                }
                relax_iterations += if failed {
                    self.relax(&mut all_rebuilds, newton.deadline, Relaxation::ToTolerance)
                } else {
                    self.relax(&mut all_rebuilds, newton.deadline, Relaxation::HandOver)
                };
                let after = self.measure_now();
                self.note(best, after.error);
                if let Some(report) = time_up(self, iterations, all_rebuilds, relax_iterations) {
                    return report;
                }
                if runs_away(
                    failed,
                    (before.error, before.mean),
                    (after.error, after.mean),
                ) {
                    tracing::warn!(
                        before = before.error,
                        after = after.error,
                        load_before = before.mean,
                        load_after = after.mean,
                        "no equilibrium: the nonlocal terms and the contact forces run away (a limit point of the law)"
                    );
                    outcome.status = Status::Diverged;
                    outcome.errors.push(after.error);
                    return SolveReport {
                        outcome,
                        iterations,
                        rebuilds: all_rebuilds,
                        relax_iterations,
                    };
                }
                continue;
            }
            // Only a per-particle law clamps its cross kernel; pairwise solves skip the
            // extra evaluation.
            let clamped = self.nonlocal.as_ref().and_then(|_| {
                let mut p = EquilibriumProblem::new(self, false);
                let mut r = vec![0.0; u.len()];
                p.evaluate(&u, &mut r, None);
                p.last_clamped
            });
            if let Some((count, particle)) = clamped {
                tracing::warn!(
                    count,
                    particle,
                    "contacts nearly at one spot on a particle: the cross kernel was clamped at its smallest angle"
                );
            }
            // Resume after a rebuild while the iterations spent stay within one solve's budget.
            let within = iterations < newton.config.max_iterations && rebuilds < MAX_REBUILDS;
            // Newton stagnating in a rearranging bed, or finding no descent even at its
            // largest damping (the coupled problem's merit, the squared residual, has no
            // descent along a damped step where its Jacobian is far from symmetric): back
            // to relaxation, a few times.
            if within
                && matches!(outcome.status, Status::Stagnated | Status::LineSearchFailed)
                && stagnations < MAX_STAGNATION_RELAXATIONS
                && self.relaxes()
            {
                self.refresh_contacts();
                relax_iterations +=
                    self.relax(&mut all_rebuilds, newton.deadline, Relaxation::ToTolerance);
                self.note(best, self.measure_now().error);
                stagnations += 1;
                if let Some(report) = time_up(self, iterations, all_rebuilds, relax_iterations) {
                    return report;
                }
                continue;
            }
            let resumable = outcome.converged()
                || (outcome.status == Status::Outdated
                    && iterations < newton.config.max_iterations);
            if !resumable || !self.refresh_contacts() || rebuilds >= MAX_REBUILDS {
                return SolveReport {
                    outcome,
                    iterations,
                    rebuilds: all_rebuilds,
                    relax_iterations,
                };
            }
            rebuilds += 1;
            all_rebuilds += 1;
            // The bodies moved far: a rearrangement, which relaxation does far more cheaply
            // than damped Newton steps cut to the trust region.
            relax_iterations +=
                self.relax(&mut all_rebuilds, newton.deadline, Relaxation::HandOver);
            self.note(best, self.measure_now().error);
            if let Some(report) = time_up(self, iterations, all_rebuilds, relax_iterations) {
                return report;
            }
        }
    }

    /// The convergence measures of the (coupled) equations at the current state.
    fn measure_now(&self) -> Measured {
        let u = self.positions(false);
        let mut r = vec![0.0; u.len()];
        let (e, ratio, mean) = EquilibriumProblem::new(self, false).scored(&u, &mut r, None, None);
        Measured {
            error: e.error,
            ratio,
            mean,
            norm: r.iter().map(|x| x * x).sum::<Real>().sqrt(),
        }
    }

    /// Whether a state is unconverged with its largest imbalance above `restart_ratio` of the
    /// mean contact force: where relaxation restarts rather than hands over, and Newton's
    /// iterations are of little use (a pairwise law with `newton_far` off skips them, a
    /// per-particle law first holds its gammas).
    fn far_from_balance(&self, now: &Measured) -> bool {
        now.error > 1.0 && now.ratio > self.config.relax.restart_ratio
    }

    /// True when solves start with FIRE relaxation (not disabled).
    fn relaxes(&self) -> bool {
        self.config.relax.max_iterations > 0
    }

    /// FIRE relaxation from the current state, rebuilding the contacts as the particles
    /// move; returns the iterations made. For a per-particle law the gammas follow the
    /// positions (unless `kind` holds them): at every convergence check each is set to the
    /// right-hand side of (2b), whose weights the same evaluation records, and every
    /// iteration in between moves them with its forces through those weights, so the forces
    /// stay those of the coupled equations while the bed rearranges. (Alternating full
    /// solves for the positions at fixed gammas with gamma updates, a staggered scheme,
    /// diverges at the jamming onset: near-floppy modes amplify every gamma update into
    /// large moves.)
    fn relax(
        &mut self,
        rebuilds: &mut usize,
        deadline: Option<Instant>,
        kind: Relaxation,
    ) -> usize {
        let frozen = kind == Relaxation::HeldGammas;
        let mut cfg = self.config.relax;
        if kind == Relaxation::ToTolerance {
            cfg.handover = 0.0;
        }
        if !self.relaxes() {
            return 0;
        }
        let t = Instant::now();
        let n3 = 3 * self.scene.len();
        let kappa = self.kappa();
        let coupled = self.nonlocal.is_some() && !frozen;
        let check_every = if coupled {
            COUPLED_CHECK_EVERY
        } else {
            CHECK_EVERY
        };
        let mut fire = Fire::new(self.scene.len());
        let mut weights = GammaWeights::default();
        // Held gammas stay in the system, where the frozen problem reads them; FIRE raises
        // the overlaps by a copy.
        let mut gammas = if frozen {
            self.gammas.clone()
        } else {
            std::mem::take(&mut self.gammas)
        };
        loop {
            let mut centers = self.scene.centers.clone();
            let trust = STEP_LIMIT_OF_MARGIN * self.list.margin();
            let mut u = vec![0.0; n3 + if coupled { gammas.len() } else { 0 }];
            let mut r = vec![0.0; u.len()];
            let stop = {
                let mut p = EquilibriumProblem::new(self, frozen);
                let force_floor = p.force_floor;
                let mut error = |c: &[Vec3], g: &mut [Real], w: &mut GammaWeights| {
                    for (k, x) in c.iter().enumerate() {
                        u[3 * k..3 * k + 3].copy_from_slice(x.as_slice());
                    }
                    if coupled {
                        u[n3..].copy_from_slice(g);
                    }
                    let (e, ratio) = p.measure_with(&u, &mut r, w);
                    if coupled && e.error > 1.0 {
                        // r = kappa (gamma - rhs of (2b)).
                        for (gi, ri) in g.iter_mut().zip(&r[n3..]) {
                            *gi -= ri / kappa;
                        }
                    }
                    (e.error, ratio, e.energy)
                };
                let list = &self.list;
                // A pairwise problem's checks take the measure from FIRE's own forces.
                let relative = self.config.tolerance.relative;
                let own = move |force_sum: Real, closed: usize| {
                    let (mean, tol, _) = accepted(relative, force_floor, force_sum, closed);
                    (mean, tol)
                };
                fire.run(
                    &self.scene,
                    self.law.as_ref(),
                    list,
                    &mut gammas,
                    &mut centers,
                    &cfg,
                    trust,
                    check_every,
                    &mut weights,
                    &mut error,
                    (!coupled).then_some(&own as &dyn Fn(Real, usize) -> (Real, Real)),
                    &|c: &[Vec3]| list.is_stale_for(c),
                    deadline,
                )
            };
            self.scene.centers = centers;
            if stop != Stop::Stale {
                break;
            }
            if frozen {
                self.rebuild();
                gammas = self.gammas.clone();
            } else {
                self.gammas = gammas;
                self.rebuild();
                gammas = std::mem::take(&mut self.gammas);
            }
            *rebuilds += 1;
        }
        if !frozen {
            self.gammas = gammas;
        }
        tracing::debug!(
            iterations = fire.iterations,
            uphill = fire.uphill,
            restarts = fire.restarts,
            first = fire.errors[0],
            last = fire.errors[fire.errors.len() - 1],
            "relaxation"
        );
        self.counters.relax_s += t.elapsed().as_secs_f64();
        fire.iterations
    }
    /// The equilibrium problem at the current contacts, as the solver sees it (for external
    /// solvers and tangent checks). Unknowns: the centres, flattened (x0, y0, z0, x1, ...).
    pub fn problem(&self) -> impl Problem + '_ {
        EquilibriumProblem::new(self, false)
    }

    /// What one of relaxation's convergence checks evaluates at the current state: the
    /// residual alone with, for a per-particle law, the gamma weights (into `weights`).
    /// Returns the error measure (in tolerances). For benchmarks of a check's cost.
    pub fn check(&self, weights: &mut GammaWeights) -> Real {
        let u = self.positions(false);
        let mut r = vec![0.0; u.len()];
        EquilibriumProblem::new(self, false)
            .measure_with(&u, &mut r, weights)
            .0
            .error
    }

    /// Current positions flattened as the problem's unknowns.
    pub fn unknowns(&self) -> Vec<Real> {
        self.positions(false)
    }

    /// Net force on each particle at the current positions (zero at equilibrium).
    pub fn imbalance(&self) -> Vec<Vec3> {
        self.balance().imbalance
    }

    /// Whether the relative part of the tolerance sets the imbalance the solver accepts at
    /// the current positions (its fraction of the mean contact force, against the absolute
    /// floor). Below the jamming onset the mean contact force is at round-off level and the
    /// floor does: there the imbalance over the mean force may exceed the relative tolerance.
    pub fn relative_tolerance_governs(&self) -> bool {
        self.residual_here().1
    }

    /// [`System::imbalance`] and [`System::relative_tolerance_governs`] from one evaluation
    /// of the residual (a step's statistics ask for both).
    pub fn balance(&self) -> Balance {
        let (r, relative_tolerance_governs) = self.residual_here();
        Balance {
            imbalance: r[..3 * self.scene.len()]
                .chunks(3)
                .map(|c| -Vec3::new(c[0], c[1], c[2]))
                .collect(),
            relative_tolerance_governs,
        }
    }

    /// The residual at the current positions, and whether the relative part of the tolerance
    /// governs there.
    fn residual_here(&self) -> (Vec<Real>, bool) {
        let u = self.positions(false);
        let mut r = vec![0.0; u.len()];
        let mut p = EquilibriumProblem::new(self, false);
        let (_, force_sum, closed, _) = p.assemble(&u, &mut r, None, self.config.tangent, None);
        (r, p.accepted(force_sum, closed).2)
    }

    /// Whether a per-particle law's bed carries no load above the force floor at the current
    /// positions (false for a pairwise law, whose solves do not ask).
    fn unloaded_now(&self) -> bool {
        self.nonlocal.is_some() && !self.relative_tolerance_governs()
    }

    /// The closed contacts at the current positions.
    pub fn contact_states(&self) -> Vec<ContactState> {
        let law = self.law.as_ref();
        let s = &self.scene;
        let mut out = Vec::new();
        for (ci, c) in self.list.contacts().iter().enumerate() {
            let gamma = self.gammas.get(ci).copied().unwrap_or(0.0);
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
            let force = law.normal_force(&c.pair, h + gamma).force;
            if force <= 0.0 {
                continue;
            }
            let radius = law.contact_radius(&c.pair, h + gamma).0;
            out.push(ContactState {
                i: c.i,
                other: c.other,
                overlap: h,
                gamma,
                force,
                radius,
                normal,
            });
        }
        out
    }
}

/// What a relaxation moves, and where it stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Relaxation {
    /// The law's own equations (coupled, for a per-particle law), handing over to Newton
    /// at the hand-over level.
    HandOver,
    /// The same after a Newton run that failed: without the hand-over, to the tolerance or
    /// a stall. The state Newton failed from was at the hand-over level already, so handing
    /// over again would return it untouched; the bed has a rearrangement left to make,
    /// which is relaxation's work.
    ToTolerance,
    /// The positions alone with the gammas of a per-particle law held at their values, the
    /// pairwise problem on raised overlaps, whose iterations and checks cost a pairwise
    /// law's; handing over.
    HeldGammas,
}

/// Neighbour-list rebuilds within one solve before it gives up.
const MAX_REBUILDS: usize = 200;

/// Times one solve goes back to FIRE relaxation from a Newton run that stagnated or whose
/// line search found no descent. Measured on the 1,000-sphere default scene (stagnation
/// alone): 5 turns 57 s with 3 step cuts into 41 s with none.
const MAX_STAGNATION_RELAXATIONS: usize = 5;

/// Newton solves of the positions at fixed gammas in one solve of a per-particle law (see
/// [`System::solve`]).
const MAX_FROZEN_SOLVES: usize = 5;

/// [`System::measure_now`]'s measures of a state.
struct Measured {
    /// The convergence measure (1 at the tolerance).
    error: Real,
    /// The largest imbalance over the mean contact force.
    ratio: Real,
    /// The mean contact force.
    mean: Real,
    /// The norm of the residual.
    norm: Real,
}

/// Growth of the mean contact force over one relaxation that, with the error growing too,
/// marks a nonlocal solve as running away ([`runs_away`]).
const RUNAWAY_LOAD_GROWTH: Real = 1.1;

/// Whether a nonlocal solve has no equilibrium (a limit point of the law): Newton at fixed
/// gammas, a convex problem, `failed`, and the relaxation with the gammas free that followed
/// took the (error, mean contact force) from `before` to `after`, making the error grow
/// while the load grew by more than [`RUNAWAY_LOAD_GROWTH`]: the gammas and the forces feed
/// each other instead of settling.
///
/// The error alone is not the sign: the step after the 40,000-sphere jamming onset is a bed
/// rearranging out of its compression, whose error moves between 1e4 and 1e7 tolerances from
/// one relaxation to the next while its forces fall. There the error's growth alone stopped
/// the nonlocal run with a limit point at rho 0.626, with contact forces of the order of
/// 1e-3 N. The 500-sphere bed of the same spheres loses its solution at a mean contact force
/// of about 22 N (nu 0.45, step 114, rho 0.89; physics.md 4.4), and there the forces
/// overflow: this rule is not what stops it.
fn runs_away(failed: bool, before: (Real, Real), after: (Real, Real)) -> bool {
    failed && after.0 > before.0 && after.1 > RUNAWAY_LOAD_GROWTH * before.1
}

/// Largest particle displacement per Newton step, as a fraction of the neighbour margin:
/// a trust region that keeps a floppy particle from jumping past neighbours the list has
/// not seen. Below the 45 % of the margin at which the list goes stale; measured on a
/// 300-sphere bed to rho 0.8 in 30 steps: 0.2 needs 6,124 Newton iterations, 0.25 4,772, 0.4
/// 3,926.
const STEP_LIMIT_OF_MARGIN: Real = 0.4;

/// From the summed force of the `closed` contacts: their mean force, the imbalance a
/// tolerance of `relative` times the mean force over `floor` accepts, and whether its
/// relative part sets it (else the absolute floor).
fn accepted(relative: Real, floor: Real, force_sum: Real, closed: usize) -> (Real, Real, bool) {
    let mean = if closed > 0 {
        force_sum / closed as Real
    } else {
        0.0
    };
    let relative = relative * mean;
    (mean, relative.max(floor), relative >= floor)
}

/// The equilibrium problem, as the solver sees it.
struct EquilibriumProblem<'a> {
    sys: &'a System,
    /// The gammas of a per-particle law are held at the system's values (not unknowns).
    frozen: bool,
    force_floor: Real,
    last_clamped: Option<(usize, u32)>,
}

impl<'a> EquilibriumProblem<'a> {
    fn new(sys: &'a System, frozen: bool) -> Self {
        let force_floor = sys.config.tolerance.absolute * sys.scene.force_scale();
        Self {
            sys,
            frozen,
            force_floor,
            last_clamped: None,
        }
    }
}

impl EquilibriumProblem<'_> {
    /// From the summed force of the `closed` contacts: their mean force, the imbalance the
    /// tolerance accepts, and whether its relative part sets it (else the absolute floor).
    fn accepted(&self, force_sum: Real, closed: usize) -> (Real, Real, bool) {
        accepted(
            self.sys.config.tolerance.relative,
            self.force_floor,
            force_sum,
            closed,
        )
    }

    /// The coupled layout, unless the system has none or its gammas are held fixed.
    fn coupled(&self) -> Option<&NonlocalLayout> {
        self.sys.nonlocal.as_ref().filter(|_| !self.frozen)
    }

    /// Residual and, if asked, Jacobian with `tangent`, by the system's layout; returns
    /// (energy, sum of contact forces, closed contacts, largest gamma-equation residual).
    fn assemble(
        &mut self,
        u: &[Real],
        r: &mut [Real],
        jac: Option<&mut [Real]>,
        tangent: Tangent,
        weights: Option<&mut GammaWeights>,
    ) -> (Option<Real>, Real, usize, Real) {
        let s = self.sys;
        match self.coupled() {
            Some(nl) => {
                let coupling = s.law.nonlocal().expect("per-particle law");
                let t = match jac {
                    Some(jac) => nl.evaluate(
                        &s.scene,
                        s.law.as_ref(),
                        coupling,
                        &s.list,
                        s.kappa(),
                        u,
                        r,
                        Some(jac),
                        tangent,
                    ),
                    None => nl.residual(
                        &s.scene,
                        s.law.as_ref(),
                        coupling,
                        &s.list,
                        s.kappa(),
                        u,
                        r,
                        weights,
                    ),
                };
                self.last_clamped = t.clamped_particle.map(|p| (t.clamped, p));
                (None, t.force_sum, t.closed, t.gamma_force_residual)
            }
            None => {
                let jac = jac.map(|j| (j, s.pairwise_layout()));
                let t = pairwise::evaluate(
                    &s.scene,
                    s.law.as_ref(),
                    &s.list,
                    &s.gammas,
                    tangent,
                    u,
                    r,
                    jac,
                );
                (t.energy, t.force_sum, t.closed, 0.0)
            }
        }
    }
}

impl Problem for EquilibriumProblem<'_> {
    fn len(&self) -> usize {
        match self.coupled() {
            Some(nl) => nl.len(),
            None => 3 * self.sys.scene.len(),
        }
    }

    fn symmetric(&self) -> bool {
        self.coupled().is_none()
    }

    fn pattern(&self) -> Arc<CscPattern> {
        let s = self.sys;
        match self.coupled() {
            Some(nl) => {
                let coupling = s.law.nonlocal().expect("per-particle law");
                nl.pattern(&s.scene, s.law.as_ref(), coupling, &s.list, s.kappa())
                    .clone()
            }
            None => self.sys.pairwise_layout().pattern.clone(),
        }
    }

    fn step_limit(&self, _u: &[Real], du: &[Real]) -> Real {
        let n3 = 3 * self.sys.scene.len();
        let largest = du[..n3]
            .chunks_exact(3)
            .map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt())
            .fold(0.0, Real::max);
        let allowed = STEP_LIMIT_OF_MARGIN * self.sys.list.margin();
        if largest > 0.0 {
            allowed / largest
        } else {
            Real::INFINITY
        }
    }

    fn convexify(&mut self, u: &[Real], jacobian: &mut [Real]) -> bool {
        if self.sys.config.tangent != Tangent::Auto {
            return false;
        }
        let mut r = vec![0.0; u.len()];
        self.assemble(u, &mut r, Some(jacobian), Tangent::Material, None);
        true
    }

    fn outdated(&self, u: &[Real]) -> bool {
        self.sys.list.is_stale_at(&u[..3 * self.sys.scene.len()])
    }

    fn evaluate(&mut self, u: &[Real], r: &mut [Real], jac: Option<&mut [Real]>) -> Evaluation {
        self.measure(u, r, jac).0
    }
}

impl EquilibriumProblem<'_> {
    /// [`Problem::evaluate`], and the largest force imbalance over the mean contact force
    /// (infinite without a closed contact).
    fn measure(
        &mut self,
        u: &[Real],
        r: &mut [Real],
        jac: Option<&mut [Real]>,
    ) -> (Evaluation, Real) {
        let (e, ratio, _) = self.scored(u, r, jac, None);
        (e, ratio)
    }

    /// [`EquilibriumProblem::measure`] of the residual alone, also taking the gamma weights
    /// of a per-particle law (left empty for a pairwise one).
    fn measure_with(
        &mut self,
        u: &[Real],
        r: &mut [Real],
        weights: &mut GammaWeights,
    ) -> (Evaluation, Real) {
        let (e, ratio, _) = self.scored(u, r, None, Some(weights));
        (e, ratio)
    }

    fn scored(
        &mut self,
        u: &[Real],
        r: &mut [Real],
        jac: Option<&mut [Real]>,
        weights: Option<&mut GammaWeights>,
    ) -> (Evaluation, Real, Real) {
        let s = self.sys;
        let n3 = 3 * s.scene.len();
        let (energy, force_sum, closed, gamma_force) =
            self.assemble(u, r, jac, s.config.tangent, weights);
        let max_imbalance = r[..n3]
            .chunks(3)
            .map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())
            .fold(0.0, Real::max);
        let (mean, tol, _) = self.accepted(force_sum, closed);
        (
            Evaluation {
                energy,
                error: max_imbalance.max(gamma_force) / tol,
            },
            if mean > 0.0 {
                max_imbalance.max(gamma_force) / mean
            } else {
                Real::INFINITY
            },
            mean,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A limit point needs the failed fixed-gamma Newton, the error's growth and the load's
    /// growth together; a rearranging bed whose error grows as its forces fall is none.
    #[test]
    fn a_run_away_needs_the_load_to_grow_with_the_error() {
        // The gammas and forces feeding each other: error and load both up.
        assert!(runs_away(true, (4.8e6, 1.0e-3), (9.4e6, 2.0e-3)));
        // The bed after the onset: the error up, the forces down (or flat).
        assert!(!runs_away(true, (4.8e6, 1.0e-3), (9.4e6, 0.8e-3)));
        assert!(!runs_away(true, (4.8e6, 22.18), (9.4e6, 22.22)));
        // The error down, or Newton at fixed gammas converged: no sign either way.
        assert!(!runs_away(true, (9.4e6, 1.0e-3), (4.8e6, 2.0e-3)));
        assert!(!runs_away(false, (4.8e6, 1.0e-3), (9.4e6, 2.0e-3)));
        // Just at the growth factor: not yet.
        assert!(!runs_away(true, (1.0, 1.0), (2.0, RUNAWAY_LOAD_GROWTH)));
    }
}
