//! Human demonstrations: finding them ([`locate`]) and loading them into one
//! in-memory form ([`Demonstration`]) from the formats users hold.
//!
//! Dimensions are validated against the task (door 39/28, hammer 46/26, pen 45/24,
//! relocate 39/30); errors name the file, the episode and the field.

mod hand_dapg;
mod hdf5_formats;
mod locate;
pub mod pickle;
mod windows;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use hand_dapg::{load_hand_dapg, write_hand_dapg};
pub use hdf5_formats::{load_d4rl, load_minari};
pub use locate::{default_dir, detect_format, locate, DemoFormat, DemoSource, LocateDemosError};
pub use windows::{split_by_trajectory, Windows};

use crate::task::Task;

/// A row-major matrix of f64 (T steps x dim).
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Matrix {
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn rows(&self) -> impl Iterator<Item = &[f64]> {
        self.data.chunks_exact(self.cols.max(1))
    }
}

/// One demonstration episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// T x obs_dim; row t is the observation before action t.
    pub observations: Matrix,
    /// T x act_dim, as recorded (not clipped).
    pub actions: Matrix,
    /// T dense rewards, when the file holds them.
    pub rewards: Option<Vec<f64>>,
    /// The env state to reset to before replaying (hand_dapg's `init_state_dict`):
    /// qpos, qvel and the task's fields, by name.
    pub init_state: Option<BTreeMap<String, Vec<f64>>>,
    /// Who made it: a person, or a policy rolled out in the env.
    pub origin: DemoOrigin,
}

/// Who made a demonstration. Human-likeness scores are distances to the
/// demonstrations they were measured against: to expert behaviour, not human
/// behaviour, when those are policy rollouts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum DemoOrigin {
    /// Recorded from a person (the hand_dapg, D4RL and Minari human datasets).
    #[default]
    Human,
    /// Rolled out by an expert policy; `policy` says which and how (a file's
    /// `source` is then [`DemoOrigin::POLICY_SOURCE`], its `policy` this text).
    ExpertPolicy { policy: String },
}

impl DemoOrigin {
    /// The `source` a hand_dapg-layout file gives policy rollouts.
    pub const POLICY_SOURCE: &'static str = "policy rollout";

    /// How reports name the demonstrations of a set with this origin.
    pub fn label(&self) -> &'static str {
        match self {
            DemoOrigin::Human => "human",
            DemoOrigin::ExpertPolicy { .. } => "expert (DAPG policy)",
        }
    }

    /// The origin of a whole set: its demos' own when they agree, else an error
    /// naming the first that differs (scores against a mix would mean neither).
    pub fn of_set(demos: &[Demonstration]) -> Result<DemoOrigin, String> {
        let first = demos.first().map(|d| d.origin.clone()).unwrap_or_default();
        match demos.iter().position(|d| d.origin.label() != first.label()) {
            None => Ok(first),
            Some(i) => Err(format!(
                "demo {i} is {} but demo 0 is {}: a set mixes human and policy demonstrations",
                demos[i].origin.label(),
                first.label()
            )),
        }
    }
}

impl Demonstration {
    pub fn len(&self) -> usize {
        self.actions.rows
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Why demonstrations could not be loaded. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DemoLoadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a readable demonstration pickle: {source}")]
    Pickle {
        path: PathBuf,
        source: pickle::PickleError,
    },
    #[error("{path}: {message}")]
    Layout { path: PathBuf, message: String },
    #[error("{path}, episode {episode}, field `{field}`: {message}")]
    Field {
        path: PathBuf,
        episode: usize,
        field: String,
        message: String,
    },
    #[error("{path}: {message}; a run learns from and is scored against one kind, so record or pick a set of one")]
    MixedOrigins { path: PathBuf, message: String },
}

/// Loads every episode of a demo source for `task`.
pub fn load(source: &DemoSource, task: Task) -> Result<Vec<Demonstration>, DemoLoadError> {
    match source.format {
        DemoFormat::HandDapgPickle => load_hand_dapg(&source.path, task),
        DemoFormat::D4rlHdf5 => load_d4rl(&source.path, task),
        DemoFormat::Minari => load_minari(&source.path, task),
    }
}

/// Loads a source a run learns from or is scored against: every episode and
/// the origin they share. A set mixing human and policy demonstrations is
/// refused here, before anything trains on it, rather than when the run is
/// evaluated: its human-likeness scores would measure neither.
pub fn load_one_origin(
    source: &DemoSource,
    task: Task,
) -> Result<(Vec<Demonstration>, DemoOrigin), DemoLoadError> {
    let loaded = load(source, task)?;
    let origin = DemoOrigin::of_set(&loaded).map_err(|message| DemoLoadError::MixedOrigins {
        path: source.path.clone(),
        message,
    })?;
    Ok((loaded, origin))
}

/// Checks one episode's shapes and values against the task.
fn validate(
    path: &Path,
    episode: usize,
    demo: &Demonstration,
    task: Task,
) -> Result<(), DemoLoadError> {
    let field_error = |field: &str, message: String| DemoLoadError::Field {
        path: path.to_path_buf(),
        episode,
        field: field.to_string(),
        message,
    };
    let (t, obs_dim, act_dim) = (demo.actions.rows, task.obs_dim(), task.act_dim());
    if t == 0 {
        return Err(field_error("actions", "the episode has no steps".into()));
    }
    if demo.observations.cols != obs_dim {
        return Err(field_error(
            "observations",
            format!(
                "{} values per step, {task} observations have {obs_dim}",
                demo.observations.cols
            ),
        ));
    }
    if demo.actions.cols != act_dim {
        return Err(field_error(
            "actions",
            format!(
                "{} values per step, {task} actions have {act_dim}",
                demo.actions.cols
            ),
        ));
    }
    if demo.observations.rows != t {
        return Err(field_error(
            "observations",
            format!("{} steps, but actions have {t}", demo.observations.rows),
        ));
    }
    if let Some(rewards) = &demo.rewards {
        if rewards.len() != t {
            return Err(field_error(
                "rewards",
                format!("{} steps, but actions have {t}", rewards.len()),
            ));
        }
    }
    let arrays = [
        ("observations", &demo.observations.data),
        ("actions", &demo.actions.data),
    ];
    for (field, values) in arrays
        .into_iter()
        .chain(demo.rewards.as_ref().map(|r| ("rewards", r)))
    {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(field_error(
                field,
                format!("non-finite value {} at flat index {i}", values[i]),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod hdf5_tests;
