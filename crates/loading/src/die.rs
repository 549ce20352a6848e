//! Die compaction (physics.md 5.1): a rigid cylinder around the z axis, a rigid bottom at
//! z = 0 and a rigid flat punch at z = H moved down in equal steps from the top of the bed
//! to the height of a target relative density. Every step starts from the previous
//! equilibrium (with a predictor) and must reach static equilibrium; a step that does not
//! converge is cut into halves, down to `max_cuts` times, and the cut is reported. A run may
//! instead accept a step whose solve spent its iterations without converging (`unconverged =
//! "accept"`): the step is kept, flagged, with its error, and the run goes on.

use std::f64::consts::PI;

use grainpress_core::{Real, Vec3};
use grainpress_geom::{Wall, WallShape};
use grainpress_model::{Other, Scene, SolveReport, System};
use grainpress_solver::{LinearSolvers, Newton, Status};
use serde::{Deserialize, Serialize};

use crate::LoadingError;

/// Wall indices of a die scene built by [`die_scene`].
pub const BOTTOM: usize = 0;
/// Index of the die wall.
pub const DIE: usize = 1;
/// Index of the punch.
pub const PUNCH: usize = 2;
/// Wall names, in index order.
pub const WALL_NAMES: [&str; 3] = ["bottom", "die", "punch"];

/// Configuration of a die compaction: `[protocol.die]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DieCompaction {
    /// Number of equal punch displacements.
    pub steps: usize,
    /// Relative density at the last step.
    pub rho_end: Real,
    /// Largest number of halvings of one load step before giving up.
    pub max_cuts: u32,
    /// Starting state of each step once the bed carries load.
    pub predictor: Predictor,
    /// What a step whose solve spends its iterations without converging does.
    pub unconverged: IfUnconverged,
}

/// The fields of `[protocol.die]` that choose how a step is solved, not where the punch
/// goes: a run resumed from a checkpoint may change them.
pub const SOLUTION_FIELDS: &[&str] = &["max_cuts", "predictor", "unconverged"];

/// What a load step does when the last attempt `max_cuts` allows (the step cut into
/// 2^max_cuts sub-steps) still ends without converging because its solve ran out of
/// iterations or list rebuilds, or stopped making progress (`MaxIterations`, `Outdated`,
/// `Stagnated`). Other failures (a
/// diverging solve, a failed line search or factorisation) stop the run in either case, and
/// so does the time limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IfUnconverged {
    /// Cut the step into halves, down to `max_cuts` times, then stop the run with the last
    /// converged step kept. The default: every recorded step is an equilibrium.
    #[default]
    Stop,
    /// Keep the state each sub-step of that last attempt reached and go on, the step flagged
    /// as not converged with its error (steps.csv `converged`, summary.json
    /// `unconverged_steps`). For the fragile range just below jamming, where a large bed
    /// unloads itself by rearranging over millions of relaxation iterations and smaller
    /// steps do not help (docs/results/reference-study.md; there `max_cuts = 0` keeps the
    /// first attempt): the run gets past it to the jammed branch, and the statistics of the
    /// flagged steps are those of a state not yet at rest.
    Accept,
}

/// Predictor of a jammed step's starting state (below jamming the bed is left in place and
/// only the spheres the punch sweeps over are moved, whatever is chosen here).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Predictor {
    /// Affine compression of the z coordinates with the punch. The default: measured on a
    /// 300-sphere bed to rho 0.8 in 30 steps it needs 3,926 Newton iterations against
    /// 10,566 for the secant, whose increments carry the last step's rearrangements.
    #[default]
    Affine,
    /// The last converged increment, extrapolated (affine after a cut step).
    Secant,
}

impl Default for DieCompaction {
    fn default() -> Self {
        Self {
            steps: 125,
            rho_end: 1.0,
            max_cuts: 6,
            predictor: Predictor::default(),
            unconverged: IfUnconverged::default(),
        }
    }
}

