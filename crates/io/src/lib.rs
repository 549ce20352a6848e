//! The one place grainpress reads and writes files.
//!
//! Every output goes through [`write_atomic`]: the content is written to a temporary file in
//! the destination folder and renamed over the destination only once complete, so a crash or
//! an error never leaves a half-written result behind.

#![warn(missing_docs)]

pub mod packing_csv;

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// An input or output failure, naming the file involved.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused an operation on `path`.
    #[error("{path}: {source}")]
    Os {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file's content is not what was expected.
    #[error("{path}, line {line}: {message}")]
    Format {
        /// File concerned.
        path: PathBuf,
        /// One-based line number (0 when unknown).
        line: usize,
        /// What is wrong, as a sentence.
        message: String,
    },
}

impl IoError {
    /// Wraps an OS error for `path`.
    pub fn os(path: &Path, source: std::io::Error) -> Self {
        Self::Os {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Writes `path` atomically: `fill` writes into a buffered temporary file in the same folder,
/// which is flushed, synced and renamed over `path` only if `fill` succeeds. The file gets the
/// permissions of any file the process creates (0o666 less the umask), not the owner-only mode
/// of a temporary file.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<(), IoError>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|e| IoError::os(&dir, e))?;
    let mut builder = tempfile::Builder::new();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let tmp = builder
        .tempfile_in(&dir)
        .map_err(|e| IoError::os(&dir, e))?;
    let mut w = BufWriter::new(tmp);
    fill(&mut w).map_err(|e| IoError::os(path, e))?;
    let tmp = w
        .into_inner()
        .map_err(|e| IoError::os(path, e.into_error()))?;
    tmp.as_file().sync_all().map_err(|e| IoError::os(path, e))?;
    tmp.persist(path).map_err(|e| IoError::os(path, e.error))?;
    Ok(())
}

/// Writes `value` as pretty-printed JSON to `path`, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), IoError> {
    write_atomic(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(std::io::Error::other)?;
        writeln!(w)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_leaves_no_file_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        let err = write_atomic(&path, |w| {
            writeln!(w, "a,b")?;
            Err(std::io::Error::other("simulated failure"))
        });
        assert!(err.is_err());
        assert!(!path.exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "temporary file left"
        );
        write_atomic(&path, |w| writeln!(w, "a,b")).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n");
    }

    #[cfg(unix)]
    #[test]
    fn an_output_has_the_mode_of_any_new_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain.csv");
        std::fs::write(&plain, "a\n").unwrap();
        let out = dir.path().join("out.csv");
        write_atomic(&out, |w| writeln!(w, "a")).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(format!("{:o}", mode(&out)), format!("{:o}", mode(&plain)));
    }
}
