//! `cargo xtask plot`: the curves of one or more die runs against relative density, from
//! their `steps.csv` (coordination number, punch and die-wall pressure), as SVG, and a
//! table of the same at chosen densities. Steps a run accepted without converging
//! (`converged = false`) are drawn as open circles on the curve.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;

/// One run: its label and its rows (rho, Z, Z of non-rattlers, punch and die-wall pressure).
pub struct Run {
    /// Legend label.
    pub label: String,
    rows: Vec<Row>,
}

#[derive(Clone, Copy)]
struct Row {
    rho: f64,
    z: f64,
    punch: f64,
    die: f64,
    /// False for a step accepted without converging (a `converged` column; true without).
    converged: bool,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

impl Run {
    /// Reads `label=path/steps.csv` (or a run folder holding `steps.csv`).
    pub fn read(spec: &str) -> Result<Self> {
        let Some((label, path)) = spec.split_once('=') else {
            bail!("run `{spec}`: expected label=path/to/steps.csv");
        };
        let mut path = PathBuf::from(path);
        if path.is_dir() {
            path.push("steps.csv");
        }
        let (mut rdr, cols) = Columns::open(
            &path,
            &["rho", "z_mech", "punch_pressure_pa", "die_wall_pressure_pa"],
        )?;
        let converged = cols.head.iter().position(|h| h == "converged");
        let mut rows = Vec::new();
        for (line, rec) in rdr.records().enumerate() {
            let rec = rec?;
            rows.push(Row {
                rho: cols.number(&rec, line, 0)?,
                z: cols.number(&rec, line, 1)?,
                punch: cols.number(&rec, line, 2)?,
                die: cols.number(&rec, line, 3)?,
                converged: match converged.map(|c| &rec[c]) {
                    None | Some("true") => true,
                    Some("false") => false,
                    Some(other) => bail!(
                        "{} line {}: `converged` = `{other}` is not true or false",
                        path.display(),
                        line + 2
                    ),
                },
            });
        }
        if rows.is_empty() {
            bail!("{}: no steps", path.display());
        }
        Ok(Self {
            label: label.to_string(),
            rows,
        })
    }

    /// Linear interpolation of a column at `rho` (None outside the run).
    fn at(&self, rho: f64, f: impl Fn(&Row) -> f64) -> Option<f64> {
        self.rows.windows(2).find_map(|w| {
            let (a, b) = (w[0], w[1]);
            (a.rho <= rho && rho <= b.rho && b.rho > a.rho).then(|| {
                let t = (rho - a.rho) / (b.rho - a.rho);
                f(&a) + t * (f(&b) - f(&a))
            })
        })
    }
}

/// A CSV file's header and the positions of the columns a reader needs.
pub(crate) struct Columns {
    path: PathBuf,
    head: csv::StringRecord,
    at: Vec<usize>,
}

impl Columns {
    /// Opens `path` and finds `names` in its header (an error names the missing one).
    pub(crate) fn open(path: &Path, names: &[&str]) -> Result<(csv::Reader<std::fs::File>, Self)> {
        let mut rdr =
            csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
        let head = rdr.headers()?.clone();
        let at = names
            .iter()
            .map(|name| {
                head.iter()
                    .position(|h| h == *name)
                    .with_context(|| format!("{}: no column `{name}`", path.display()))
            })
            .collect::<Result<_>>()?;
        let path = path.to_path_buf();
        Ok((rdr, Self { path, head, at }))
    }

    /// The text of column `k` (of the names given to [`Columns::open`]) in `rec`.
    pub(crate) fn text<'r>(&self, rec: &'r csv::StringRecord, k: usize) -> &'r str {
        &rec[self.at[k]]
    }

    /// Column `k` of record `rec` (data line `line`, from 0) as a number; an error names the
    /// file, the line, the column and the text.
    pub(crate) fn number(&self, rec: &csv::StringRecord, line: usize, k: usize) -> Result<f64> {
        let c = self.at[k];
        rec[c].parse().with_context(|| {
            format!(
                "{} line {}: `{}` = `{}` is not a number",
                self.path.display(),
                line + 2,
                &self.head[c],
                &rec[c]
            )
        })
    }
}

