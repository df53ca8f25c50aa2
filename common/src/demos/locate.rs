//! Where demonstration files are looked for, and which format a path holds.
//!
//! Search order for a task's demos: an explicit path (`--demos`, `data.demos`),
//! then `HIMAQ_DEMOS`, then the user data folder `~/.local/share/himaq/demos`
//! (`$XDG_DATA_HOME/himaq/demos`), then the demos shipped in the repository
//! (`data/demos/`: door's, with their licence and NOTICE). A path may be a file,
//! or a folder holding files named by task in any of the three public formats.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::task::Task;

/// The on-disk formats users hold Adroit human demonstrations in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemoFormat {
    /// hand_dapg `dapg/demonstrations/<task>-v0_demos.pickle`.
    HandDapgPickle,
    /// D4RL v1 `<task>-human-v1.hdf5`.
    D4rlHdf5,
    /// Minari `D4RL/<task>/human-v2`, a folder holding `data/main_data.hdf5`.
    Minari,
}

impl fmt::Display for DemoFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DemoFormat::HandDapgPickle => "hand_dapg pickle",
            DemoFormat::D4rlHdf5 => "D4RL v1 HDF5",
            DemoFormat::Minari => "Minari dataset",
        })
    }
}

/// A demonstration source found on disk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoSource {
    pub path: PathBuf,
    pub format: DemoFormat,
}

#[derive(Debug, thiserror::Error)]
pub enum LocateDemosError {
    #[error("{path} does not exist")]
    Missing { path: PathBuf },
    #[error("{path} is not a demo file HiMAQ reads (expected .pickle, .hdf5/.h5, or a Minari folder holding data/main_data.hdf5)")]
    UnknownFormat { path: PathBuf },
    #[error("no {task} demonstrations found (looked in: {}).\n  Get `{task}-v0_demos.pickle` from the hand_dapg repository (github.com/aravindr93/hand_dapg, dapg/demonstrations/), or D4RL's `{task}-human-v1.hdf5`, or Minari's `D4RL/{task}/human-v2`,\n  and put it in {} (or pass --demos PATH, or set HIMAQ_DEMOS)", .looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "), default_dir().display())]
    NotFound { task: Task, looked: Vec<PathBuf> },
}

/// The user's default demo folder.
pub fn default_dir() -> PathBuf {
    let data_home = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|home| PathBuf::from(home).join(".local/share")))
        .unwrap_or_else(|| PathBuf::from("."));
    data_home.join("himaq/demos")
}

/// The demos shipped with the project (`data/demos/` of this checkout).
pub fn shipped_dir() -> PathBuf {
    let common = Path::new(env!("CARGO_MANIFEST_DIR"));
    common.parent().unwrap_or(common).join("data/demos")
}

/// Finds the demos of `task`, trying `explicit`, then `HIMAQ_DEMOS`, then the
/// user's folder, then the shipped ones. An explicit path that does not exist
/// is an error, not a reason to look elsewhere.
pub fn locate(task: Task, explicit: Option<&Path>) -> Result<DemoSource, LocateDemosError> {
    SearchPath {
        explicit: explicit.map(Path::to_path_buf),
        from_env: std::env::var_os("HIMAQ_DEMOS").map(PathBuf::from),
        user_dir: default_dir(),
        shipped_dir: shipped_dir(),
    }
    .locate(task)
}

/// The places [`locate`] looks, in its order; a value of its own so the search
/// can be tested apart from the user's folders.
#[derive(Debug, Clone)]
struct SearchPath {
    explicit: Option<PathBuf>,
    from_env: Option<PathBuf>,
    user_dir: PathBuf,
    shipped_dir: PathBuf,
}

