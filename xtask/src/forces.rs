//! Contact-force distributions of die runs at the jamming onset and at the last step, from a
//! run folder's `distributions.csv` and `summary.json`: one SVG per run (`forces_<label>.svg`,
//! particle-particle and per-wall histograms of f = F/<F> with the bead-pack fit of Mueth,
//! Jaeger and Nagel, physics.md 6.4) and a Markdown table of their moments and of how far
//! each wall's distribution is from the particle-particle one.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Result, bail};
use plotters::prelude::*;

use crate::plot::Columns;

/// Kinds drawn and tabulated: particle-particle, then each wall.
const KINDS: [(&str, &str); 4] = [
    ("force_pp", "particle-particle"),
    ("force_wall_punch", "punch"),
    ("force_wall_die", "die wall"),
    ("force_wall_bottom", "bottom"),
];

const COLOURS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// The fit of Mueth, Jaeger and Nagel (1998) to wall forces of bead packs:
/// P(f) = a (1 - b exp(-f^2)) exp(-beta f) with a = 3.0, b = 0.75, beta = 1.5.
pub fn mueth(f: f64) -> f64 {
    3.0 * (1.0 - 0.75 * (-f * f).exp()) * (-1.5 * f).exp()
}

/// One normalised histogram with its moments.
#[derive(Clone, Debug, Default)]
pub struct Histogram {
    /// Contacts counted.
    pub count: usize,
    /// Standard deviation of f = F/<F>.
    pub std: f64,
    /// Skewness of f.
    pub skewness: f64,
    /// (bin low, bin high, density) per bin.
    pub bins: Vec<(f64, f64, f64)>,
}

impl Histogram {
    /// Integral of |p - q| over f, on the bins both share (0 for equal distributions, 2 for
    /// disjoint ones).
    pub fn l1_distance(&self, other: &Histogram) -> f64 {
        let q: BTreeMap<u64, f64> = other
            .bins
            .iter()
            .map(|&(lo, _, d)| (lo.to_bits(), d))
            .collect();
        let mut seen = 0.0;
        let mut sum = 0.0;
        for &(lo, hi, d) in &self.bins {
            let e = q.get(&lo.to_bits()).copied().unwrap_or(0.0);
            sum += (d - e).abs() * (hi - lo);
            seen += e * (hi - lo);
        }
        // Mass of `other` in bins `self` does not have.
        let total: f64 = other.bins.iter().map(|&(lo, hi, d)| d * (hi - lo)).sum();
        sum + (total - seen).max(0.0)
    }
}

/// The distributions of one run at two steps.
pub struct RunForces {
    /// Legend label.
    pub label: String,
    /// (step, rho or NaN, histograms by kind) at the onset and at the last step.
    pub at: Vec<(String, usize, BTreeMap<String, Histogram>)>,
}

/// Reads `dir/distributions.csv` and the onset step from `dir/summary.json`.
pub fn read(label: &str, dir: &Path) -> Result<RunForces> {
    let path = dir.join("distributions.csv");
    let (mut rdr, cols) = Columns::open(
        &path,
        &[
            "step", "name", "count", "std", "skewness", "bin_lo", "bin_hi", "density",
        ],
    )?;
    let mut by_step: BTreeMap<usize, BTreeMap<String, Histogram>> = BTreeMap::new();
    for (line, rec) in rdr.records().enumerate() {
        let rec = rec?;
        let num = |k: usize| cols.number(&rec, line, k);
        let step = num(0)? as usize;
        let h = by_step
            .entry(step)
            .or_default()
            .entry(cols.text(&rec, 1).to_string())
            .or_default();
        h.count = num(2)? as usize;
        h.std = num(3)?;
        h.skewness = num(4)?;
        h.bins.push((num(5)?, num(6)?, num(7)?));
    }
    let Some(&last) = by_step.keys().next_back() else {
        bail!("{}: no distributions", path.display());
    };
    let summary = dir.join("summary.json");
    let onset = std::fs::read_to_string(&summary)
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .and_then(|v| v["jamming_onset"]["step"].as_u64())
        .map(|s| s as usize);
    let mut at = Vec::new();
    if let Some(s) = onset {
        let Some(h) = by_step.get(&s) else {
            bail!(
                "{}: no distributions at the jamming onset (step {s})",
                path.display()
            );
        };
        at.push(("jamming onset".to_string(), s, h.clone()));
    }
    if onset != Some(last) {
        at.push(("last step".to_string(), last, by_step[&last].clone()));
    }
    Ok(RunForces {
        label: label.to_string(),
        at,
    })
}

/// Writes `forces_<label>.svg` into `out`: one panel per step of `run`.
pub fn plot(run: &RunForces, out: &Path) -> Result<std::path::PathBuf> {
    let path = out.join(format!("forces_{}.svg", run.label));
    draw(run, &path)?;
    Ok(path)
}

