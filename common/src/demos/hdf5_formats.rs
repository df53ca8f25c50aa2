//! D4RL v1 HDF5 files and Minari dataset folders.
//!
//! D4RL `<task>-human-v1.hdf5`: flat datasets `observations` (N x obs), `actions`,
//! `rewards`, `terminals`, `timeouts`, and `infos/qpos`, `infos/qvel` plus the
//! task's fields (`infos/door_body_pos`, `infos/board_pos`, `infos/desired_orien`,
//! `infos/obj_pos` and `infos/target_pos`); an episode ends where `terminals` or
//! `timeouts` is set. Minari `D4RL/<task>/human-v2`: `data/main_data.hdf5` with one
//! group per episode (`episode_0`, ...) holding `observations` (T+1 rows: the last
//! is the final observation), `actions`, `rewards`, `terminations`, `truncations`
//! and `infos` (with `state/...` or flat fields).

use std::collections::BTreeMap;
use std::path::Path;

use super::{validate, DemoLoadError, DemoOrigin, Demonstration, Matrix};
use crate::task::Task;

/// The init_state_dict field names each task's state holds besides qpos/qvel.
fn task_fields(task: Task) -> &'static [&'static str] {
    match task {
        Task::Door => &["door_body_pos"],
        Task::Hammer => &["board_pos"],
        Task::Pen => &["desired_orien"],
        Task::Relocate => &["obj_pos", "target_pos"],
    }
}

/// A dataset's shape and its values as f64.
type Dataset = (Vec<usize>, Vec<f64>);

struct Reader<'a> {
    path: &'a Path,
}

impl Reader<'_> {
    fn layout(&self, message: impl Into<String>) -> DemoLoadError {
        DemoLoadError::Layout {
            path: self.path.to_path_buf(),
            message: message.into(),
        }
    }

    /// A dataset as (shape, f64 values); None when absent.
    fn array(&self, group: &hdf5::Group, name: &str) -> Result<Option<Dataset>, DemoLoadError> {
        if !group.link_exists(name) {
            return Ok(None);
        }
        let ds = group
            .dataset(name)
            .map_err(|e| self.layout(format!("`{name}` is not a dataset: {e}")))?;
        let shape = ds.shape();
        let values = ds
            .read_raw::<f64>()
            .or_else(|_| {
                ds.read_raw::<bool>()
                    .map(|v| v.into_iter().map(f64::from).collect())
            })
            .or_else(|_| {
                ds.read_raw::<u8>()
                    .map(|v| v.into_iter().map(f64::from).collect())
            })
            .map_err(|e| self.layout(format!("`{name}` is not numeric: {e}")))?;
        Ok(Some((shape, values)))
    }

    fn required(&self, group: &hdf5::Group, name: &str) -> Result<Dataset, DemoLoadError> {
        self.array(group, name)?
            .ok_or_else(|| self.layout(format!("lacks the dataset `{name}`")))
    }

    fn matrix(&self, group: &hdf5::Group, name: &str) -> Result<Matrix, DemoLoadError> {
        match self.required(group, name)? {
            (shape, data) if shape.len() == 2 => Ok(Matrix {
                rows: shape[0],
                cols: shape[1],
                data,
            }),
            (shape, _) => Err(self.layout(format!(
                "`{name}` has shape {shape:?}, expected (steps, dim)"
            ))),
        }
    }
}

fn open(path: &Path) -> Result<hdf5::File, DemoLoadError> {
    if !path.exists() {
        return Err(DemoLoadError::Io {
            path: path.to_path_buf(),
            source: std::io::ErrorKind::NotFound.into(),
        });
    }
    hdf5::File::open(path).map_err(|e| DemoLoadError::Layout {
        path: path.to_path_buf(),
        message: format!("not a readable HDF5 file: {e}"),
    })
}

fn slice_rows(m: &Matrix, from: usize, to: usize) -> Matrix {
    Matrix {
        rows: to - from,
        cols: m.cols,
        data: m.data[from * m.cols..to * m.cols].to_vec(),
    }
}

