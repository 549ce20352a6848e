//! Error against run time for die compaction: one deposited Hertz bed is compacted past
//! jamming once; from that jammed state it is compacted further with several step counts and
//! force tolerances, each compared with the finest run. Starting jammed keeps the comparison
//! to solver and step-size error: below jamming the equilibrium is any overlap-free
//! arrangement, and runs that differ in step size jam into different packings.

use std::fmt::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use grainpress_driver::config::{RunConfig, parse};
use grainpress_driver::output::StepRow;

use crate::svg::Points;

/// The study's settings.
#[derive(Clone, Debug)]
pub struct Study {
    /// Spheres in the bed.
    pub count: usize,
    /// Relative density the deposited bed is first compacted to (past jamming), in
    /// `jam_steps` steps at tolerance 1e-8; the study starts there.
    pub rho_start: f64,
    /// Steps of that first compaction.
    pub jam_steps: usize,
    /// Relative density at the last step.
    pub rho_end: f64,
    /// Step counts; the largest is the reference.
    pub steps: Vec<usize>,
    /// Relative force tolerances; the smallest is the reference.
    pub tolerances: Vec<f64>,
    /// No further run starts once the study has taken this long (seconds).
    pub budget_s: f64,
}

impl Default for Study {
    fn default() -> Self {
        Self {
            count: 1000,
            rho_start: 0.65,
            jam_steps: 30,
            rho_end: 0.8,
            steps: vec![25, 50, 125, 250],
            tolerances: vec![1e-4, 1e-6, 1e-8],
            budget_s: 180.0,
        }
    }
}

/// Die radius keeping the bed's height/diameter ratio of the 2,000-sphere bed (1.842 mm).
pub fn die_radius(count: usize) -> f64 {
    1.842e-3 * (count as f64 / 2000.0).cbrt()
}

/// The config of one run (Hertz, E = 7 GPa, nu = 0.35, R = 0.125 mm).
pub fn config_text(packing: &str, steps: usize, rho_end: f64, tol: f64) -> String {
    format!(
        "{packing}\n\
         [material]\nyoung_modulus = 7.0e9\npoisson_ratio = 0.35\n\n\
         [law.hertz]\n\n\
         [protocol.die]\nsteps = {steps}\nrho_end = {rho_end}\n\n\
         [solver]\ntolerance = {{ relative = {tol:e}, absolute = 1e-12 }}\nneighbour_margin = 0.15\n"
    )
}

/// One run of the study.
#[derive(Clone, Debug)]
pub struct RunOutcome {
    /// Equal punch steps.
    pub steps: usize,
    /// Relative force tolerance.
    pub tol: f64,
    /// Wall time of the run (packing read, compaction, outputs), seconds.
    pub wall_s: f64,
    /// Step rows of the run (empty if it failed outright).
    pub rows: Vec<StepRow>,
    /// Total Newton iterations.
    pub newton_iters: usize,
    /// Why the run ended early, if it did.
    pub problem: Option<String>,
    /// Largest relative punch-pressure deviation from the reference.
    pub max_p_dev: f64,
    /// Largest absolute deviation of Z from the reference.
    pub max_z_dev: f64,
    /// Points compared.
    pub compared: usize,
}

/// The study's result.
#[derive(Clone, Debug)]
pub struct StudyReport {
    /// The settings.
    pub study: Study,
    /// Deposition time, seconds.
    pub deposit_s: f64,
    /// Relative density of the deposited bed.
    pub rho0: f64,
    /// Density of jamming onset in the reference run (first step with punch pressure > 0).
    pub rho_jam: Option<f64>,
    /// The runs, in (tolerance, steps) order.
    pub runs: Vec<RunOutcome>,
}