impl DieCompaction {
    /// Checks the fields, naming the first wrong one.
    pub fn validate(&self) -> Result<(), grainpress_core::InvalidParameter> {
        use grainpress_core::InvalidParameter as E;
        if self.steps == 0 || self.steps > 1_000_000 {
            return Err(E::new(
                "steps",
                self.steps as Real,
                "expected 1 <= steps <= 1000000",
            ));
        }
        if !(self.rho_end.is_finite() && self.rho_end > 0.0 && self.rho_end <= 1.5) {
            return Err(E::new(
                "rho_end",
                self.rho_end,
                "expected 0 < rho_end <= 1.5",
            ));
        }
        if self.max_cuts > 20 {
            return Err(E::new(
                "max_cuts",
                self.max_cuts as Real,
                "expected max_cuts <= 20",
            ));
        }
        Ok(())
    }
}

/// The walls of a die of radius `die_radius` whose punch is at height `h`.
pub fn die_walls(die_radius: Real, h: Real) -> Vec<Wall> {
    vec![
        Wall::plane(WALL_NAMES[BOTTOM], Vec3::zeros(), Vec3::z()),
        Wall::cylinder_inside(WALL_NAMES[DIE], die_radius),
        Wall::plane(WALL_NAMES[PUNCH], Vec3::new(0.0, 0.0, h), -Vec3::z()),
    ]
}

/// Puts the spheres of `scene` (its walls are replaced) into a die; the punch starts at
/// H0 = max(z + r).
pub fn die_scene(mut scene: Scene, die_radius: Real) -> Scene {
    let h0 = scene
        .centers
        .iter()
        .zip(&scene.radii)
        .map(|(c, r)| c.z + r)
        .fold(0.0, Real::max);
    scene.walls = die_walls(die_radius, h0);
    scene
}

/// Current punch height of a die scene.
pub fn punch_height(scene: &Scene) -> Real {
    match scene.walls[PUNCH].shape {
        WallShape::Plane { point, .. } => point.z,
        WallShape::CylinderInside { .. } => Real::NAN,
    }
}

/// Die radius of a die scene.
pub fn die_radius(scene: &Scene) -> Real {
    match scene.walls[DIE].shape {
        WallShape::CylinderInside { radius } => radius,
        WallShape::Plane { .. } => Real::NAN,
    }
}

/// Relative density: undeformed sphere volume over the die volume below the punch.
pub fn relative_density(scene: &Scene, h: Real) -> Real {
    let v: Real = scene.radii.iter().map(|r| 4.0 / 3.0 * PI * r * r * r).sum();
    let rd = die_radius(scene);
    v / (PI * rd * rd * h)
}

/// Punch height at which the relative density is `rho`.
pub fn height_for_density(scene: &Scene, rho: Real) -> Real {
    let v: Real = scene.radii.iter().map(|r| 4.0 / 3.0 * PI * r * r * r).sum();
    let rd = die_radius(scene);
    v / (PI * rd * rd * rho)
}

fn set_punch(scene: &mut Scene, h: Real) {
    scene.walls[PUNCH] = Wall::plane(WALL_NAMES[PUNCH], Vec3::new(0.0, 0.0, h), -Vec3::z());
}

/// What the protocol reports after each recorded step.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    /// Load step, 1-based.
    pub step: usize,
    /// Punch height, metres.
    pub height: Real,
    /// Relative density.
    pub rho: Real,
    /// Newton iterations spent on this step, including cut sub-steps and failed attempts.
    pub newton_iters: usize,
    /// FIRE relaxation iterations spent on this step, likewise.
    pub relax_iters: usize,
    /// Number of sub-steps the step was cut into (1 = not cut).
    pub substeps: usize,
    /// Convergence measure at the end (<= 1 converged).
    pub final_error: Real,
    /// False for a step accepted without converging ([`IfUnconverged::Accept`]).
    pub converged: bool,
    /// Neighbour-list rebuilds during the step.
    pub rebuilds: usize,
    /// Where a run resumed after this step starts.
    pub resume: Resume,
}

/// Particles named in a [`Stop`].
const REPORTED_PARTICLES: usize = 5;

/// The `count` particles with the largest net force `f`, largest first.
fn most_unbalanced(f: &[Vec3], count: usize) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..f.len() as u32).collect();
    // A run-away state has non-finite forces: those come first.
    let key = |i: u32| {
        let n = f[i as usize].norm();
        if n.is_nan() { Real::INFINITY } else { n }
    };
    idx.sort_by(|a, b| key(*b).total_cmp(&key(*a)));
    idx.truncate(count);
    idx
}

