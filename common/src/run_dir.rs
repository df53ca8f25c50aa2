//! Run folders: naming, creation (never over an existing run), and the metrics
//! log every long job writes.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("{0} already holds a run (config.toml exists); pass another --out or remove it")]
    Occupied(PathBuf),
    #[error("cannot create run folder {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// `YYYYmmdd-HHMMSS` in UTC.
pub fn timestamp() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// The default folder name: `<task>-<kind>-l<levels>-s<seed>-<timestamp>`.
pub fn default_name(task: &str, kind: &str, levels: u8, seed: u64) -> String {
    format!("{task}-{kind}-l{levels}-s{seed}-{}", timestamp())
}

/// Creates `out` (or `runs/<default name>`) with its `checkpoints/`, `plots/` and
/// `eval/` folders. Refuses a folder that already holds a run.
pub fn create(out: Option<&Path>, default_name: &str) -> Result<PathBuf, RunDirError> {
    let dir = out
        .map(Path::to_path_buf)
        .unwrap_or_else(|| Path::new("runs").join(default_name));
    if dir.join("config.toml").exists() {
        return Err(RunDirError::Occupied(dir));
    }
    for sub in ["checkpoints", "plots", "eval"] {
        fs::create_dir_all(dir.join(sub)).map_err(|source| RunDirError::Create {
            path: dir.clone(),
            source,
        })?;
    }
    Ok(dir)
}

/// Appends one JSON object per line to `metrics.jsonl`, flushed after each line
/// so a crash loses nothing already logged.
pub struct MetricsLog {
    out: BufWriter<File>,
}

impl MetricsLog {
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        Ok(Self {
            out: BufWriter::new(file),
        })
    }

    pub fn write(&mut self, record: &serde_json::Value) -> std::io::Result<()> {
        writeln!(self.out, "{record}")?;
        self.out.flush()
    }
}

/// Writes `text` to `path` through a temporary file and a rename, so readers never
/// see half a file.
pub fn write_atomically(path: &Path, text: impl AsRef<[u8]>) -> std::io::Result<()> {
    let tmp = path.with_extension("partial");
    fs::write(&tmp, text)?;
    fs::rename(tmp, path)
}

/// Watches the process that started this one: `himaq train` starts the learner
/// and actors with a parent-death signal, and this is the second line of defence
/// (a launcher that died without it reaching us reparents us to another process).
pub struct ParentWatch {
    parent: i32,
}

impl ParentWatch {
    pub fn new() -> Self {
        // SAFETY: getppid cannot fail.
        Self {
            parent: unsafe { libc::getppid() },
        }
    }

    /// False once the original parent is gone.
    pub fn parent_alive(&self) -> bool {
        // SAFETY: as above.
        unsafe { libc::getppid() == self.parent }
    }
}

impl Default for ParentWatch {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamp_shape() {
        let t = timestamp();
        assert_eq!(t.len(), 15);
        assert_eq!(&t[8..9], "-");
        assert!(t[..4].parse::<u32>().unwrap() >= 2024);
    }

    #[test]
    fn an_existing_run_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let run = create(Some(&dir.path().join("r")), "x").unwrap();
        assert!(run.join("checkpoints").is_dir());
        fs::write(run.join("config.toml"), "").unwrap();
        assert!(matches!(
            create(Some(&run), "x"),
            Err(RunDirError::Occupied(_))
        ));
    }
}