/// Linear interpolation of (x, y) samples sorted by x; None outside.
fn lerp(xs: &[f64], ys: &[f64], x: f64) -> Option<f64> {
    let n = xs.len();
    if n == 0 || x < xs[0] - 1e-12 || x > xs[n - 1] + 1e-12 {
        return None;
    }
    let i = xs.partition_point(|&v| v < x).clamp(1, n.max(2) - 1);
    if n == 1 {
        return Some(ys[0]);
    }
    let (x0, x1) = (xs[i - 1], xs[i]);
    let t = if x1 > x0 {
        ((x - x0) / (x1 - x0)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Some(ys[i - 1] + t * (ys[i] - ys[i - 1]))
}

/// Whether a step of the reference carries a load-bearing network: a punch pressure above
/// 1e-6 of the final one (the floppy regime carries pressures at round-off level) and
/// particle-particle contacts.
fn jammed(r: &StepRow, p_final: f64) -> bool {
    r.punch_pressure_pa > 1e-6 * p_final && r.z_mech > 0.0
}

/// Deviation of `run` from `reference` on the run's own rho points in the reference's jammed
/// range (from the first jammed step on, see [`jammed`]): (max rel pressure deviation where the
/// reference pressure exceeds 1 % of its final value, max abs Z deviation, points compared).
pub fn deviation(run: &[StepRow], reference: &[StepRow]) -> (f64, f64, usize) {
    let rx: Vec<f64> = reference.iter().map(|r| r.rho).collect();
    let rp: Vec<f64> = reference.iter().map(|r| r.punch_pressure_pa).collect();
    let rz: Vec<f64> = reference.iter().map(|r| r.z_mech).collect();
    let p_final = rp.last().copied().unwrap_or(0.0);
    let Some(first_jam) = reference.iter().position(|r| jammed(r, p_final)) else {
        return (f64::NAN, f64::NAN, 0);
    };
    let rho_jam = rx[first_jam];
    let (mut dp, mut dz, mut n) = (0.0_f64, 0.0_f64, 0);
    for r in run.iter().filter(|r| r.rho >= rho_jam - 1e-12) {
        let (Some(p), Some(z)) = (lerp(&rx, &rp, r.rho), lerp(&rx, &rz, r.rho)) else {
            continue;
        };
        n += 1;
        dz = dz.max((r.z_mech - z).abs());
        if p > 0.01 * p_final {
            dp = dp.max((r.punch_pressure_pa - p).abs() / p);
        }
    }
    (dp, dz, n)
}

/// Runs the study; outputs of each run go to `out/<steps>_<tol>/`.
pub fn run(study: &Study, out: &Path, mut log: impl FnMut(&str)) -> Result<StudyReport> {
    std::fs::create_dir_all(out)?;
    let rd = die_radius(study.count);
    let deposit = format!(
        "[packing]\ncount = {}\ndie_radius = {rd:e}\nseed = 1\nradius = {{ distribution = \"monodisperse\", value = 1.25e-4 }}\n",
        study.count
    );
    let t0 = Instant::now();
    let cfg: RunConfig = parse(&config_text(&deposit, 1, study.rho_end, 1e-8), "die study")?;
    let bed = grainpress_driver::run::load_bed(&cfg.packing, out)?;
    let deposit_s = t0.elapsed().as_secs_f64();
    let vol: f64 = bed
        .radii
        .iter()
        .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
        .sum();
    let h0 = bed
        .centers
        .iter()
        .zip(&bed.radii)
        .map(|(c, r)| c.z + r)
        .fold(0.0, f64::max);
    let rho0 = vol / (std::f64::consts::PI * rd * rd * h0);
    grainpress_io::packing_csv::write_packing(
        &out.join("bed.csv"),
        &bed.centers,
        &bed.radii,
        &[(
            "content".into(),
            format!("ballistic bed of {} spheres, seed 1", study.count),
        )],
    )?;
    log(&format!(
        "die study: {} spheres deposited in {deposit_s:.2} s (rho0 = {rho0:.4}), die radius {rd:.4e} m, Hertz to rho = {}",
        bed.radii.len(),
        study.rho_end
    ));
    let t_jam = Instant::now();
    let deposited = format!("packing = {{ file = \"bed.csv\", die_radius = {rd:e} }}");
    let jam_cfg: RunConfig = parse(
        &config_text(&deposited, study.jam_steps, study.rho_start, 1e-8),
        "die study (jamming)",
    )?;
    let jam = grainpress_driver::run::run(
        &jam_cfg,
        "die study (jamming)",
        out,
        &out.join("jam"),
        Default::default(),
    )?;
    if let Some(stop) = &jam.summary.stopped {
        anyhow::bail!(
            "die study: compacting the deposited bed to rho {} stopped at step {} ({:?})",
            study.rho_start,
            stop.step,
            stop.status
        );
    }
    std::fs::copy(out.join("jam/final.csv"), out.join("jammed.csv"))?;
    let z = jam.rows.last().map_or(0.0, |r| r.z_mech);
    log(&format!(
        "  compacted to rho {} in {} steps ({:.2} s, Z = {z:.3}); the study starts from that jammed bed",
        study.rho_start,
        study.jam_steps,
        t_jam.elapsed().as_secs_f64()
    ));
    let packing = format!("packing = {{ file = \"jammed.csv\", die_radius = {rd:e} }}");
    let ref_steps = *study.steps.iter().max().context("no step counts")?;
    let ref_tol = study
        .tolerances
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    // Reference first, so a failure there is known before the rest.
    let mut order: Vec<(f64, usize)> = vec![(ref_tol, ref_steps)];
    for &t in &study.tolerances {
        for &s in &study.steps {
            if (t, s) != (ref_tol, ref_steps) {
                order.push((t, s));
            }
        }
    }
    let mut runs: Vec<RunOutcome> = Vec::new();
    let t_study = Instant::now();
    for (tol, steps) in order {
        if t_study.elapsed().as_secs_f64() > study.budget_s {
            log(&format!(
                "  steps {steps:>4}  tol {tol:.0e}: skipped (the study exceeded its {} s budget)",
                study.budget_s
            ));
            runs.push(RunOutcome {
                steps,
                tol,
                wall_s: 0.0,
                rows: vec![],
                newton_iters: 0,
                problem: Some(format!(
                    "skipped: study budget of {} s used up",
                    study.budget_s
                )),
                max_p_dev: f64::NAN,
                max_z_dev: f64::NAN,
                compared: 0,
            });
            continue;
        }
        let text = config_text(&packing, steps, study.rho_end, tol);
        let dir = out.join(format!("{steps}_{tol:e}"));
        let t = Instant::now();
        let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let cfg: RunConfig = parse(&text, "die study")?;
            grainpress_driver::run::run(&cfg, "die study", out, &dir, Default::default())
        }));
        let wall_s = t.elapsed().as_secs_f64();
        let outcome = match res {
            Ok(Ok(r)) => RunOutcome {
                steps,
                tol,
                wall_s,
                newton_iters: r.summary.newton_iters_total,
                problem: r
                    .summary
                    .stopped
                    .as_ref()
                    .map(|s| format!("stopped at step {}/{steps}: {:?}", s.step, s.status)),
                rows: r.rows,
                max_p_dev: f64::NAN,
                max_z_dev: f64::NAN,
                compared: 0,
            },
            Ok(Err(e)) => RunOutcome {
                steps,
                tol,
                wall_s,
                rows: vec![],
                newton_iters: 0,
                problem: Some(format!("error: {e:#}")),
                max_p_dev: f64::NAN,
                max_z_dev: f64::NAN,
                compared: 0,
            },
            Err(p) => RunOutcome {
                steps,
                tol,
                wall_s,
                rows: vec![],
                newton_iters: 0,
                problem: Some(format!(
                    "panic: {}",
                    p.downcast_ref::<String>()
                        .map(String::as_str)
                        .or_else(|| p.downcast_ref::<&str>().copied())
                        .unwrap_or("?")
                )),
                max_p_dev: f64::NAN,
                max_z_dev: f64::NAN,
                compared: 0,
            },
        };
        log(&format!(
            "  steps {steps:>4}  tol {tol:.0e}: {wall_s:7.2} s, {} Newton iterations{}",
            outcome.newton_iters,
            outcome
                .problem
                .as_deref()
                .map(|p| format!(", {p}"))
                .unwrap_or_default()
        ));
        runs.push(outcome);
    }
    let reference = runs[0].rows.clone();
    let p_final = reference.last().map_or(0.0, |r| r.punch_pressure_pa);
    let rho_jam = reference.iter().find(|r| jammed(r, p_final)).map(|r| r.rho);
    if runs[0].problem.is_none() {
        for r in &mut runs {
            let (dp, dz, n) = deviation(&r.rows, &reference);
            r.max_p_dev = dp;
            r.max_z_dev = dz;
            r.compared = n;
        }
    }
    runs.sort_by(|a, b| b.tol.total_cmp(&a.tol).then(a.steps.cmp(&b.steps)));
    Ok(StudyReport {
        study: study.clone(),
        deposit_s,
        rho0,
        rho_jam,
        runs,
    })
}

