//! Plate-test datasets: a CSV of force against plate displacement for one sphere (or a stacked
//! pair) between two rigid frictionless plates, with its provenance and the tolerance each law
//! must meet in a `#` header. The format is described in `validation/README.md`.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use grainpress_loading::plates::Enclosure;

/// What a dataset asks of one law.
#[derive(Clone, Debug, PartialEq)]
pub enum Tolerance {
    /// The largest relative force error over `range` (d/R, inclusive) must not exceed `max_rel`.
    Enforced {
        /// Allowed relative force error.
        max_rel: f64,
        /// Inclusive range of d/R over which it is enforced.
        range: (f64, f64),
    },
    /// Errors are reported but not checked.
    ReportOnly,
}

/// One `# tolerance:` line.
#[derive(Clone, Debug, PartialEq)]
pub struct LawTolerance {
    /// The law's registered name.
    pub law: String,
    /// What is asked.
    pub tolerance: Tolerance,
    /// Line of the header it comes from.
    pub line: usize,
}

/// One row: plate displacement and force, both dimensionless.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Displacement of each plate towards the centre, over R.
    pub d_over_r: f64,
    /// Force on one plate over E R^2.
    pub force_over_er2: f64,
    /// Contact radius over R, when given.
    pub contact_radius_over_r: Option<f64>,
}

/// A parsed dataset.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Where it was read from (a file, or a generated name).
    pub origin: String,
    /// Short name for tables: the file stem.
    pub name: String,
    /// The `test:` line.
    pub test: String,
    /// The `material:` line.
    pub material: String,
    /// Poisson ratio from the material line's `nu = <value>` token.
    pub nu: f64,
    /// The `units:` line.
    pub units: String,
    /// The `provenance:` line.
    pub provenance: String,
    /// Arrangement: `enclosure: two_plates` (default) or `stacked_pair`.
    pub enclosure: Enclosure,
    /// Tolerances per law.
    pub tolerances: Vec<LawTolerance>,
    /// The rows, d/R strictly increasing.
    pub points: Vec<Point>,
}

impl Dataset {
    /// The tolerance asked of `law` (report-only when the dataset does not name it).
    pub fn tolerance_for(&self, law: &str) -> Tolerance {
        self.tolerances
            .iter()
            .find(|t| t.law == law)
            .map_or(Tolerance::ReportOnly, |t| t.tolerance.clone())
    }
}

/// Whether a CSV text is a plate dataset: it has a `# test:` header line.
pub fn is_plate_dataset(text: &str) -> bool {
    text.lines()
        .take_while(|l| l.starts_with('#'))
        .any(|l| l.trim_start_matches('#').trim_start().starts_with("test:"))
}

/// Files passed over by [`read_dir`], each with the reason it was skipped.
pub type Skipped = Vec<(PathBuf, String)>;

/// Reads every plate dataset in `dir` (sorted by file name). Files without a `# test:` header
/// (tables for unit tests) are returned in the second list with the reason they were skipped.
pub fn read_dir(dir: &Path) -> Result<(Vec<Dataset>, Skipped)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the data folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "csv"))
        .collect();
    files.sort();
    let mut sets = Vec::new();
    let mut skipped = Vec::new();
    for f in files {
        let text =
            std::fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?;
        if !is_plate_dataset(&text) {
            skipped.push((
                f,
                "no `# test:` header line: not a plate dataset".to_string(),
            ));
            continue;
        }
        let name = f
            .file_stem()
            .map_or_else(|| "?".into(), |s| s.to_string_lossy().into_owned());
        sets.push(parse(&text, &f.display().to_string(), &name)?);
    }
    Ok((sets, skipped))
}

const KEYS: [&str; 6] = [
    "test",
    "material",
    "units",
    "provenance",
    "tolerance",
    "enclosure",
];