/// Why a die compaction stopped before its last step.
#[derive(Clone, Debug, Serialize)]
pub struct Stop {
    /// The step that could not be solved.
    pub step: usize,
    /// Solver status of the last attempt.
    pub status: Status,
    /// Newton iterations of the last attempt.
    pub iterations: usize,
    /// Newton iterations spent on the step, all attempts and cut sub-steps included.
    pub step_newton_iters: usize,
    /// FIRE relaxation iterations spent on the step, likewise.
    pub step_relax_iters: usize,
    /// Residual norm at the end of the last attempt.
    pub residual: Real,
    /// Convergence measure at the end of the last attempt.
    pub error: Real,
    /// The particles with the largest force imbalance at the end of the last attempt,
    /// largest first (where the equilibrium was lost).
    pub particles: Vec<u32>,
    /// Where the last attempt stopped, not converged: the centres and each particle's net
    /// force (for diagnosis; the system itself holds the last converged step).
    #[serde(skip)]
    pub unconverged: Option<Unconverged>,
}

/// The positions where a load step gave up, and the force imbalance of each particle there.
#[derive(Clone, Debug)]
pub struct Unconverged {
    /// Sphere centres, metres.
    pub centers: Vec<Vec3>,
    /// Net contact force on each sphere, newtons.
    pub imbalance: Vec<Vec3>,
}

/// Summary of a compaction.
#[derive(Clone, Debug, Serialize)]
pub struct DieSummary {
    /// Steps completed.
    pub steps_done: usize,
    /// Steps asked for.
    pub steps: usize,
    /// Initial punch height H0.
    pub h0: Real,
    /// Initial relative density.
    pub rho0: Real,
    /// Total Newton iterations.
    pub newton_iters_total: usize,
    /// Total FIRE relaxation iterations.
    pub relax_iters_total: usize,
    /// Load-step cuts in total.
    pub cutbacks: usize,
    /// Steps accepted without converging ([`IfUnconverged::Accept`]), in order.
    pub unconverged_steps: Vec<usize>,
    /// Set when the run stopped early; the system then holds the last converged state.
    pub stopped: Option<Stop>,
}

/// Where a resumed compaction starts: the system holds the equilibrium of load step `step`
/// of a compaction that started with the punch at `h0`, with the work counted so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Resume {
    /// The last converged step.
    pub step: usize,
    /// Initial punch height H0 of the compaction, metres.
    pub h0: Real,
    /// Newton iterations up to `step`.
    pub newton_iters_total: usize,
    /// FIRE iterations up to `step`.
    pub relax_iters_total: usize,
    /// Load-step cuts up to `step`.
    pub cutbacks: usize,
    /// Steps up to `step` accepted without converging.
    #[serde(default)]
    pub unconverged_steps: Vec<usize>,
    /// The secant predictor's input: the last converged increment of the centres per `dh`
    /// of punch travel (kept only when the protocol predicts with it), so that a resumed
    /// secant run predicts its next step as the run that never stopped does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub increment: Option<Vec<Vec3>>,
}

/// The load steps one call of [`run`] makes: all of them by default.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Leg {
    /// Go on from a converged step of an earlier run of the same protocol, which the system
    /// holds.
    pub resume: Option<Resume>,
    /// Stop after this step (the summary then shows fewer steps done than asked, and no
    /// [`Stop`]).
    pub last_step: Option<usize>,
}

