//! `grainpress run`: composes packing, law, solver, protocol and statistics from a config,
//! builds only what the scene needs, and writes the outputs.

use std::f64::consts::PI;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use grainpress_contact::Coupling;
use grainpress_core::{Real, Vec3};
use grainpress_loading::LoadingError;
use grainpress_loading::die::{self, DieSummary, StepRecord, WALL_NAMES};
use grainpress_model::{Scene, State, System};
use grainpress_solver::LinearCounters;
use grainpress_stats::{Distribution, contact_distributions, coordination, wall_loads};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::config::{LinearKind, PackingSource, Protocol, RunConfig};
use crate::output::{OutputDir, StepRow, peak_rss_bytes};

/// A bed: centres and radii in metres, and the die radius.
pub struct Bed {
    /// Sphere centres.
    pub centers: Vec<Vec3>,
    /// Sphere radii.
    pub radii: Vec<Real>,
    /// Die radius.
    pub die_radius: Real,
}

/// Generates or reads the bed of a config. Relative paths are relative to `base`.
pub fn load_bed(source: &PackingSource, base: &Path) -> Result<Bed> {
    match source {
        PackingSource::Deposit(cfg) => {
            let p = grainpress_packing::deposit(cfg).context("ballistic deposition failed")?;
            Ok(Bed {
                centers: p.centers,
                radii: p.radii,
                die_radius: p.die_radius,
            })
        }
        PackingSource::File(f) => {
            let path = base.join(&f.file);
            let p = grainpress_io::packing_csv::read_packing(&path)?;
            let fit = p
                .centers
                .iter()
                .zip(&p.radii)
                .map(|(c, r)| c.x.hypot(c.y) + r)
                .fold(0.0, Real::max);
            // A bed from a compaction (a final.csv) overlaps the die wall as it overlaps its
            // neighbours; deeper than half a radius is no bed of this die.
            let deepest = p
                .centers
                .iter()
                .zip(&p.radii)
                .map(|(c, r)| c.x.hypot(c.y) + 0.5 * r)
                .fold(0.0, Real::max);
            let die_radius = f.die_radius.unwrap_or(fit);
            if die_radius < deepest * (1.0 - 1e-9) {
                anyhow::bail!(
                    "{}: packing.die_radius = {die_radius} is too small: spheres would overlap \
                     the die wall by more than half their radius (the bed needs at least {deepest})",
                    path.display()
                );
            }
            Ok(Bed {
                centers: p.centers,
                radii: p.radii,
                die_radius,
            })
        }
    }
}

/// Timing and work of a run, for summary.json.
#[derive(Debug, Serialize, Default)]
pub struct Timing {
    /// Whole run, seconds.
    pub total_s: f64,
    /// Packing generation or reading.
    pub packing_s: f64,
    /// Neighbour search.
    pub neighbour_s: f64,
    /// FIRE relaxation before Newton.
    pub relax_s: f64,
    /// Law evaluation and assembly at accepted points.
    pub evaluate_s: f64,
    /// Law evaluation and assembly at line-search trial points.
    pub line_search_s: f64,
    /// Numeric factorisations.
    pub factor_s: f64,
    /// Triangular solves.
    pub solve_s: f64,
    /// Statistics and output.
    pub output_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct StepSummary {
    step: usize,
    rho: Real,
    newton_iters: usize,
    relax_iters: usize,
    substeps: usize,
    final_error: Real,
    /// False for a step accepted without converging (checkpoints older than the field hold
    /// converged steps only).
    #[serde(default = "yes")]
    converged: bool,
    rebuilds: usize,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Serialize)]
struct Summary<'a> {
    grainpress_version: &'static str,
    config_origin: &'a str,
    config: &'a RunConfig,
    n_particles: usize,
    die_radius_m: Real,
    law: &'static str,
    linear_solver: String,
    completed: bool,
    protocol: &'a DieSummary,
    jamming_onset: Option<JamOnset>,
    steps: &'a [StepSummary],
    timing: &'a Timing,
    accuracy: Accuracy,
    linear: &'a LinearCounters,
    neighbour_builds: u64,
    peak_rss_bytes: u64,
    /// The threads of rayon's pool the run had (`RAYON_NUM_THREADS`, else the cores).
    threads: usize,
}