/// Loads a D4RL v1 HDF5 file.
pub fn load_d4rl(path: &Path, task: Task) -> Result<Vec<Demonstration>, DemoLoadError> {
    let file = open(path)?;
    let r = Reader { path };
    let root: &hdf5::Group = &file;
    let observations = r.matrix(root, "observations")?;
    let actions = r.matrix(root, "actions")?;
    let n = actions.rows;
    let flag = |name: &str| -> Result<Vec<bool>, DemoLoadError> {
        Ok(match r.array(root, name)? {
            Some((_, v)) if v.len() == n => v.into_iter().map(|x| x != 0.0).collect(),
            Some((shape, _)) => {
                return Err(r.layout(format!("`{name}` has shape {shape:?}, expected ({n},)")))
            }
            None => vec![false; n],
        })
    };
    let (terminals, timeouts) = (flag("terminals")?, flag("timeouts")?);
    // The file is cut into episodes by row: every per-step dataset needs a row
    // for each of the n actions.
    let same_steps = |name: &str, rows: usize| -> Result<(), DemoLoadError> {
        if rows == n {
            Ok(())
        } else {
            Err(r.layout(format!("`{name}` has {rows} steps, `actions` has {n}")))
        }
    };
    same_steps("observations", observations.rows)?;
    let rewards = match r.array(root, "rewards")? {
        Some((_, v)) => {
            same_steps("rewards", v.len())?;
            Some(v)
        }
        None => None,
    };
    let infos = root.group("infos").ok();
    let mut state_fields: Vec<(&str, Matrix)> = Vec::new();
    if let Some(infos) = &infos {
        for name in ["qpos", "qvel"].iter().chain(task_fields(task)) {
            if infos.link_exists(name) {
                let field = r.matrix(infos, name)?;
                same_steps(&format!("infos/{name}"), field.rows)?;
                state_fields.push((name, field));
            }
        }
    }
    // Episode boundaries: after each step flagged terminal or timeout, and at the end.
    let mut bounds = Vec::new();
    let mut start = 0;
    for t in 0..n {
        if terminals[t] || timeouts[t] || t + 1 == n {
            bounds.push((start, t + 1));
            start = t + 1;
        }
    }
    let has_state = state_fields.len() == 2 + task_fields(task).len();
    bounds
        .into_iter()
        .enumerate()
        .map(|(episode, (from, to))| {
            let demo = Demonstration {
                observations: slice_rows(&observations, from, to),
                actions: slice_rows(&actions, from, to),
                rewards: rewards.as_ref().map(|r| r[from..to].to_vec()),
                init_state: has_state.then(|| {
                    state_fields
                        .iter()
                        .map(|(name, m)| (name.to_string(), m.row(from).to_vec()))
                        .collect::<BTreeMap<_, _>>()
                }),
                origin: DemoOrigin::Human,
            };
            validate(path, episode, &demo, task)?;
            Ok(demo)
        })
        .collect()
}

/// Loads a Minari dataset folder (or its `data/main_data.hdf5`).
pub fn load_minari(path: &Path, task: Task) -> Result<Vec<Demonstration>, DemoLoadError> {
    let data = if path.is_dir() {
        path.join("data/main_data.hdf5")
    } else {
        path.to_path_buf()
    };
    let file = open(&data)?;
    let r = Reader { path: &data };
    let mut names: Vec<(usize, String)> = file
        .member_names()
        .map_err(|e| r.layout(e.to_string()))?
        .into_iter()
        .filter_map(|name| {
            name.strip_prefix("episode_")
                .and_then(|i| i.parse().ok())
                .map(|i| (i, name.clone()))
        })
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(r.layout("holds no episode_<n> groups"));
    }
    names
        .iter()
        .enumerate()
        .map(|(episode, (_, name))| {
            let group = file
                .group(name)
                .map_err(|e| r.layout(format!("`{name}`: {e}")))?;
            let mut observations = r.matrix(&group, "observations")?;
            let actions = r.matrix(&group, "actions")?;
            // Minari stores T+1 observations: the last follows the last action.
            if observations.rows == actions.rows + 1 {
                observations = slice_rows(&observations, 0, actions.rows);
            }
            let rewards = r.array(&group, "rewards")?.map(|(_, v)| v);
            let init_state = group.group("infos").ok().and_then(|infos| {
                let state = infos.group("state").unwrap_or(infos);
                ["qpos", "qvel"]
                    .iter()
                    .chain(task_fields(task))
                    .map(|field| match r.matrix(&state, field) {
                        Ok(m) if m.rows > 0 => Some((field.to_string(), m.row(0).to_vec())),
                        _ => None,
                    })
                    .collect::<Option<BTreeMap<_, _>>>()
            });
            let demo = Demonstration {
                observations,
                actions,
                rewards,
                init_state,
                origin: DemoOrigin::Human,
            };
            validate(&data, episode, &demo, task)?;
            Ok(demo)
        })
        .collect()
}