/// Runs the compaction on `system` (a die scene), calling `on_step` after every converged
/// load step with the system at equilibrium, over the steps of `leg`.
pub fn run<F>(
    cfg: &DieCompaction,
    system: &mut System,
    newton: &Newton,
    linear: &mut LinearSolvers,
    leg: Leg,
    mut on_step: F,
) -> Result<DieSummary, LoadingError>
where
    F: FnMut(&System, &StepRecord) -> Result<(), LoadingError>,
{
    cfg.validate().map_err(LoadingError::Config)?;
    let resume = leg.resume.as_ref();
    let last = leg.last_step.map_or(cfg.steps, |l| l.min(cfg.steps));
    let h0 = resume.map_or_else(|| punch_height(&system.scene), |r| r.h0);
    let first = resume.map_or(1, |r| r.step + 1);
    let h_end = height_for_density(&system.scene, cfg.rho_end);
    let mut summary = DieSummary {
        steps_done: first - 1,
        steps: cfg.steps,
        h0,
        rho0: relative_density(&system.scene, h0),
        newton_iters_total: resume.map_or(0, |r| r.newton_iters_total),
        relax_iters_total: resume.map_or(0, |r| r.relax_iters_total),
        cutbacks: resume.map_or(0, |r| r.cutbacks),
        unconverged_steps: resume.map_or_else(Vec::new, |r| r.unconverged_steps.clone()),
        stopped: None,
    };
    if h_end >= h0 {
        return Err(LoadingError::NothingToDo {
            rho_end: cfg.rho_end,
            rho0: summary.rho0,
        });
    }
    let dh = (h0 - h_end) / cfg.steps as Real;
    // Increment of the last converged step, for the secant predictor.
    let mut last_increment: Option<Vec<Vec3>> = resume.and_then(|r| r.increment.clone());
    // Whether the last equilibrium carried load through the punch (the bed is jammed).
    let mut loaded = is_loaded(system);
    for step in first..=last {
        let _span = tracing::info_span!("load_step", step).entered();
        let h_start = punch_height(&system.scene);
        let h_target = h0 - dh * step as Real;
        let saved = system.save_state();
        let mut iters = 0;
        let mut relax_iters = 0;
        let mut rebuilds = 0;
        let mut cuts = 0;
        let mut done: Option<(usize, SolveReport)> = None;
        let mut last_fail: Option<SolveReport> = None;
        let mut unconverged: Option<Unconverged> = None;
        // Largest error of a (sub-)step accepted without converging.
        let mut accepted: Option<Real> = None;
        while cuts <= cfg.max_cuts {
            let parts = 1usize << cuts;
            system.restore_state(&saved);
            let mut ok = true;
            let mut report = None;
            accepted = None;
            for k in 1..=parts {
                let h_prev = punch_height(&system.scene);
                let h = h_start + (h_target - h_start) * k as Real / parts as Real;
                match (&last_increment, loaded) {
                    (Some(inc), true) if cfg.predictor == Predictor::Secant => {
                        secant(system, inc, h_prev, h, dh)
                    }
                    (_, true) => affine(system, h_prev, h),
                    (_, false) => project_below_punch(system, h),
                }
                set_punch(&mut system.scene, h);
                let before = system.scene.centers.clone();
                let rep = system.solve(newton, linear);
                iters += rep.iterations;
                relax_iters += rep.relax_iterations;
                rebuilds += rep.rebuilds;
                // The last attempt allowed keeps what it reached ([`IfUnconverged::Accept`]).
                if rep.outcome.status.spent()
                    && cfg.unconverged == IfUnconverged::Accept
                    && cuts == cfg.max_cuts
                    && system
                        .imbalance()
                        .iter()
                        .all(|f| f.iter().all(|v| v.is_finite()))
                {
                    let error = rep.outcome.final_error();
                    tracing::warn!(
                        step,
                        status = ?rep.outcome.status,
                        relax_iterations = rep.relax_iterations,
                        newton_iterations = rep.iterations,
                        error,
                        "load step accepted without converging (unconverged = \"accept\")"
                    );
                    accepted = Some(accepted.map_or(error, |e: Real| e.max(error)));
                } else if !rep.outcome.converged() {
                    ok = false;
                    last_fail = Some(rep);
                    unconverged = Some(Unconverged {
                        centers: system.scene.centers.clone(),
                        imbalance: system.imbalance(),
                    });
                    break;
                }
                // Secant predictor input: the increment of this (sub-)step, scaled per dh.
                let scale = dh / (h_prev - h);
                last_increment = Some(
                    system
                        .scene
                        .centers
                        .iter()
                        .zip(&before)
                        .map(|(a, b)| (a - b) * scale)
                        .collect(),
                );
                report = Some(rep);
            }
            if ok {
                done = report.map(|r| (parts, r));
                break;
            }
            cuts += 1;
            // The run's time budget is spent: stop with the last converged step kept.
            if last_fail
                .as_ref()
                .is_some_and(|f| f.outcome.status == Status::TimeLimit)
            {
                break;
            }
            last_increment = None;
            // A diverging solve (no equilibrium) is tried once more on half the increment, in
            // case the step only overshot; a second divergence ends the run.
            let diverged = last_fail
                .as_ref()
                .is_some_and(|f| f.outcome.status == Status::Diverged);
            if diverged && cuts > 1 {
                break;
            }
            if cuts <= cfg.max_cuts {
                let f = last_fail.as_ref().expect("failure report");
                tracing::warn!(
                    step,
                    status = ?f.outcome.status,
                    iterations = f.outcome.iterations,
                    error = f.outcome.final_error(),
                    "load step did not converge; cutting it into {} sub-steps",
                    1usize << cuts
                );
            }
        }
        summary.newton_iters_total += iters;
        summary.relax_iters_total += relax_iters;
        match done {
            Some((parts, rep)) => {
                loaded = is_loaded(system);
                summary.cutbacks += cuts as usize;
                summary.steps_done = step;
                if accepted.is_some() {
                    summary.unconverged_steps.push(step);
                }
                let rec = StepRecord {
                    step,
                    height: h_target,
                    rho: relative_density(&system.scene, h_target),
                    newton_iters: iters,
                    relax_iters,
                    substeps: parts,
                    final_error: accepted.unwrap_or_else(|| rep.outcome.final_error()),
                    converged: accepted.is_none(),
                    rebuilds,
                    resume: Resume {
                        step,
                        h0,
                        newton_iters_total: summary.newton_iters_total,
                        relax_iters_total: summary.relax_iters_total,
                        cutbacks: summary.cutbacks,
                        unconverged_steps: summary.unconverged_steps.clone(),
                        increment: last_increment
                            .as_ref()
                            .filter(|_| cfg.predictor == Predictor::Secant)
                            .cloned(),
                    },
                };
                on_step(system, &rec)?;
            }
            None => {
                system.restore_state(&saved);
                let f = last_fail.expect("failure report");
                let f_status = f.outcome.status;
                summary.stopped = Some(Stop {
                    step,
                    status: f.outcome.status,
                    iterations: f.outcome.iterations,
                    step_newton_iters: iters,
                    step_relax_iters: relax_iters,
                    residual: f
                        .outcome
                        .residual_norms
                        .last()
                        .copied()
                        .unwrap_or(Real::NAN),
                    error: f.outcome.final_error(),
                    particles: unconverged.as_ref().map_or_else(Vec::new, |u| {
                        most_unbalanced(&u.imbalance, REPORTED_PARTICLES)
                    }),
                    unconverged: unconverged.take(),
                });
                if f_status == Status::TimeLimit {
                    tracing::warn!(step, "time limit reached during the step; stopping");
                } else {
                    tracing::error!(step, cuts = cuts - 1, "load step failed; stopping");
                }
                break;
            }
        }
    }
    Ok(summary)
}