#[derive(Debug, Serialize, Deserialize, Clone, Copy, PartialEq)]
struct JamOnset {
    step: usize,
    rho: Real,
}

/// A run's error against its run time, as its report gives it: the largest force imbalance
/// over the mean contact force, over the steps where the relative tolerance governs (the
/// load-bearing ones) and over all, beside the seconds spent in load steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Accuracy {
    /// Converged steps where the relative tolerance governs.
    pub relative_steps: usize,
    /// The first of them.
    pub first_relative_step: Option<usize>,
    /// Their largest imbalance over the mean contact force.
    pub max_imbalance_rel: Option<Real>,
    /// The largest over all converged steps (the absolute floor governs those carrying
    /// almost no load, so this one may be of order one).
    pub max_imbalance_rel_all: Real,
    /// The largest over the steps accepted without converging (`unconverged = "accept"`).
    pub max_imbalance_rel_unconverged: Option<Real>,
    /// Wall time of the load steps, seconds.
    pub steps_s: Real,
}

impl Accuracy {
    /// From the rows of steps.csv.
    pub fn of(rows: &[StepRow]) -> Self {
        let mut a = Self::default();
        for r in rows {
            a.steps_s += r.wall_s;
            if !r.converged {
                let m = a.max_imbalance_rel_unconverged.unwrap_or(0.0);
                a.max_imbalance_rel_unconverged = Some(m.max(r.max_imbalance_rel));
                continue;
            }
            a.max_imbalance_rel_all = a.max_imbalance_rel_all.max(r.max_imbalance_rel);
            if r.relative_tolerance_governs {
                a.relative_steps += 1;
                a.first_relative_step.get_or_insert(r.step);
                let m = a.max_imbalance_rel.unwrap_or(0.0);
                a.max_imbalance_rel = Some(m.max(r.max_imbalance_rel));
            }
        }
        a
    }
}

/// What a run produced.
pub struct RunResult {
    /// Rows of steps.csv.
    pub rows: Vec<StepRow>,
    /// The protocol summary.
    pub summary: DieSummary,
    /// Names of the linear solvers that did the work.
    pub linear_solver: String,
    /// Their work counters.
    pub linear: LinearCounters,
    /// Its error against its run time.
    pub accuracy: Accuracy,
}

/// How a run is carried out, beside its config.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Show a progress bar.
    pub progress: bool,
    /// Wall-time budget of the whole run: past it the step under way stops (status
    /// `time_limit`) and the outputs hold the last converged step.
    pub time_limit: Option<std::time::Duration>,
    /// A checkpoint of an earlier run to go on from ([`Checkpoint::read`]).
    pub resume: Option<Checkpoint>,
    /// Stop after this load step, with the outputs and checkpoint of that step.
    pub stop_after: Option<usize>,
}

/// Where a stopped run's last attempt gave up, per particle (written only then).
pub const UNCONVERGED: &str = "unconverged.csv";

/// File name of the checkpoint in an output folder.
pub const CHECKPOINT: &str = "checkpoint.json";

/// A run after a converged load step: written to `checkpoint.json` after every step, it is
/// enough to go on from that step (`grainpress run <config> --resume <checkpoint>`) and to
/// write the same outputs as a run that never stopped (a secant run's last increment is in
/// its resume record). The solver settings, and the protocol's
/// choices of how a step is solved ([`die::SOLUTION_FIELDS`]), may differ from the run that
/// wrote it; the law, material and load path may not.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Checkpoint {
    /// Version of the code that wrote it.
    pub grainpress_version: String,
    /// Where the protocol stands.
    pub resume: die::Resume,
    /// The `[law]`, `[material]` and `[protocol]` sections of the run, as written.
    pub sections: serde_json::Value,
    /// Die radius, metres.
    pub die_radius_m: Real,
    /// Sphere radii, metres.
    pub radii: Vec<Real>,
    /// Positions, walls and nonlocal terms.
    pub state: State,
    /// The rows of steps.csv so far.
    pub rows: Vec<StepRow>,
    /// The per-step entries of summary.json so far.
    steps: Vec<StepSummary>,
    /// The distributions recorded so far.
    pub distributions: Vec<(usize, Vec<Distribution>)>,
    /// The jamming onset, once detected.
    jamming_onset: Option<JamOnset>,
}

