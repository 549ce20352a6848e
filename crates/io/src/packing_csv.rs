//! Sphere packings as CSV: `x,y,z,r` in metres, one sphere per row.
//!
//! The file starts with `# key: value` comment lines holding the generator parameters (any
//! keys), then the header row `x,y,z,r`. Numbers are written in Rust's shortest round-trip
//! form (`{:e}`), so reading a written file gives bitwise identical `f64`s. The reader skips
//! `#` lines anywhere, accepts (but does not require) the header row, and reports the file,
//! line and offending value for wrong column counts, unparsable or non-finite numbers and
//! non-positive radii.

use std::path::Path;

use grainpress_core::{Real, Vec3};

use crate::{IoError, write_atomic};

/// A packing read from CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct PackingFile {
    /// Sphere centres, metres.
    pub centers: Vec<Vec3>,
    /// Sphere radii, metres.
    pub radii: Vec<Real>,
    /// `(key, value)` pairs of the `# key: value` header lines, in file order.
    pub header: Vec<(String, String)>,
}

/// Writes a packing to `path` atomically. Header keys and values must not contain line
/// breaks (they are replaced by spaces), and a key must not contain `:`.
pub fn write_packing(
    path: &Path,
    centers: &[Vec3],
    radii: &[Real],
    header: &[(String, String)],
) -> Result<(), IoError> {
    if centers.len() != radii.len() {
        return Err(IoError::Format {
            path: path.to_path_buf(),
            line: 0,
            message: format!(
                "cannot write {} centres with {} radii: the counts must match",
                centers.len(),
                radii.len()
            ),
        });
    }
    for (key, _) in header {
        if key.contains(':') || key.trim().is_empty() {
            return Err(IoError::Format {
                path: path.to_path_buf(),
                line: 0,
                message: format!("header key {key:?} must be non-empty and contain no ':'"),
            });
        }
    }
    let one_line = |s: &str| s.replace(['\n', '\r'], " ");
    write_atomic(path, |w| {
        for (key, value) in header {
            writeln!(w, "# {}: {}", one_line(key.trim()), one_line(value.trim()))?;
        }
        let mut csv = csv::Writer::from_writer(&mut *w);
        csv.write_record(["x", "y", "z", "r"])
            .map_err(std::io::Error::other)?;
        for (c, r) in centers.iter().zip(radii) {
            csv.write_record([
                format!("{:e}", c.x),
                format!("{:e}", c.y),
                format!("{:e}", c.z),
                format!("{r:e}"),
            ])
            .map_err(std::io::Error::other)?;
        }
        csv.flush()
    })
}

/// Reads a packing written by [`write_packing`] (or any `x,y,z,r` CSV in metres).
pub fn read_packing(path: &Path) -> Result<PackingFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    let fail = |line: usize, message: String| IoError::Format {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut header = Vec::new();
    for line in text.lines() {
        if let Some(rest) = line.trim_start().strip_prefix('#')
            && let Some((k, v)) = rest.split_once(':')
        {
            header.push((k.trim().to_string(), v.trim().to_string()));
        }
    }
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .comment(Some(b'#'))
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut centers = Vec::new();
    let mut radii = Vec::new();
    let mut first = true;
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            fail(line, format!("malformed CSV: {e}"))
        })?;
        let line = record.position().map_or(0, |p| p.line() as usize);
        if record.len() == 1 && record.get(0).is_some_and(str::is_empty) {
            continue; // blank line
        }
        if first {
            first = false;
            let names: Vec<&str> = record.iter().collect();
            if names == ["x", "y", "z", "r"] {
                continue;
            }
        }
        if record.len() != 4 {
            return Err(fail(
                line,
                format!(
                    "expected 4 columns x,y,z,r, found {}: {:?}",
                    record.len(),
                    record.iter().collect::<Vec<_>>().join(",")
                ),
            ));
        }
        let mut v = [0.0; 4];
        for (k, (name, field)) in ["x", "y", "z", "r"].iter().zip(record.iter()).enumerate() {
            let x: Real = field
                .parse()
                .map_err(|_| fail(line, format!("{name} = {field:?} is not a number")))?;
            if !x.is_finite() {
                return Err(fail(line, format!("{name} = {field} is not finite")));
            }
            v[k] = x;
        }
        if v[3] <= 0.0 {
            return Err(fail(
                line,
                format!("radius r = {} must be > 0", record.get(3).unwrap_or("")),
            ));
        }
        centers.push(Vec3::new(v[0], v[1], v[2]));
        radii.push(v[3]);
    }
    Ok(PackingFile {
        centers,
        radii,
        header,
    })
}