/// Writes `z.svg`, `punch.svg` and `die_wall.svg` into `out`; returns the table (Markdown)
/// of Z and pressures at `densities`.
pub fn plot(runs: &[Run], out: &Path, densities: &[f64]) -> Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let rho_lo = runs
        .iter()
        .flat_map(|r| r.rows.iter().map(|x| x.rho))
        .fold(f64::INFINITY, f64::min);
    let rho_hi = runs
        .iter()
        .flat_map(|r| r.rows.iter().map(|x| x.rho))
        .fold(0.0, f64::max);
    chart(
        runs,
        &out.join("z.svg"),
        "Coordination number",
        "Z (mechanical)",
        (rho_lo, rho_hi),
        false,
        |r| r.z,
    )?;
    chart(
        runs,
        &out.join("punch.svg"),
        "Punch pressure",
        "punch pressure (Pa)",
        (rho_lo, rho_hi),
        true,
        |r| r.punch,
    )?;
    chart(
        runs,
        &out.join("die_wall.svg"),
        "Die-wall pressure",
        "die-wall pressure (Pa)",
        (rho_lo, rho_hi),
        true,
        |r| r.die,
    )?;
    let mut t = String::from("| rho |");
    for r in runs {
        let _ = write!(
            t,
            " Z {0} | punch {0} (MPa) | die wall {0} (MPa) |",
            r.label
        );
    }
    t.push_str("\n|---|");
    t.push_str(&"---|---|---|".repeat(runs.len()));
    t.push('\n');
    for &rho in densities {
        let _ = write!(t, "| {rho:.2} |");
        for r in runs {
            let cell = |v: Option<f64>, scale: f64, digits: usize| {
                v.map_or("–".to_string(), |v| format!("{:.*}", digits, v / scale))
            };
            let _ = write!(
                t,
                " {} | {} | {} |",
                cell(r.at(rho, |x| x.z), 1.0, 2),
                cell(r.at(rho, |x| x.punch), 1e6, 3),
                cell(r.at(rho, |x| x.die), 1e6, 3)
            );
        }
        t.push('\n');
    }
    Ok(t)
}