fn draw(run: &RunForces, path: &Path) -> Result<()> {
    let root = SVGBackend::new(path, (520 * run.at.len().max(1) as u32, 440)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, run.at.len().max(1)));
    let f_max = 5.0;
    for (panel, (what, step, hists)) in panels.iter().zip(&run.at) {
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("{}: {what} (step {step})", run.label),
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..f_max, (1e-3..3.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("f = F / <F>")
            .y_desc("P(f)")
            .draw()?;
        for (k, (name, legend)) in KINDS.iter().enumerate() {
            let Some(h) = hists.get(*name) else { continue };
            if h.count == 0 {
                continue;
            }
            let colour = COLOURS[k];
            let pts: Vec<(f64, f64)> = h
                .bins
                .iter()
                .map(|&(lo, hi, d)| (0.5 * (lo + hi), d))
                .filter(|&(f, d)| f <= f_max && d > 0.0)
                .collect();
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
                .label(format!("{legend} ({})", h.count))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        }
        let fit: Vec<(f64, f64)> = (1..=100)
            .map(|i| i as f64 * f_max / 100.0)
            .map(|f| (f, mueth(f)))
            .collect();
        chart
            .draw_series(LineSeries::new(fit, BLACK.stroke_width(1)))?
            .label("Mueth et al. 1998 fit")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// The Markdown table of the runs' distributions: per step and kind, the count, std and
/// skewness of f, and the L1 distance to the particle-particle histogram and to the fit.
pub fn table(runs: &[RunForces]) -> String {
    let mut t = String::from(
        "| run | step | kind | contacts | std f | skewness f | L1 to particle-particle | L1 to Mueth fit |\n|---|---|---|---|---|---|---|---|\n",
    );
    for run in runs {
        for (what, step, hists) in &run.at {
            let pp = hists.get("force_pp");
            for (name, legend) in KINDS {
                let Some(h) = hists.get(name).filter(|h| h.count > 0) else {
                    continue;
                };
                let to_pp = match (name, pp) {
                    ("force_pp", _) | (_, None) => "–".to_string(),
                    (_, Some(p)) => format!("{:.2}", h.l1_distance(p)),
                };
                let to_fit: f64 = h
                    .bins
                    .iter()
                    .map(|&(lo, hi, d)| (d - mueth(0.5 * (lo + hi))).abs() * (hi - lo))
                    .sum();
                let _ = writeln!(
                    t,
                    "| {} | {what} ({step}) | {legend} | {} | {:.3} | {:.2} | {to_pp} | {to_fit:.2} |",
                    run.label, h.count, h.std, h.skewness
                );
            }
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_is_a_distribution_with_unit_mean_or_close() {
        // Integrals by the midpoint rule on [0, 40].
        let n = 400_000;
        let df = 40.0 / n as f64;
        let (mass, mean) = (0..n).fold((0.0, 0.0), |(m, s), i| {
            let f = (i as f64 + 0.5) * df;
            (m + mueth(f) * df, s + f * mueth(f) * df)
        });
        // The published fit is normalised only roughly.
        assert!((mass - 1.0).abs() < 0.05, "{mass}");
        assert!((mean - 1.0).abs() < 0.1, "{mean}");
    }

    fn hist(d: &[f64]) -> Histogram {
        Histogram {
            count: 10,
            bins: d
                .iter()
                .enumerate()
                .map(|(k, &v)| (k as f64, k as f64 + 1.0, v))
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn l1_distance_is_zero_for_equal_and_two_for_disjoint() {
        let a = hist(&[0.5, 0.5, 0.0]);
        let b = hist(&[0.0, 0.0, 1.0]);
        assert_eq!(a.l1_distance(&a), 0.0);
        assert!((a.l1_distance(&b) - 2.0).abs() < 1e-12);
        // Bins only the other has count fully.
        let c = Histogram {
            bins: vec![(5.0, 6.0, 1.0)],
            ..Default::default()
        };
        assert!((a.l1_distance(&c) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn reads_a_run_at_onset_and_last_step_and_plots_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut csv =
            String::from("step,name,count,mean,std,skewness,kurtosis,bin_lo,bin_hi,density\n");
        for step in [3, 5, 9] {
            for name in ["force_pp", "force_wall_punch", "force_wall_die"] {
                for k in 0..20 {
                    let f = 0.25 * k as f64;
                    let d = if name == "force_pp" {
                        (-f).exp()
                    } else {
                        mueth(f + 0.125)
                    };
                    csv.push_str(&format!(
                        "{step},{name},100,1.0,0.9,1.1,0,{f},{},{d}\n",
                        f + 0.25
                    ));
                }
            }
        }
        std::fs::write(dir.path().join("distributions.csv"), csv).unwrap();
        std::fs::write(
            dir.path().join("summary.json"),
            r#"{"jamming_onset": {"step": 5, "rho": 0.6}}"#,
        )
        .unwrap();
        let run = read("r", dir.path()).unwrap();
        let steps: Vec<usize> = run.at.iter().map(|a| a.1).collect();
        assert_eq!(steps, [5, 9]);
        let svg = plot(&run, dir.path()).unwrap();
        let text = std::fs::read_to_string(svg).unwrap();
        assert!(
            text.matches("<polyline").count() >= 6,
            "three kinds and the fit per panel"
        );
        let t = table(&[run]);
        // The walls drawn from the fit are at distance ~0 from it, the exponential is not.
        assert!(
            t.contains("| r | last step (9) | punch | 100 | 0.900 | 1.10 | 0.24 | 0.00 |"),
            "{t}"
        );
        let pp: Vec<&str> = t
            .lines()
            .filter(|l| l.contains("| particle-particle |"))
            .collect();
        assert_eq!(pp.len(), 2, "{t}");
        assert!(pp.iter().all(|l| l.ends_with("| – | 0.24 |")), "{t}");
        // No onset in the summary: only the last step.
        std::fs::write(dir.path().join("summary.json"), "{}").unwrap();
        assert_eq!(read("r", dir.path()).unwrap().at.len(), 1);
        // An onset without distributions is an error naming it.
        std::fs::write(
            dir.path().join("summary.json"),
            r#"{"jamming_onset": {"step": 4}}"#,
        )
        .unwrap();
        let err = read("r", dir.path()).err().unwrap().to_string();
        assert!(err.contains("step 4"), "{err}");
    }
}