impl StudyReport {
    /// The printed table.
    pub fn table(&self) -> String {
        let mut rows = vec![vec![
            "steps".to_string(),
            "rel tol".into(),
            "time s".into(),
            "newton".into(),
            "final rho".into(),
            "final p MPa".into(),
            "final Z".into(),
            "max rel dp".into(),
            "max |dZ|".into(),
            "points".into(),
            "status".into(),
        ]];
        let ref_steps = self.study.steps.iter().copied().max().unwrap_or(0);
        let ref_tol = self
            .study
            .tolerances
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        for r in &self.runs {
            let last = r.rows.last();
            rows.push(vec![
                r.steps.to_string(),
                format!("{:.0e}", r.tol),
                format!("{:.2}", r.wall_s),
                r.newton_iters.to_string(),
                last.map_or("-".into(), |l| format!("{:.4}", l.rho)),
                last.map_or("-".into(), |l| format!("{:.4}", l.punch_pressure_pa / 1e6)),
                last.map_or("-".into(), |l| format!("{:.3}", l.z_mech)),
                format!("{:.2e}", r.max_p_dev),
                format!("{:.3}", r.max_z_dev),
                r.compared.to_string(),
                match (&r.problem, r.steps == ref_steps && r.tol == ref_tol) {
                    (Some(p), _) => p.clone(),
                    (None, true) => "reference".into(),
                    (None, false) => "ok".into(),
                },
            ]);
        }
        let mut s = crate::table::render(&rows);
        let _ = writeln!(
            s,
            "bed: {} spheres, rho0 = {:.4}, jamming onset (punch pressure > 1e-6 of final, Z > 0) in the reference at rho = {}; deviations on each run's rho points (rho >= onset; pressure where the reference exceeds 1 % of its final value); the reference is the run with the most steps and the smallest tolerance",
            self.study.count,
            self.rho0,
            self.rho_jam.map_or("-".into(), |r| format!("{r:.4}"))
        );
        s
    }