/// One chart of a column against rho; `log` for a logarithmic y axis (six decades below the
/// largest value are drawn).
fn chart(
    runs: &[Run],
    path: &Path,
    title: &str,
    y_label: &str,
    (x0, x1): (f64, f64),
    log: bool,
    f: impl Fn(&Row) -> f64 + Copy,
) -> Result<()> {
    let values = || {
        runs.iter()
            .flat_map(|r| r.rows.iter().map(f))
            .filter(|v| v.is_finite() && (!log || *v > 0.0))
    };
    let (lo, hi) = (
        values().fold(f64::INFINITY, f64::min),
        values().fold(0.0, f64::max),
    );
    if !lo.is_finite() {
        bail!("{title}: nothing to plot");
    }
    // A logarithmic axis spans six decades below the largest value: the floppy steps before
    // jamming carry pressures down to round-off.
    let lo = if log { lo.max(hi * 1e-6) } else { lo };
    let root = SVGBackend::new(path, (760, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70);
    // The same drawing on a linear or a logarithmic axis (two chart types).
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("relative density")
                .y_desc(y_label)
                .draw()?;
            for (k, run) in runs.iter().enumerate() {
                let colour = COLOURS[k % COLOURS.len()];
                let pts: Vec<(f64, f64)> = run
                    .rows
                    .iter()
                    .map(|r| (r.rho, f(r)))
                    .filter(|(_, v)| v.is_finite() && (!log || *v >= lo))
                    .collect();
                let open: Vec<(f64, f64)> = run
                    .rows
                    .iter()
                    .filter(|r| !r.converged)
                    .map(|r| (r.rho, f(r)))
                    .filter(|(_, v)| v.is_finite() && (!log || *v >= lo))
                    .collect();
                let label = if open.is_empty() {
                    run.label.clone()
                } else {
                    format!("{} (o: not converged)", run.label)
                };
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
                chart.draw_series(
                    open.into_iter()
                        .map(|p| Circle::new(p, 4, colour.stroke_width(1))),
                )?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }};
    }
    if log {
        draw!(builder.build_cartesian_2d(x0..x1, (lo..hi * 1.2).log_scale())?);
    } else {
        draw!(builder.build_cartesian_2d(x0..x1, 0.0..hi * 1.05)?);
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_run(dir: &Path, rows: &[(f64, f64, f64)]) -> PathBuf {
        let path = dir.join("steps.csv");
        let mut s = String::from("step,rho,z_mech,punch_pressure_pa,die_wall_pressure_pa\n");
        for (k, (rho, z, p)) in rows.iter().enumerate() {
            s.push_str(&format!("{},{rho},{z},{p},{}\n", k + 1, 0.5 * p));
        }
        std::fs::write(&path, s).unwrap();
        path
    }

    #[test]
    fn plots_three_charts_and_interpolates_the_table() {
        let dir = tempfile::tempdir().unwrap();
        let csv = write_run(
            dir.path(),
            &[(0.6, 4.0, 1e3), (0.8, 8.0, 3e6), (1.0, 10.0, 5e6)],
        );
        let run = Run::read(&format!("a={}", dir.path().display())).unwrap();
        assert_eq!(run.label, "a");
        let out = dir.path().join("plots");
        let table = plot(&[run], &out, &[0.7, 0.9, 1.1]).unwrap();
        for f in ["z.svg", "punch.svg", "die_wall.svg"] {
            let svg = std::fs::read_to_string(out.join(f)).unwrap();
            assert!(svg.contains("<polyline"), "{f} has no curve");
        }
        // Z at 0.7 halfway between 4 and 8; punch at 0.9 between 3 and 5 MPa; 1.1 is outside.
        assert!(table.contains("| 0.70 | 6.00 | 1.500 | 0.750 |"), "{table}");
        assert!(table.contains("| 0.90 | 9.00 | 4.000 | 2.000 |"), "{table}");
        assert!(table.contains("| 1.10 | – | – | – |"), "{table}");
        assert!(
            Run::read(&csv.display().to_string()).is_err(),
            "a spec needs a label"
        );
    }

    #[test]
    fn steps_accepted_without_converging_are_open_circles() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("steps.csv"),
            "rho,z_mech,punch_pressure_pa,die_wall_pressure_pa,converged\n\
             0.6,4,1e3,5e2,true\n0.7,5,1e4,5e3,false\n0.8,8,3e6,1e6,true\n",
        )
        .unwrap();
        let run = Run::read(&format!("a={}", dir.path().display())).unwrap();
        let out = dir.path().join("plots");
        plot(&[run], &out, &[]).unwrap();
        for f in ["z.svg", "punch.svg", "die_wall.svg"] {
            let svg = std::fs::read_to_string(out.join(f)).unwrap();
            assert_eq!(svg.matches("<circle").count(), 1, "{f}");
            assert!(svg.contains("not converged"), "{f}");
        }
        // Without unconverged steps there is no circle.
        let csv = write_run(dir.path(), &[(0.6, 4.0, 1e3), (0.8, 8.0, 3e6)]);
        let run = Run::read(&format!("a={}", csv.display())).unwrap();
        plot(&[run], &out, &[]).unwrap();
        let svg = std::fs::read_to_string(out.join("z.svg")).unwrap();
        assert!(!svg.contains("<circle") && !svg.contains("not converged"));
        std::fs::write(
            dir.path().join("steps.csv"),
            "rho,z_mech,punch_pressure_pa,die_wall_pressure_pa,converged\n0.6,4,1,1,maybe\n",
        )
        .unwrap();
        let err = Run::read(&format!("a={}", dir.path().display()))
            .err()
            .expect("an error")
            .to_string();
        assert!(err.contains("line 2") && err.contains("maybe"), "{err}");
    }

    #[test]
    fn a_bad_number_names_file_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("steps.csv");
        std::fs::write(
            &path,
            "rho,z_mech,punch_pressure_pa,die_wall_pressure_pa\n0.6,4,x,1\n",
        )
        .unwrap();
        let err = Run::read(&format!("a={}", path.display()))
            .err()
            .expect("an error")
            .to_string();
        assert!(
            err.contains("line 2") && err.contains("punch_pressure_pa") && err.contains("`x`"),
            "{err}"
        );
    }
}