impl PackingFile {
    /// Looks up a header value by key.
    pub fn header_value(&self, key: &str) -> Option<&str> {
        self.header
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> (Vec<Vec3>, Vec<Real>) {
        let centers = vec![
            Vec3::new(0.1, -2.5e-3, 1.0 / 3.0),
            Vec3::new(1e-300, -0.0, std::f64::consts::PI * 1e-4),
            Vec3::new(5e-3 - 1.25e-4, 3.0e-3_f64.sqrt(), 7.0e-3 / 9.0),
        ];
        let radii = vec![1.25e-4, 1.0 / 7.0 * 1e-3, f64::MIN_POSITIVE];
        (centers, radii)
    }

    #[test]
    fn round_trip_is_bitwise_exact_and_keeps_the_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bed.csv");
        let (c, r) = sample();
        let header = vec![
            (
                "generator".to_string(),
                "grainpress-packing ballistic deposition".to_string(),
            ),
            ("seed".to_string(), "1".to_string()),
            (
                "radius".to_string(),
                "{ distribution = \"monodisperse\", value = 1.25e-4 }".to_string(),
            ),
        ];
        write_packing(&path, &c, &r, &header).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("# generator: grainpress-packing"),
            "{text}"
        );
        assert!(text.contains("\nx,y,z,r\n"), "{text}");
        let back = read_packing(&path).unwrap();
        assert_eq!(back.header, header);
        assert_eq!(back.header_value("seed"), Some("1"));
        assert_eq!(back.centers.len(), 3);
        for (a, b) in back.centers.iter().zip(&c) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
        for (a, b) in back.radii.iter().zip(&r) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn header_row_is_optional_and_comments_may_appear_anywhere() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plain.csv");
        std::fs::write(
            &path,
            "# made by hand\n1,2,3,0.5\n# middle\n\n4, 5, 6, 1e-1\n",
        )
        .unwrap();
        let back = read_packing(&path).unwrap();
        assert_eq!(back.radii, vec![0.5, 0.1]);
        assert_eq!(back.centers[1], Vec3::new(4.0, 5.0, 6.0));
        assert!(back.header.is_empty());
    }

    #[test]
    fn errors_name_file_line_and_value() {
        let dir = tempfile::tempdir().unwrap();
        let check = |name: &str, body: &str, want: &[&str]| {
            let path = dir.path().join(name);
            std::fs::write(&path, body).unwrap();
            let err = read_packing(&path).unwrap_err().to_string();
            assert!(err.contains(name), "{err}");
            for w in want {
                assert!(err.contains(w), "{err} lacks {w}");
            }
        };
        check(
            "cols.csv",
            "# a: b\nx,y,z,r\n1,2,3,0.5\n1,2,3\n",
            &["line 4", "expected 4 columns", "found 3"],
        );
        check(
            "neg.csv",
            "x,y,z,r\n1,2,3,-0.5\n",
            &["line 2", "r = -0.5", "> 0"],
        );
        check("zero.csv", "1,2,3,0\n", &["line 1", "r = 0"]);
        check(
            "nan.csv",
            "x,y,z,r\n1,NaN,3,0.5\n",
            &["line 2", "y = NaN", "not finite"],
        );
        check(
            "inf.csv",
            "x,y,z,r\n1,2,3,inf\n",
            &["line 2", "r = inf", "not finite"],
        );
        check(
            "text.csv",
            "x,y,z,r\n1,2,abc,0.5\n",
            &["line 2", "z = \"abc\"", "not a number"],
        );
        let missing = dir.path().join("missing.csv");
        let err = read_packing(&missing).unwrap_err().to_string();
        assert!(err.contains("missing.csv"), "{err}");
        let err = write_packing(&dir.path().join("w.csv"), &[Vec3::zeros()], &[], &[]).unwrap_err();
        assert!(err.to_string().contains("counts must match"));
    }
}