/// Parses a dataset. `origin` names it in errors (`file:line: field: problem`).
pub fn parse(text: &str, origin: &str, name: &str) -> Result<Dataset> {
    // Header fields with their first line; continuation lines ("#" and two or more spaces)
    // extend the previous field.
    let mut fields: Vec<(String, String, usize)> = Vec::new();
    let mut lines = text.lines().enumerate().peekable();
    while let Some((i, line)) = lines.next_if(|(_, l)| l.starts_with('#')) {
        let ln = i + 1;
        let body = &line[1..];
        if body.trim().is_empty() {
            continue;
        }
        if body.starts_with("  ") || body.starts_with('\t') {
            match fields.last_mut() {
                Some(f) => {
                    f.1.push(' ');
                    f.1.push_str(body.trim());
                }
                None => bail!("{origin}:{ln}: an indented header line continues no field"),
            }
            continue;
        }
        let Some((key, value)) = body.trim().split_once(':') else {
            bail!(
                "{origin}:{ln}: header line `{}` is not `# <field>: <value>` (fields: {})",
                line.trim(),
                KEYS.join(", ")
            );
        };
        let key = key.trim();
        if !KEYS.contains(&key) {
            bail!(
                "{origin}:{ln}: unknown header field `{key}`; expected one of {}",
                KEYS.join(", ")
            );
        }
        fields.push((key.to_string(), value.trim().to_string(), ln));
    }
    let one = |key: &str| -> Result<(String, usize)> {
        let mut it = fields.iter().filter(|f| f.0 == key);
        let Some(f) = it.next() else {
            bail!("{origin}: header field `{key}:` is missing");
        };
        if let Some(g) = it.next() {
            bail!(
                "{origin}:{}: header field `{key}:` repeats (first on line {})",
                g.2,
                f.2
            );
        }
        Ok((f.1.clone(), f.2))
    };
    let (test, _) = one("test")?;
    let (material, mat_line) = one("material")?;
    let (units, _) = one("units")?;
    let (provenance, _) = one("provenance")?;
    let nu = parse_nu(&material)
        .map_err(|e| anyhow::anyhow!("{origin}:{mat_line}: field `material`: {e}"))?;
    let enclosure = match fields.iter().find(|f| f.0 == "enclosure") {
        None => Enclosure::TwoPlates,
        Some((_, v, ln)) => match v.as_str() {
            "two_plates" => Enclosure::TwoPlates,
            "stacked_pair" => Enclosure::StackedPair,
            other => bail!(
                "{origin}:{ln}: field `enclosure`: `{other}` is not one of two_plates, stacked_pair"
            ),
        },
    };
    let mut tolerances: Vec<LawTolerance> = Vec::new();
    for (_, v, ln) in fields.iter().filter(|f| f.0 == "tolerance") {
        let t = parse_tolerance(v, *ln)
            .map_err(|e| anyhow::anyhow!("{origin}:{ln}: field `tolerance`: {e}"))?;
        if let Some(prev) = tolerances.iter().find(|p| p.law == t.law) {
            bail!(
                "{origin}:{ln}: field `tolerance`: law `{}` already has a tolerance on line {}",
                t.law,
                prev.line
            );
        }
        tolerances.push(t);
    }
    if tolerances.is_empty() {
        bail!(
            "{origin}: header field `tolerance:` is missing (one line per law: `law=<name> max_rel_force_error=<x> range_d_over_r=<a>..<b>` or `law=<name> report_only`)"
        );
    }

    // Column header, then rows.
    let Some((i, head)) = lines.next() else {
        bail!("{origin}: no column header after the `#` lines");
    };
    let cols: Vec<&str> = head.split(',').map(str::trim).collect();
    let ok = cols.len() >= 2
        && cols.len() <= 3
        && cols[0] == "d_over_r"
        && cols[1] == "force_over_er2"
        && (cols.len() == 2 || cols[2] == "contact_radius_over_r");
    if !ok {
        bail!(
            "{origin}:{}: column header `{head}`: expected `d_over_r,force_over_er2[,contact_radius_over_r]`",
            i + 1
        );
    }
    let mut points: Vec<Point> = Vec::new();
    for (i, line) in lines {
        let ln = i + 1;
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let vals: Vec<&str> = line.split(',').map(str::trim).collect();
        if vals.len() != cols.len() {
            bail!(
                "{origin}:{ln}: {} values, expected {} ({})",
                vals.len(),
                cols.len(),
                cols.join(",")
            );
        }
        let num = |k: usize| -> Result<f64> {
            let v: f64 = vals[k].parse().map_err(|_| {
                anyhow::anyhow!(
                    "{origin}:{ln}: column `{}`: `{}` is not a number",
                    cols[k],
                    vals[k]
                )
            })?;
            if !v.is_finite() || v < 0.0 {
                bail!(
                    "{origin}:{ln}: column `{}`: {v} is invalid: expected a finite value >= 0",
                    cols[k]
                );
            }
            Ok(v)
        };
        let p = Point {
            d_over_r: num(0)?,
            force_over_er2: num(1)?,
            contact_radius_over_r: if cols.len() == 3 { Some(num(2)?) } else { None },
        };
        if !(p.d_over_r > 0.0 && p.d_over_r < 1.0) {
            bail!(
                "{origin}:{ln}: column `d_over_r`: {} is invalid: expected 0 < d/R < 1",
                p.d_over_r
            );
        }
        if p.force_over_er2 <= 0.0 {
            bail!(
                "{origin}:{ln}: column `force_over_er2`: {} is invalid: expected a force > 0",
                p.force_over_er2
            );
        }
        if let Some(last) = points.last()
            && p.d_over_r <= last.d_over_r
        {
            bail!(
                "{origin}:{ln}: column `d_over_r`: {} does not increase (previous row {})",
                p.d_over_r,
                last.d_over_r
            );
        }
        points.push(p);
    }
    if points.is_empty() {
        bail!("{origin}: no data rows");
    }
    Ok(Dataset {
        origin: origin.to_string(),
        name: name.to_string(),
        test,
        material,
        nu,
        units,
        provenance,
        enclosure,
        tolerances,
        points,
    })
}

