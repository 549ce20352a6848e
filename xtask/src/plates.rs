//! Plate validation: every registered law against every plate dataset (files in the data
//! folder and the Hertz closed forms), with the tolerances the datasets ask for.

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use grainpress_contact::registered_laws;
use grainpress_loading::plates::{self, Enclosure, PlateRecord};
use grainpress_model::SystemConfig;
use grainpress_solver::{LinearSolvers, Newton};

use crate::dataset::{self, Dataset, Tolerance, closed_form_text};

/// Poisson ratio of the generated closed-form datasets.
pub const CLOSED_FORM_NU: f64 = 0.35;

/// Increments of the fine run used when no equal-increment grid up to the largest d/R holds
/// all of a dataset's points.
pub const FINE_STEPS: usize = 400;

/// Largest equal-increment grid tried to hit a dataset's points exactly.
const MAX_GRID_STEPS: usize = 2000;

/// One law against one dataset.
#[derive(Clone, Debug)]
pub struct Row {
    /// Law name.
    pub law: String,
    /// Dataset name.
    pub dataset: String,
    /// File or generated origin of the dataset.
    pub origin: String,
    /// Range of d/R the errors are taken over.
    pub range: (f64, f64),
    /// Points compared.
    pub points: usize,
    /// Largest relative force error, and the d/R where it occurs.
    pub max_rel: f64,
    /// d/R of the largest error.
    pub max_at: f64,
    /// Root mean square relative force error.
    pub rms_rel: f64,
    /// What the dataset asks.
    pub tolerance: Tolerance,
    /// How the law's force was evaluated at the points: `grid N` (exact) or `interp N`.
    pub evaluation: String,
    /// Set when the law lost its solution: d/R and the solver status.
    pub stopped: Option<(f64, String)>,
    /// Whether the row fails its enforced tolerance.
    pub failed: bool,
    /// Protocol run time, milliseconds.
    pub run_ms: f64,
}

/// Per-point comparison, written to `plates_points.csv`.
#[derive(Clone, Debug)]
pub struct PointRow {
    /// Law name.
    pub law: String,
    /// Dataset name.
    pub dataset: String,
    /// d/R.
    pub d_over_r: f64,
    /// Force in the dataset.
    pub reference: f64,
    /// Force of the law.
    pub law_force: f64,
}

/// The whole plate validation.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// One row per law and dataset.
    pub rows: Vec<Row>,
    /// Per-point comparisons.
    pub points: Vec<PointRow>,
    /// Messages of failed checks.
    pub failures: Vec<String>,
    /// Files of the data folder that are not plate datasets.
    pub skipped: Vec<(PathBuf, String)>,
    /// Largest relative error of the interpolation on a fine grid, measured on Hertz against
    /// its closed form at the points of every dataset.
    pub interpolation_check: f64,
}

/// The two closed-form datasets (one sphere between plates, a stacked pair), as file text.
pub fn closed_form_texts() -> Vec<(String, String)> {
    let pts: Vec<f64> = (1..=50).map(|k| 0.005 * k as f64).collect();
    vec![
        (
            "hertz_closed_form_plates".to_string(),
            closed_form_text(Enclosure::TwoPlates, CLOSED_FORM_NU, &pts),
        ),
        (
            "hertz_closed_form_pair".to_string(),
            closed_form_text(Enclosure::StackedPair, CLOSED_FORM_NU, &pts),
        ),
    ]
}