    /// `error_vs_time.csv`.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "steps,rel_tolerance,wall_s,newton_iters,final_rho,final_punch_pressure_pa,final_z,max_rel_pressure_dev,max_abs_z_dev,points_compared,status\n",
        );
        for r in &self.runs {
            let last = r.rows.last();
            let _ = writeln!(
                s,
                "{},{:e},{:.4},{},{},{},{},{:e},{},{},{}",
                r.steps,
                r.tol,
                r.wall_s,
                r.newton_iters,
                last.map_or(f64::NAN, |l| l.rho),
                last.map_or(f64::NAN, |l| l.punch_pressure_pa),
                last.map_or(f64::NAN, |l| l.z_mech),
                r.max_p_dev,
                r.max_z_dev,
                r.compared,
                r.problem.as_deref().unwrap_or("ok").replace(',', ";")
            );
        }
        s
    }

    /// `error_vs_time.svg`: pressure deviation against run time, log-log, one series per
    /// tolerance, points labelled by step count. Runs with zero deviation (the reference) or
    /// without a result are left out.
    pub fn svg(&self) -> String {
        let series: Vec<(f64, Points)> = self
            .study
            .tolerances
            .iter()
            .map(|&t| {
                let mut pts: Points = self
                    .runs
                    .iter()
                    .filter(|r| r.tol == t && r.max_p_dev.is_finite() && r.max_p_dev > 0.0)
                    .map(|r| (r.wall_s, r.max_p_dev, r.steps))
                    .collect();
                pts.sort_by_key(|a| a.2);
                (t, pts)
            })
            .collect();
        crate::svg::log_log_plot(
            "Die compaction: punch-pressure deviation from the finest run against run time",
            "run time (s)",
            "max relative punch-pressure deviation",
            &series
                .iter()
                .map(|(t, p)| (format!("tol {t:.0e}"), p.clone()))
                .collect::<Vec<_>>(),
        )
    }
}