/// The sections a resumed run must share with the run that wrote its checkpoint.
fn fixed_sections(cfg: &RunConfig) -> Result<serde_json::Value> {
    Ok(serde_json::json!({
        "law": serde_json::to_value(&cfg.law)?,
        "material": serde_json::to_value(cfg.material)?,
        "protocol": serde_json::to_value(&cfg.protocol)?,
    }))
}

/// A `[protocol]` section without the fields that only choose how a step is solved
/// ([`die::SOLUTION_FIELDS`]), which a resumed run may change; any other section as it is.
fn load_path(section: &serde_json::Value) -> serde_json::Value {
    let mut v = section.clone();
    if let Some(d) = v.get_mut("die").and_then(|d| d.as_object_mut()) {
        for f in die::SOLUTION_FIELDS {
            d.remove(*f);
        }
    }
    v
}

/// The die scene of `bed`, its spheres of the material of `cfg`.
fn die_scene(cfg: &RunConfig, bed: Bed) -> Scene {
    let n = bed.centers.len();
    die::die_scene(
        Scene {
            centers: bed.centers,
            radii: bed.radii,
            materials: vec![cfg.material; n],
            walls: vec![],
        },
        bed.die_radius,
    )
}

impl Checkpoint {
    /// The system of `cfg` (law, material, solver settings) in this checkpoint's state, as a
    /// resumed run starts from it (for tools that take one step or one matrix apart).
    pub fn system(&self, cfg: &RunConfig) -> Result<System> {
        let bed = Bed {
            centers: self.state.centers.clone(),
            radii: self.radii.clone(),
            die_radius: self.die_radius_m,
        };
        let law = cfg.law.build()?;
        let mut system = System::new(die_scene(cfg, bed), law, cfg.solver.system());
        system.restore_state(&self.state);
        Ok(system)
    }

    /// Reads a checkpoint and checks it against the config of the resumed run.
    pub fn read(path: &Path, cfg: &RunConfig, origin: &str) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read checkpoint {}", path.display()))?;
        let c: Self = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a grainpress checkpoint", path.display()))?;
        let now = fixed_sections(cfg)?;
        for key in ["law", "material", "protocol"] {
            if load_path(&c.sections[key]) != load_path(&now[key]) {
                anyhow::bail!(
                    "{}: the checkpoint's [{key}] section, {}, differs from {origin}'s, {}; a \
                     resumed run keeps the law, material and protocol of the run it goes on from",
                    path.display(),
                    c.sections[key],
                    now[key]
                );
            }
        }
        let n = c.radii.len();
        if c.state.centers.len() != n || c.state.walls.len() != WALL_NAMES.len() {
            anyhow::bail!(
                "{}: the checkpoint holds {} centres, {n} radii and {} walls; expected as many \
                 centres as radii and {} walls",
                path.display(),
                c.state.centers.len(),
                c.state.walls.len(),
                WALL_NAMES.len()
            );
        }
        let finite = c
            .state
            .centers
            .iter()
            .all(|x| x.iter().all(|v| v.is_finite()))
            && c.radii.iter().all(|r| r.is_finite() && *r > 0.0);
        if !finite {
            anyhow::bail!(
                "{}: the checkpoint holds a non-finite centre or radius",
                path.display()
            );
        }
        Ok(c)
    }
}