/// Total force on the punch at the current positions (newtons).
pub fn punch_force(system: &System) -> Real {
    system
        .contact_states()
        .iter()
        .filter(|c| c.other == Other::Wall(PUNCH as u32))
        .map(|c| c.force)
        .sum()
}

/// True when the punch carries load well above the force tolerance floor: the bed is jammed.
pub fn is_loaded(system: &System) -> bool {
    let floor = system.config().tolerance.absolute * system.scene.force_scale();
    punch_force(system) > LOADED_OVER_FLOOR * floor
}

/// Punch force, in units of the tolerance floor, above which the bed counts as jammed.
pub const LOADED_OVER_FLOOR: Real = 1e4;

/// Secant predictor for a jammed bed: the last converged increment (per `dh` of punch
/// travel) extrapolated to the step from `h_prev` to `h`.
fn secant(system: &mut System, inc: &[Vec3], h_prev: Real, h: Real, dh: Real) {
    let s = (h_prev - h) / dh;
    for (x, d) in system.scene.centers.iter_mut().zip(inc) {
        *x += d * s;
    }
}

/// Affine compression of the z coordinates from `h_prev` to `h` (a jammed bed without a
/// usable last increment, e.g. after a step cut).
fn affine(system: &mut System, h_prev: Real, h: Real) {
    let f = h / h_prev;
    for x in system.scene.centers.iter_mut() {
        x.z *= f;
    }
}

/// Predictor below jamming: the bed carries no load, so nothing moves but the spheres the
/// punch sweeps over, which are put just below it. An affine compression would instead
/// close every vertical gap of the floppy bed at once and leave Newton to undo it.
fn project_below_punch(system: &mut System, h: Real) {
    let scene = &mut system.scene;
    for (x, r) in scene.centers.iter_mut().zip(&scene.radii) {
        if x.z + r > h {
            x.z = h - r;
        }
    }
}