/// The value of the `nu = <value>` token of a material description.
fn parse_nu(material: &str) -> Result<f64> {
    let b = material.as_bytes();
    let is_word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut found: Option<f64> = None;
    let mut start = 0;
    while let Some(pos) = material[start..].find("nu") {
        let at = start + pos;
        start = at + 2;
        if at > 0 && is_word(b[at - 1]) || start < b.len() && is_word(b[start]) {
            continue;
        }
        let rest = material[start..].trim_start();
        let Some(rest) = rest.strip_prefix('=') else {
            continue;
        };
        let rest = rest.trim_start();
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+')))
            .unwrap_or(rest.len());
        let tok = &rest[..end];
        let Ok(v) = tok.parse::<f64>() else {
            continue;
        };
        if found.is_some() {
            bail!("more than one `nu = <value>` token");
        }
        found = Some(v);
    }
    let nu = found.ok_or_else(|| anyhow::anyhow!("no `nu = <value>` token (the Poisson ratio)"))?;
    if !(nu > -1.0 && nu < 0.5) {
        bail!("nu = {nu} is invalid: expected -1 < nu < 0.5");
    }
    Ok(nu)
}

fn parse_tolerance(v: &str, line: usize) -> Result<LawTolerance> {
    let mut law = None;
    let mut max_rel = None;
    let mut range = None;
    let mut report_only = false;
    for tok in v.split_whitespace() {
        if tok == "report_only" {
            report_only = true;
            continue;
        }
        let Some((k, val)) = tok.split_once('=') else {
            bail!("`{tok}` is not `key=value` or `report_only`");
        };
        match k {
            "law" => law = Some(val.to_string()),
            "max_rel_force_error" => {
                let x: f64 = val
                    .parse()
                    .map_err(|_| anyhow::anyhow!("max_rel_force_error: `{val}` is not a number"))?;
                if !(x.is_finite() && x > 0.0) {
                    bail!("max_rel_force_error = {x} is invalid: expected a number > 0");
                }
                max_rel = Some(x);
            }
            "range_d_over_r" => {
                let parsed = val
                    .split_once("..")
                    .and_then(|(a, b)| Some((a.parse::<f64>().ok()?, b.parse::<f64>().ok()?)));
                match parsed {
                    Some((a, b)) if a.is_finite() && b.is_finite() && 0.0 <= a && a < b => {
                        range = Some((a, b));
                    }
                    _ => bail!("range_d_over_r: `{val}` is not `<a>..<b>` with 0 <= a < b"),
                }
            }
            _ => bail!(
                "unknown key `{k}`; expected law, max_rel_force_error, range_d_over_r, report_only"
            ),
        }
    }
    let law = law.ok_or_else(|| anyhow::anyhow!("`law=<name>` is missing"))?;
    let tolerance = match (report_only, max_rel, range) {
        (true, None, None) => Tolerance::ReportOnly,
        (true, _, _) => bail!("`report_only` excludes max_rel_force_error and range_d_over_r"),
        (false, Some(max_rel), Some(range)) => Tolerance::Enforced { max_rel, range },
        (false, None, _) => bail!("max_rel_force_error=<x> is missing (or write report_only)"),
        (false, _, None) => bail!("range_d_over_r=<a>..<b> is missing"),
    };
    Ok(LawTolerance {
        law,
        tolerance,
        line,
    })
}