/// Runs a die compaction from a config, writing into `out`.
pub fn run(
    cfg: &RunConfig,
    origin: &str,
    base: &Path,
    out: &Path,
    options: RunOptions,
) -> Result<RunResult> {
    let t_all = Instant::now();
    let progress = options.progress;
    cfg.validate(origin)?;
    let Protocol::Die(protocol) = &cfg.protocol;
    let out = OutputDir::create(out)?;
    let mut timing = Timing::default();

    // A stopped earlier run into this folder left its unconverged state: not this run's.
    let stale = out.path(UNCONVERGED);
    if stale.is_file() {
        std::fs::remove_file(&stale)
            .with_context(|| format!("cannot remove {}", stale.display()))?;
    }
    let checkpoint = options.resume;
    if let Some(c) = &checkpoint {
        // The output folder can go on from here even if the first step fails.
        out.write_json(CHECKPOINT, c)?;
    }
    let t = Instant::now();
    let bed = match &checkpoint {
        // The bed of a resumed run is the checkpoint's: [packing] is not read again.
        Some(c) => Bed {
            centers: c.state.centers.clone(),
            radii: c.radii.clone(),
            die_radius: c.die_radius_m,
        },
        None => load_bed(&cfg.packing, base)?,
    };
    timing.packing_s = t.elapsed().as_secs_f64();
    let n = bed.centers.len();
    anyhow::ensure!(n > 0, "{origin}: the bed holds no sphere");
    tracing::info!(n, die_radius = bed.die_radius, "bed ready");

    let rd = bed.die_radius;
    let scene = die_scene(cfg, bed);
    let law = cfg
        .law
        .build()
        .map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    let law_name = law.name();
    let coupling = law.coupling();
    if coupling == Coupling::Pairwise
        && let kind @ (LinearKind::Lu | LinearKind::Gmres) = cfg.solver.linear
    {
        let kind = serde_json::to_value(kind)?;
        anyhow::bail!(
            "{origin}: solver.linear = {kind} does not apply to the {law_name} law: its system is \
             symmetric and stored as one triangle, factorised by Cholesky; use \"auto\""
        );
    }
    let mut system = System::new(scene, law, cfg.solver.system());
    if let Some(c) = &checkpoint {
        system.restore_state(&c.state);
    }
    let sections = fixed_sections(cfg)?;
    // Cholesky (or CG) for the symmetric systems, LU for the coupled ones of a per-particle
    // law; a solver that is never handed a system costs nothing.
    let mut linear = cfg.solver.linear_solvers();
    let mut newton = cfg.solver.newton(coupling);
    newton.deadline = options.time_limit.map(|d| t_all + d);
    let force_floor = cfg.solver.tolerance.absolute * system.scene.force_scale();
    // Jamming onset: the first step the protocol also counts as loaded.
    let jam_threshold = die::LOADED_OVER_FLOOR * force_floor;

    let bar = if progress {
        ProgressBar::new(protocol.steps as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    // The clock goes on through a step that takes an hour (a large bed at its onset).
    if progress {
        bar.enable_steady_tick(std::time::Duration::from_secs(1));
    }

    let (mut rows, mut steps, mut dists, mut jam, resume) = match checkpoint {
        Some(c) => {
            tracing::info!(step = c.resume.step, "resuming");
            bar.set_position(c.resume.step as u64);
            (
                c.rows,
                c.steps,
                c.distributions,
                c.jamming_onset,
                Some(c.resume),
            )
        }
        None => (Vec::new(), Vec::new(), Vec::new(), None, None),
    };
    let mut t_step = Instant::now();
    let mut output_s = 0.0;
    let every = cfg.output.distributions_every;
    let bin = cfg.output.bin_width;

    let summary = die::run(
        protocol,
        &mut system,
        &newton,
        &mut linear,
        die::Leg {
            resume,
            last_step: options.stop_after,
        },
        |sys, rec: &StepRecord| {
            let t_out = Instant::now();
            let states = sys.contact_states();
            let z = coordination(sys.scene.len(), &states, force_floor);
            let loads = wall_loads(&WALL_NAMES, &states, force_floor);
            let (fb, fw, fp) = (
                loads[die::BOTTOM].force,
                loads[die::DIE].force,
                loads[die::PUNCH].force,
            );
            let mean_force = {
                let loaded: Vec<Real> = states
                    .iter()
                    .map(|c| c.force)
                    .filter(|&f| f > force_floor)
                    .collect();
                if loaded.is_empty() {
                    0.0
                } else {
                    loaded.iter().sum::<Real>() / loaded.len() as Real
                }
            };
            let balance = sys.balance();
            let max_imb = balance
                .imbalance
                .iter()
                .map(|f| f.norm())
                .fold(0.0, Real::max);
            let at_onset = jam.is_none() && fp > jam_threshold;
            if at_onset {
                jam = Some(JamOnset {
                    step: rec.step,
                    rho: rec.rho,
                });
                tracing::info!(step = rec.step, rho = rec.rho, "jamming onset");
            }
            rows.push(StepRow {
                step: rec.step,
                rho: rec.rho,
                punch_height_m: rec.height,
                punch_force_n: fp,
                bottom_force_n: fb,
                die_wall_force_n: fw,
                punch_pressure_pa: fp / (PI * rd * rd),
                die_wall_pressure_pa: fw / (2.0 * PI * rd * rec.height),
                bottom_pressure_pa: fb / (PI * rd * rd),
                z_mech: z.z_mech,
                z_nonrattler: z.z_nonrattler,
                rattler_fraction: z.rattler_fraction,
                n_contacts_pp: z.n_contacts_pp,
                n_contacts_wall: z.n_contacts_wall,
                n_contacts_punch: loads[die::PUNCH].contacts,
                n_contacts_die: loads[die::DIE].contacts,
                n_contacts_bottom: loads[die::BOTTOM].contacts,
                max_imbalance_rel: if mean_force > 0.0 {
                    max_imb / mean_force
                } else {
                    0.0
                },
                relative_tolerance_governs: balance.relative_tolerance_governs,
                punch_bottom_mismatch_rel: if fp > 0.0 { (fp - fb).abs() / fp } else { 0.0 },
                newton_iters: rec.newton_iters,
                substeps: rec.substeps,
                converged: rec.converged,
                wall_s: t_step.elapsed().as_secs_f64(),
                relax_iters: rec.relax_iters,
            });
            steps.push(StepSummary {
                step: rec.step,
                rho: rec.rho,
                newton_iters: rec.newton_iters,
                relax_iters: rec.relax_iters,
                substeps: rec.substeps,
                final_error: rec.final_error,
                converged: rec.converged,
                rebuilds: rec.rebuilds,
            });
            // The onset's distributions are kept whatever `distributions_every` says.
            if rec.step.is_multiple_of(every) || rec.step == protocol.steps || at_onset {
                dists.push((
                    rec.step,
                    contact_distributions(&WALL_NAMES, &sys.scene.radii, &states, force_floor, bin),
                ));
                if cfg.output.vtk {
                    out.write_vtk_step(
                        rec.step,
                        &sys.scene.centers,
                        &sys.scene.radii,
                        &states,
                        force_floor,
                    )
                    .map_err(|e| LoadingError::Observer(e.to_string()))?;
                }
            }
            out.write_csv("steps.csv", &rows)
                .map_err(|e| LoadingError::Observer(e.to_string()))?;
            let checkpoint = Checkpoint {
                grainpress_version: env!("CARGO_PKG_VERSION").to_string(),
                resume: rec.resume.clone(),
                sections: sections.clone(),
                die_radius_m: rd,
                radii: sys.scene.radii.clone(),
                state: sys.save_state(),
                rows: rows.clone(),
                steps: steps.clone(),
                distributions: dists.clone(),
                jamming_onset: jam,
            };
            out.write_json(CHECKPOINT, &checkpoint)
                .map_err(|e| LoadingError::Observer(e.to_string()))?;
            bar.inc(1);
            bar.set_message(format!(
                "rho {:.3}  Z {:.2}  newton {}  | step {} under way",
                rec.rho,
                z.z_mech,
                rec.newton_iters,
                (rec.step + 1).min(protocol.steps)
            ));
            output_s += t_out.elapsed().as_secs_f64();
            t_step = Instant::now();
            Ok(())
        },
    )?;
    bar.finish_and_clear();

    let t_out = Instant::now();
    let states = system.contact_states();
    let last_step = rows.last().map_or(0, |r| r.step);
    if dists.last().map(|d| d.0) != Some(last_step) && last_step > 0 {
        dists.push((
            last_step,
            contact_distributions(&WALL_NAMES, &system.scene.radii, &states, force_floor, bin),
        ));
    }
    out.write_csv("steps.csv", &rows)?;
    out.write_distributions("distributions.csv", &dists)?;
    out.write_contacts("contacts.csv", &WALL_NAMES, &states)?;
    let header = vec![
        (
            "content".to_string(),
            "final equilibrium positions of a grainpress run".to_string(),
        ),
        ("config".to_string(), origin.to_string()),
        ("step".to_string(), last_step.to_string()),
        ("die_radius_m".to_string(), format!("{rd:e}")),
        (
            "punch_height_m".to_string(),
            format!("{:e}", die::punch_height(&system.scene)),
        ),
    ];
    grainpress_io::packing_csv::write_packing(
        &out.path("final.csv"),
        &system.scene.centers,
        &system.scene.radii,
        &header,
    )?;
    out.write_json("state.json", &system.save_state())?;
    if let Some(u) = summary
        .stopped
        .as_ref()
        .and_then(|s| s.unconverged.as_ref())
    {
        out.write_unconverged(UNCONVERGED, &u.centers, &system.scene.radii, &u.imbalance)?;
    }
    output_s += t_out.elapsed().as_secs_f64();

    let c = &system.counters;
    timing.neighbour_s = c.neighbour_s;
    timing.relax_s = c.relax_s;
    timing.evaluate_s = c.newton.evaluate_s;
    timing.line_search_s = c.newton.line_search_s;
    timing.factor_s = c.newton.factor_s;
    timing.solve_s = c.newton.solve_s;
    timing.output_s = output_s;
    timing.total_s = t_all.elapsed().as_secs_f64();
    let (linear_solver, linear) = (linear.names(), linear.counters());
    let accuracy = Accuracy::of(&rows);
    let s = Summary {
        grainpress_version: env!("CARGO_PKG_VERSION"),
        config_origin: origin,
        config: cfg,
        n_particles: n,
        die_radius_m: rd,
        law: law_name,
        linear_solver: linear_solver.clone(),
        completed: summary.stopped.is_none() && summary.steps_done == summary.steps,
        protocol: &summary,
        jamming_onset: jam,
        steps: &steps,
        timing: &timing,
        accuracy,
        linear: &linear,
        neighbour_builds: c.neighbour_builds,
        peak_rss_bytes: peak_rss_bytes(),
        threads: rayon::current_num_threads(),
    };
    out.write_json("summary.json", &s)?;
    Ok(RunResult {
        rows,
        summary,
        linear_solver,
        linear,
        accuracy,
    })
}

/// Sorted step numbers as ranges: `[3, 4, 5, 9]` gives "3-5, 9".
fn step_ranges(steps: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < steps.len() {
        let mut j = i;
        while j + 1 < steps.len() && steps[j + 1] == steps[j] + 1 {
            j += 1;
        }
        parts.push(if j > i {
            format!("{}-{}", steps[i], steps[j])
        } else {
            steps[i].to_string()
        });
        i = j + 1;
    }
    parts.join(", ")
}

/// The text printed after a run: where it got, how accurate, how long.
pub fn report(res: &RunResult, out: &Path) -> String {
    let s = &res.summary;
    let mut t = String::new();
    use std::fmt::Write;
    let _ = writeln!(
        t,
        "die compaction: {}/{} steps, {} Newton iterations, {} relaxation iterations, {} step cuts",
        s.steps_done, s.steps, s.newton_iters_total, s.relax_iters_total, s.cutbacks
    );
    if let Some(last) = res.rows.last() {
        let acc = &res.accuracy;
        let worst = acc.max_imbalance_rel_all;
        let _ = writeln!(
            t,
            "final: rho {:.4}  Z {:.3}  Z(non-rattlers) {:.3}  punch {:.4e} Pa  die wall {:.4e} Pa",
            last.rho,
            last.z_mech,
            last.z_nonrattler,
            last.punch_pressure_pa,
            last.die_wall_pressure_pa
        );
        let total = acc.steps_s;
        // Below the jamming onset the mean contact force is at round-off level and the
        // absolute floor of the tolerance governs, so the relative measure says little there.
        let relative = acc
            .max_imbalance_rel
            .zip(acc.first_relative_step)
            .map(|(m, first)| (first, acc.relative_steps, m));
        let _ = match relative {
            Some((first, n, loaded)) => writeln!(
                t,
                "error: max force imbalance {loaded:.2e} of the mean contact force over the {n} converged steps where the relative tolerance governs (the first at step {first}), {worst:.2e} over all converged steps (the absolute floor governs those carrying almost no load); time {total:.2} s in steps"
            ),
            None => writeln!(
                t,
                "error: max force imbalance {worst:.2e} of the mean contact force over all converged steps (the absolute floor governs each: none carries load well above round-off); time {total:.2} s in steps"
            ),
        };
    }
    if !s.unconverged_steps.is_empty() {
        let worst = res.accuracy.max_imbalance_rel_unconverged.unwrap_or(0.0);
        let _ = writeln!(
            t,
            "not converged: {} steps accepted without reaching the tolerance (unconverged = \"accept\"): {}; largest imbalance {worst:.2e} of the mean contact force there; steps.csv marks them converged = false",
            s.unconverged_steps.len(),
            step_ranges(&s.unconverged_steps)
        );
    }
    if let Some(stop) = &s.stopped {
        let _ = writeln!(
            t,
            "stopped at step {}: {:?} after {} Newton and {} relaxation iterations on the step ({} in its last Newton run), residual {:.3e} (error measure {:.3e}), largest imbalance at particles {:?}; outputs hold the last converged step",
            stop.step,
            stop.status,
            stop.step_newton_iters,
            stop.step_relax_iters,
            stop.iterations,
            stop.residual,
            stop.error,
            stop.particles
        );
        if out.join(UNCONVERGED).is_file() {
            let _ = writeln!(
                t,
                "where the step gave up, with each sphere's net force: {}",
                out.join(UNCONVERGED).display()
            );
        }
    }
    if s.steps_done > 0 && (s.stopped.is_some() || s.steps_done < s.steps) {
        let _ = writeln!(
            t,
            "to go on from step {}: --resume {}",
            s.steps_done,
            out.join(CHECKPOINT).display()
        );
    }
    let _ = writeln!(t, "outputs in {}", out.display());
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: usize, imbalance: Real, converged: bool, relative: bool) -> StepRow {
        StepRow {
            step,
            max_imbalance_rel: imbalance,
            converged,
            relative_tolerance_governs: relative,
            wall_s: 0.5,
            ..Default::default()
        }
    }

    #[test]
    fn the_accuracy_keeps_the_load_bearing_floppy_and_unconverged_steps_apart() {
        let rows = [
            row(1, 0.9, true, false),
            row(2, 0.4, true, false),
            row(3, 3e-9, true, true),
            row(4, 2e-2, false, true),
            row(5, 7e-9, true, true),
        ];
        let a = Accuracy::of(&rows);
        assert_eq!(
            a,
            Accuracy {
                relative_steps: 2,
                first_relative_step: Some(3),
                max_imbalance_rel: Some(7e-9),
                max_imbalance_rel_all: 0.9,
                max_imbalance_rel_unconverged: Some(2e-2),
                steps_s: 2.5,
            }
        );
        let floppy = Accuracy::of(&rows[..2]);
        assert_eq!(
            (
                floppy.relative_steps,
                floppy.max_imbalance_rel,
                floppy.first_relative_step
            ),
            (0, None, None)
        );
        assert_eq!(floppy.max_imbalance_rel_unconverged, None);
    }
}