/// Validates every registered law on the plate datasets of `data_dir`, plus the generated
/// closed forms when `closed_forms` is set. Writes the generated datasets and
/// `plates_points.csv` into `out` when given.
pub fn validate(data_dir: &Path, closed_forms: bool, out: Option<&Path>) -> Result<Report> {
    let (mut sets, skipped) = dataset::read_dir(data_dir)?;
    if sets.is_empty() {
        anyhow::bail!(
            "{}: no plate dataset (a CSV with a `# test:` header); see validation/README.md",
            data_dir.display()
        );
    }
    if closed_forms {
        for (name, text) in closed_form_texts() {
            let origin = match out {
                Some(o) => {
                    std::fs::create_dir_all(o)?;
                    let p = o.join(format!("{name}.csv"));
                    std::fs::write(&p, &text)?;
                    p.display().to_string()
                }
                None => format!("generated {name}"),
            };
            sets.push(dataset::parse(&text, &origin, &name)?);
        }
    }
    let mut report = run(&sets)?;
    report.skipped = skipped;
    if let Some(o) = out {
        std::fs::create_dir_all(o)?;
        let mut s = String::from(
            "law,dataset,d_over_r,reference_force_over_er2,law_force_over_er2,rel_error\n",
        );
        for p in &report.points {
            let _ = writeln!(
                s,
                "{},{},{},{:e},{:e},{:e}",
                p.law,
                p.dataset,
                p.d_over_r,
                p.reference,
                p.law_force,
                (p.law_force - p.reference) / p.reference
            );
        }
        std::fs::write(o.join("plates_points.csv"), s)?;
    }
    Ok(report)
}

fn system_config() -> SystemConfig {
    SystemConfig {
        neighbour_margin: 0.5,
        tolerance: grainpress_model::Tolerance {
            relative: 1e-12,
            absolute: 1e-15,
        },
        ..Default::default()
    }
}

/// Runs the plate protocol for `law` up to `d_max` in `steps` equal increments.
pub fn run_law(
    law: &str,
    nu: f64,
    enclosure: Enclosure,
    d_max: f64,
    steps: usize,
) -> Result<plates::PlateRun> {
    let law = grainpress_driver::law_by_name(law)?.build()?;
    Ok(plates::run(
        law,
        nu,
        enclosure,
        d_max,
        steps,
        system_config(),
        &Newton::default(),
        &mut LinearSolvers::default(),
    ))
}

/// The smallest number of equal increments up to `d_max` whose grid holds every point, if any.
fn exact_grid(ds: &[f64], d_max: f64) -> Option<usize> {
    (1..=MAX_GRID_STEPS).find(|&n| {
        ds.iter().all(|&d| {
            let k = d / d_max * n as f64;
            (k - k.round()).abs() < 1e-7 * n as f64 / MAX_GRID_STEPS as f64
        })
    })
}

/// Monotone cubic (Fritsch–Carlson) interpolation of `records` in (ln d, ln F) at `d`; below
/// the first record, linear extrapolation in the log-log plane from the first segment.
pub fn interpolate(records: &[PlateRecord], d: f64) -> Option<f64> {
    let pts: Vec<(f64, f64)> = records
        .iter()
        .filter(|r| r.force_over_er2 > 0.0)
        .map(|r| (r.d_over_r.ln(), r.force_over_er2.ln()))
        .collect();
    let n = pts.len();
    let x = d.ln();
    if n < 2 || x > pts[n - 1].0 + 1e-12 {
        return None;
    }
    if x <= pts[0].0 {
        let s = (pts[1].1 - pts[0].1) / (pts[1].0 - pts[0].0);
        return Some((pts[0].1 + s * (x - pts[0].0)).exp());
    }
    let delta: Vec<f64> = pts
        .windows(2)
        .map(|w| (w[1].1 - w[0].1) / (w[1].0 - w[0].0))
        .collect();
    let mut m = vec![0.0; n];
    m[0] = delta[0];
    m[n - 1] = delta[n - 2];
    for i in 1..n - 1 {
        m[i] = if delta[i - 1] * delta[i] <= 0.0 {
            0.0
        } else {
            (delta[i - 1] + delta[i]) / 2.0
        };
    }
    for i in 0..n - 1 {
        if delta[i] == 0.0 {
            m[i] = 0.0;
            m[i + 1] = 0.0;
            continue;
        }
        let (a, b) = (m[i] / delta[i], m[i + 1] / delta[i]);
        let s = a * a + b * b;
        if s > 9.0 {
            let t = 3.0 / s.sqrt();
            m[i] = t * a * delta[i];
            m[i + 1] = t * b * delta[i];
        }
    }
    let i = pts.partition_point(|p| p.0 < x).clamp(1, n - 1) - 1;
    let h = pts[i + 1].0 - pts[i].0;
    let t = ((x - pts[i].0) / h).clamp(0.0, 1.0);
    let (t2, t3) = (t * t, t * t * t);
    let y = (2.0 * t3 - 3.0 * t2 + 1.0) * pts[i].1
        + (t3 - 2.0 * t2 + t) * h * m[i]
        + (-2.0 * t3 + 3.0 * t2) * pts[i + 1].1
        + (t3 - t2) * h * m[i + 1];
    Some(y.exp())
}