impl SearchPath {
    fn locate(self, task: Task) -> Result<DemoSource, LocateDemosError> {
        let mut looked = Vec::new();
        for (path, must_exist) in [
            (self.explicit, true),
            (self.from_env, true),
            (Some(self.user_dir), false),
            (Some(self.shipped_dir), false),
        ] {
            let Some(path) = path else { continue };
            if !path.exists() {
                if must_exist {
                    return Err(LocateDemosError::Missing { path });
                }
                looked.push(path);
                continue;
            }
            if path.is_dir() && detect_format(&path).is_none() {
                if let Some(found) = find_in_dir(task, &path) {
                    return Ok(found);
                }
                looked.push(path);
                continue;
            }
            let format = detect_format(&path)
                .ok_or_else(|| LocateDemosError::UnknownFormat { path: path.clone() })?;
            return Ok(DemoSource { path, format });
        }
        Err(LocateDemosError::NotFound { task, looked })
    }
}

/// The format of a path by its name and shape (contents are checked by the loaders).
pub fn detect_format(path: &Path) -> Option<DemoFormat> {
    if path.is_dir() {
        return path
            .join("data/main_data.hdf5")
            .is_file()
            .then_some(DemoFormat::Minari);
    }
    match path.extension()?.to_str()? {
        "pickle" | "pkl" => Some(DemoFormat::HandDapgPickle),
        "hdf5" | "h5" => Some(DemoFormat::D4rlHdf5),
        _ => None,
    }
}

/// The file names each format uses for a task, tried in this order.
fn candidates(task: Task) -> [PathBuf; 5] {
    [
        format!("{task}-v0_demos.pickle").into(),
        format!("{task}-human-v1.hdf5").into(),
        format!("{task}-human-v2").into(),
        format!("D4RL/{task}/human-v2").into(),
        format!("{task}/human-v2").into(),
    ]
}

fn find_in_dir(task: Task, dir: &Path) -> Option<DemoSource> {
    candidates(task).into_iter().find_map(|name| {
        let path = dir.join(name);
        let format = path.exists().then(|| detect_format(&path)).flatten()?;
        Some(DemoSource { path, format })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folder_lookup_by_task_name() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("door-v0_demos.pickle"), b"").unwrap();
        std::fs::create_dir_all(dir.path().join("D4RL/pen/human-v2/data")).unwrap();
        std::fs::write(
            dir.path().join("D4RL/pen/human-v2/data/main_data.hdf5"),
            b"",
        )
        .unwrap();

        let door = locate(Task::Door, Some(dir.path())).unwrap();
        assert_eq!(door.format, DemoFormat::HandDapgPickle);
        let pen = locate(Task::Pen, Some(dir.path())).unwrap();
        assert_eq!(pen.format, DemoFormat::Minari);
    }

    #[test]
    fn the_shipped_door_demos_are_found() {
        let door = find_in_dir(Task::Door, &shipped_dir()).expect("data/demos holds door's");
        assert_eq!(door.format, DemoFormat::HandDapgPickle);
        assert!(find_in_dir(Task::Pen, &shipped_dir()).is_none());
    }

    #[test]
    fn explicit_missing_path_is_an_error() {
        let err = locate(Task::Door, Some(Path::new("/nonexistent/door.pickle"))).unwrap_err();
        assert!(matches!(err, LocateDemosError::Missing { .. }));
    }

    #[test]
    fn not_found_says_what_to_get() {
        // Every place empty, whatever this machine's own folders hold.
        let dir = tempfile::tempdir().unwrap();
        let search = SearchPath {
            explicit: Some(dir.path().to_path_buf()),
            from_env: None,
            user_dir: dir.path().join("user"),
            shipped_dir: shipped_dir(),
        };
        let text = match search.locate(Task::Hammer) {
            Err(err @ LocateDemosError::NotFound { .. }) => err.to_string(),
            other => panic!("expected NotFound, got {other:?}"),
        };
        assert!(text.contains("hammer-v0_demos.pickle"), "{text}");
        assert!(text.contains("HIMAQ_DEMOS"), "{text}");
    }
}