/// Hertz's closed form for one sphere between two plates: each plate contact has
/// E* = E/(1-nu^2), R* = R and overlap d, so P/(E R^2) = (4/3)/(1-nu^2) (d/R)^(3/2).
pub fn hertz_two_plates(nu: f64, d: f64) -> f64 {
    4.0 / 3.0 / (1.0 - nu * nu) * d.powf(1.5)
}

/// Hertz's closed form for two unit spheres stacked between two plates, each plate moved by d
/// (plates at z = ±(2 - d)). Plate contacts: E* = E/(1-nu^2), R* = R, overlap h_p; the
/// sphere contact: E* = E/(2(1-nu^2)), R* = R/2, overlap h_s. Equal forces give
/// h_p^(3/2) = h_s^(3/2)/2^(3/2), so h_s = 2 h_p; the geometry 2 h_p + h_s = 2 d gives
/// h_p = d/2 and P/(E R^2) = (4/3)/(1-nu^2) (d/(2R))^(3/2).
pub fn hertz_stacked_pair(nu: f64, d: f64) -> f64 {
    hertz_two_plates(nu, d / 2.0)
}

/// The text of a closed-form dataset in the file format, so generated and measured data go
/// through the same reader.
pub fn closed_form_text(enclosure: Enclosure, nu: f64, points: &[f64]) -> String {
    let (test, formula, enc) = match enclosure {
        Enclosure::StackedPair => (
            "Hertz closed form, two equal spheres stacked between two rigid frictionless plates (three contacts in series)",
            "P/(E R^2) = (4/3)/(1-nu^2) (d/(2R))^1.5: plate overlaps d/2, sphere overlap d",
            "stacked_pair",
        ),
        _ => (
            "Hertz closed form, one sphere between two rigid frictionless plates",
            "P/(E R^2) = (4/3)/(1-nu^2) (d/R)^1.5 (physics.md 3 and 5.2: E* = E/(1-nu^2), R* = R, overlap d per plate)",
            "two_plates",
        ),
    };
    let mut s = String::new();
    let _ = writeln!(s, "# test: {test}");
    let _ = writeln!(s, "# material: linear elastic, nu = {nu}");
    let _ = writeln!(
        s,
        "# units: d_over_r = displacement of EACH plate towards the centre / R; force_over_er2 = force on one plate / (E R^2)"
    );
    let _ = writeln!(
        s,
        "# provenance: generated by `cargo xtask validate`: {formula}"
    );
    let _ = writeln!(s, "# enclosure: {enc}");
    let (lo, hi) = (points[0], points[points.len() - 1]);
    let _ = writeln!(
        s,
        "# tolerance: law=hertz max_rel_force_error=1e-8 range_d_over_r={lo}..{hi}"
    );
    let _ = writeln!(s, "d_over_r,force_over_er2");
    for &d in points {
        let f = match enclosure {
            Enclosure::StackedPair => hertz_stacked_pair(nu, d),
            _ => hertz_two_plates(nu, d),
        };
        let _ = writeln!(s, "{d},{f:e}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "# test: t\n# material: mu = E/(2(1+nu)), K = E/(3(1-2nu)), nu = 0.46\n#   more text\n# units: u\n# provenance: p\n# tolerance: law=nonlocal max_rel_force_error=0.02 range_d_over_r=0.005..0.25\n# tolerance: law=hertz report_only\nd_over_r,force_over_er2\n0.01,1e-3\n0.02,3e-3\n";

    #[test]
    fn parses_the_plate_format() {
        let d = parse(GOOD, "good.csv", "good").unwrap();
        assert_eq!(d.nu, 0.46);
        assert!(d.material.ends_with("more text"));
        assert_eq!(d.points.len(), 2);
        assert_eq!(
            d.tolerance_for("nonlocal"),
            Tolerance::Enforced {
                max_rel: 0.02,
                range: (0.005, 0.25)
            }
        );
        assert_eq!(d.tolerance_for("hertz"), Tolerance::ReportOnly);
        assert_eq!(d.enclosure, Enclosure::TwoPlates);
    }

    #[test]
    fn malformed_headers_name_file_line_and_field() {
        let e = parse(&GOOD.replace("nu = 0.46", "nu = x"), "f.csv", "f").unwrap_err();
        assert_eq!(
            e.to_string(),
            "f.csv:2: field `material`: no `nu = <value>` token (the Poisson ratio)"
        );
        let e = parse(&GOOD.replace("=0.02 ", "=two "), "f.csv", "f").unwrap_err();
        assert!(
            e.to_string().starts_with("f.csv:6: field `tolerance`"),
            "{e}"
        );
        let e = parse(&GOOD.replace("# units: u\n", ""), "f.csv", "f").unwrap_err();
        assert_eq!(e.to_string(), "f.csv: header field `units:` is missing");
        let e = parse(&GOOD.replace("0.02,3e-3", "0.02,abc"), "f.csv", "f").unwrap_err();
        assert_eq!(
            e.to_string(),
            "f.csv:10: column `force_over_er2`: `abc` is not a number"
        );
    }

    #[test]
    fn closed_forms_round_trip_and_agree() {
        let pts: Vec<f64> = (1..=10).map(|k| 0.01 * k as f64).collect();
        let d = parse(
            &closed_form_text(Enclosure::StackedPair, 0.35, &pts),
            "gen",
            "gen",
        )
        .unwrap();
        assert_eq!(d.enclosure, Enclosure::StackedPair);
        assert_eq!(d.nu, 0.35);
        // Series stiffness: with h_p = d/2 and h_s = d, both contact forces agree.
        let nu: f64 = 0.35;
        let d_ = 0.1_f64;
        let plate = 4.0 / 3.0 / (1.0 - nu * nu) * (d_ / 2.0).powf(1.5);
        let sphere = 4.0 / 3.0 / (2.0 * (1.0 - nu * nu)) * 0.5_f64.sqrt() * d_.powf(1.5);
        assert!((plate - sphere).abs() < 1e-15);
        assert!((d.points[9].force_over_er2 - plate).abs() < 1e-15);
    }
}