/// Validates every registered law on `sets`.
pub fn run(sets: &[Dataset]) -> Result<Report> {
    let laws: Vec<&str> = registered_laws().iter().map(|e| e.name).collect();
    anyhow::ensure!(
        !laws.is_empty(),
        "no contact law is registered: the law crates are not linked"
    );
    let mut report = Report::default();
    for set in sets {
        for t in &set.tolerances {
            if !laws.contains(&t.law.as_str()) {
                anyhow::bail!(
                    "{}:{}: field `tolerance`: law `{}` is not registered (registered: {})",
                    set.origin,
                    t.line,
                    t.law,
                    laws.join(", ")
                );
            }
        }
    }
    // Interpolation check: every law on a fine grid, interpolated at each dataset's points,
    // against the same law hit exactly (an equal-increment grid through the points) and, for
    // Hertz, against its closed form.
    for set in sets {
        let ds: Vec<f64> = set.points.iter().map(|p| p.d_over_r).collect();
        let d_max = ds[ds.len() - 1];
        let grid = exact_grid(&ds, d_max);
        for &law in &laws {
            let fine = run_law(law, set.nu, set.enclosure, d_max, FINE_STEPS)?;
            let exact_run = match grid {
                Some(n) => Some(run_law(law, set.nu, set.enclosure, d_max, n)?),
                None => None,
            };
            for p in &set.points {
                let Some(f) = interpolate(&fine.records, p.d_over_r) else {
                    continue;
                };
                let mut refs = Vec::new();
                if law == "hertz" {
                    refs.push(match set.enclosure {
                        Enclosure::StackedPair => dataset::hertz_stacked_pair(set.nu, p.d_over_r),
                        _ => dataset::hertz_two_plates(set.nu, p.d_over_r),
                    });
                }
                if let (Some(n), Some(r)) = (grid, &exact_run) {
                    let k = (p.d_over_r / d_max * n as f64).round() as usize;
                    if let Some(rec) = r.records.get(k.wrapping_sub(1)) {
                        refs.push(rec.force_over_er2);
                    }
                }
                for e in refs {
                    report.interpolation_check =
                        report.interpolation_check.max(((f - e) / e).abs());
                }
            }
        }
    }
    for set in sets {
        let ds: Vec<f64> = set.points.iter().map(|p| p.d_over_r).collect();
        let d_max = ds[ds.len() - 1];
        let grid = exact_grid(&ds, d_max);
        for &law in &laws {
            let tolerance = set.tolerance_for(law);
            let steps = grid.unwrap_or(FINE_STEPS);
            let t0 = Instant::now();
            let res = run_law(law, set.nu, set.enclosure, d_max, steps)?;
            let run_ms = t0.elapsed().as_secs_f64() * 1e3;
            let range = match &tolerance {
                Tolerance::Enforced { range, .. } => *range,
                Tolerance::ReportOnly => (ds[0], d_max),
            };
            let in_range = |d: f64| d >= range.0 * (1.0 - 1e-12) && d <= range.1 * (1.0 + 1e-12);
            let mut errs: Vec<(f64, f64)> = Vec::new();
            let mut missing = 0usize;
            for p in set.points.iter().filter(|p| in_range(p.d_over_r)) {
                let f = match grid {
                    Some(n) => {
                        let k = (p.d_over_r / d_max * n as f64).round() as usize;
                        res.records.get(k.wrapping_sub(1)).map(|r| r.force_over_er2)
                    }
                    None => interpolate(&res.records, p.d_over_r),
                };
                let Some(f) = f else {
                    missing += 1;
                    continue;
                };
                report.points.push(PointRow {
                    law: law.to_string(),
                    dataset: set.name.clone(),
                    d_over_r: p.d_over_r,
                    reference: p.force_over_er2,
                    law_force: f,
                });
                errs.push((
                    p.d_over_r,
                    ((f - p.force_over_er2) / p.force_over_er2).abs(),
                ));
            }
            let (max_at, max_rel) = errs
                .iter()
                .copied()
                .fold((f64::NAN, 0.0), |a, e| if e.1 >= a.1 { e } else { a });
            let rms_rel = if errs.is_empty() {
                f64::NAN
            } else {
                (errs.iter().map(|e| e.1 * e.1).sum::<f64>() / errs.len() as f64).sqrt()
            };
            let stopped = res.stopped.map(|(d, s)| (d, format!("{s:?}")));
            let mut failed = false;
            if let Tolerance::Enforced {
                max_rel: tol,
                range,
            } = &tolerance
            {
                if max_rel > *tol || errs.is_empty() {
                    failed = true;
                    report.failures.push(format!(
                        "{}: law `{law}`: max relative force error {max_rel:.3e} at d/R = {max_at} exceeds the allowed {tol:e} over d/R {}..{}",
                        set.origin, range.0, range.1
                    ));
                }
                if missing > 0 {
                    failed = true;
                    let (d, s) = stopped.clone().unwrap_or((f64::NAN, "?".into()));
                    report.failures.push(format!(
                        "{}: law `{law}` lost its solution at d/R = {d:.5} ({s}), inside the enforced range {}..{}: {missing} point(s) not reached",
                        set.origin, range.0, range.1
                    ));
                }
            }
            report.rows.push(Row {
                law: law.to_string(),
                dataset: set.name.clone(),
                origin: set.origin.clone(),
                range,
                points: errs.len(),
                max_rel,
                max_at,
                rms_rel,
                tolerance,
                evaluation: match grid {
                    Some(n) => format!("grid {n}"),
                    None => format!("interp {steps}"),
                },
                stopped,
                failed,
                run_ms,
            });
        }
    }
    Ok(report)
}

impl Report {
    /// The printed table.
    pub fn table(&self) -> String {
        let mut rows = vec![vec![
            "law".to_string(),
            "dataset".into(),
            "d/R range".into(),
            "points".into(),
            "max rel err".into(),
            "at d/R".into(),
            "RMS rel err".into(),
            "tolerance".into(),
            "result".into(),
            "evaluation".into(),
            "time ms".into(),
        ]];
        for r in &self.rows {
            rows.push(vec![
                r.law.clone(),
                r.dataset.clone(),
                format!("{}..{}", r.range.0, r.range.1),
                r.points.to_string(),
                format!("{:.3e}", r.max_rel),
                format!("{}", r.max_at),
                format!("{:.3e}", r.rms_rel),
                match r.tolerance {
                    Tolerance::Enforced { max_rel, .. } => format!("{max_rel:e}"),
                    Tolerance::ReportOnly => "report".into(),
                },
                match (&r.tolerance, r.failed) {
                    (Tolerance::ReportOnly, _) => "-".into(),
                    (_, true) => "FAIL".into(),
                    (_, false) => "pass".into(),
                },
                r.evaluation.clone(),
                format!("{:.1}", r.run_ms),
            ]);
        }
        let mut s = crate::table::render(&rows);
        for r in &self.rows {
            if let Some((d, st)) = &r.stopped {
                let _ = writeln!(
                    s,
                    "note: law `{}` on {} lost its solution at d/R = {d:.5} ({st})",
                    r.law, r.dataset
                );
            }
        }
        for (f, why) in &self.skipped {
            let _ = writeln!(s, "skipped {}: {why}", f.display());
        }
        let _ = writeln!(
            s,
            "interpolation check (every law, {FINE_STEPS} increments, log-log monotone cubic, against exact grid runs and the Hertz closed forms at every dataset's points): max rel error {:.2e}",
            self.interpolation_check
        );
        s
    }
}
