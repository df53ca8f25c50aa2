//! What a resumed run needs, written as one folder that is swapped in whole:
//! `checkpoints/resume/` holds `learner.safetensors` (every network, target
//! network, optimizer moment and the algorithm's counters), `replay.safetensors`
//! (online replay), `state.json` (the loop's counters, the RNG position, the
//! best evaluation) and, written last, `manifest.json` (each file's size and
//! sha256). A new checkpoint is written to `resume.new/`; then the current one
//! becomes `resume.previous/` and the new one `resume/`, so the last two are
//! kept. Loading takes the newest folder whose files match its manifest: a
//! truncated or corrupted checkpoint falls back to the one before, saying so; a
//! write that fails (a full disk, a read-only folder) removes its partial folder
//! and leaves both earlier ones as they were.
//! `checkpoints/policy.safetensors` is the latest policy, for `himaq eval`.
//! `checkpoints/offline/` is the same kind of folder, written once when IQL's
//! offline stage ends, before any online data, with that moment's policy beside
//! it: `himaq eval --checkpoint offline` reads the policy, `himaq train
//! --from-offline` starts new online stages from the rest.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::algos::Algorithm;
use crate::evaluation::EvaluationResult;
use crate::replay::Replay;
use crate::runtime::LearnerCounters;

pub const RESUME_DIR: &str = "resume";
/// The checkpoint before the newest, kept beside it.
const PREVIOUS_SUFFIX: &str = ".previous";
/// Each file's size and sha256, written last: its presence marks a complete folder.
const MANIFEST: &str = "manifest.json";
/// The offline stage's checkpoint folder, under `checkpoints/`.
pub const OFFLINE_DIR: &str = "offline";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("writing the checkpoint in {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint tensors in {path}: {source}")]
    Tensors {
        path: PathBuf,
        source: tch::TchError,
    },
    #[error("{path}: {source}")]
    State {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("no checkpoint to resume from in {0} (the run never checkpointed)")]
    Missing(PathBuf),
    #[error("{path} does not match its manifest: {reason}")]
    Damaged { path: PathBuf, reason: String },
    #[error("no loadable checkpoint in {checkpoints}: {}", .tried.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    NoneLoadable {
        checkpoints: PathBuf,
        tried: Vec<CheckpointError>,
    },
}

/// Where the learner's RNG stands (ChaCha8: seed, stream, word position).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// u128 as a string: JSON numbers do not hold it.
    pub word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng, std::num::ParseIntError> {
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse()?);
        Ok(rng)
    }
}

/// The loop's own state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoopState {
    pub counters: LearnerCounters,
    pub rng: RngState,
    pub offline_updates_done: u64,
    pub online_updates: u64,
    pub next_evaluation_at: u64,
    pub best: Option<EvaluationResult>,
    pub evaluations: Vec<EvaluationResult>,
    /// Evaluation rounds asked for so far: the next round's place in the
    /// selection seed range.
    #[serde(default)]
    pub rounds_opened: u64,
    /// Actor generations to start from on resume, so episode ids never repeat.
    pub next_generation: u64,
    pub elapsed_s: f64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn tensors(path: &Path) -> impl FnOnce(tch::TchError) -> CheckpointError + '_ {
    move |source| CheckpointError::Tensors {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the resume folder and the latest policy under `checkpoints`.
pub fn save(
    checkpoints: &Path,
    algo: &dyn Algorithm,
    online: &Replay,
    state: &LoopState,
) -> Result<(), CheckpointError> {
    write_folder(&checkpoints.join(RESUME_DIR), algo, online, state, false)?;
    let policy = checkpoints.join("policy.safetensors");
    algo.policy().vs.save(&policy).map_err(tensors(&policy))?;
    Ok(())
}

/// Keeps the learner as the offline stage left it, policy included, in
/// `checkpoints/offline/` (online updates change the resume folder and the
/// latest policy from here on).
pub fn save_offline(
    checkpoints: &Path,
    algo: &dyn Algorithm,
    online: &Replay,
    state: &LoopState,
) -> Result<(), CheckpointError> {
    write_folder(&checkpoints.join(OFFLINE_DIR), algo, online, state, true)
}

/// `dir` with `suffix` added to its name (`resume` -> `resume.new`).
fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    dir.with_file_name(name)
}

/// Writes one checkpoint folder whole: into `<dir>.new`, then swapped in, the
/// current one kept as `<dir>.previous`. A crash mid-write leaves the earlier
/// ones intact; a failed write removes its partial folder.
fn write_folder(
    dir: &Path,
    algo: &dyn Algorithm,
    online: &Replay,
    state: &LoopState,
    with_policy: bool,
) -> Result<(), CheckpointError> {
    let fresh = sibling(dir, ".new");
    let written = write_files(&fresh, algo, online, state, with_policy);
    if written.is_err() {
        // Free what the failed write took (a full disk needs it back).
        let _ = std::fs::remove_dir_all(&fresh);
        return written;
    }
    let (previous, old) = (sibling(dir, PREVIOUS_SUFFIX), sibling(dir, ".old"));
    if dir.exists() {
        if previous.exists() {
            std::fs::remove_dir_all(&previous).map_err(io(&previous))?;
        }
        std::fs::rename(dir, &previous).map_err(io(dir))?;
    }
    std::fs::rename(&fresh, dir).map_err(io(&fresh))?;
    // A folder left by the older layout's swap.
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// The files of one checkpoint folder, the manifest last.
fn write_files(
    fresh: &Path,
    algo: &dyn Algorithm,
    online: &Replay,
    state: &LoopState,
    with_policy: bool,
) -> Result<(), CheckpointError> {
    if fresh.exists() {
        std::fs::remove_dir_all(fresh).map_err(io(fresh))?;
    }
    std::fs::create_dir_all(fresh).map_err(io(fresh))?;
    let learner = fresh.join("learner.safetensors");
    Tensor::write_safetensors(&on_host(algo.state_tensors()), &learner)
        .map_err(tensors(&learner))?;
    let replay = fresh.join("replay.safetensors");
    Tensor::write_safetensors(&online.state_tensors("online"), &replay)
        .map_err(tensors(&replay))?;
    let state_path = fresh.join("state.json");
    let text = serde_json::to_string_pretty(state).map_err(|source| CheckpointError::State {
        path: state_path.clone(),
        source,
    })?;
    std::fs::write(&state_path, text).map_err(io(&state_path))?;
    if with_policy {
        let policy = fresh.join("policy.safetensors");
        let variables = on_host(algo.policy().vs.variables().into_iter().collect());
        Tensor::write_safetensors(&variables, &policy).map_err(tensors(&policy))?;
    }
    write_manifest(fresh)
}

/// One file's entry in a manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FileDigest {
    bytes: u64,
    sha256: String,
}

fn digest(path: &Path) -> Result<FileDigest, CheckpointError> {
    let data = std::fs::read(path).map_err(io(path))?;
    Ok(FileDigest {
        bytes: data.len() as u64,
        sha256: himaq_common::digest::sha256_hex(&data),
    })
}

/// Every file of `dir` but the manifest, by name.
fn folder_files(dir: &Path) -> Result<Vec<String>, CheckpointError> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name != MANIFEST)
        .collect();
    names.sort();
    Ok(names)
}

fn write_manifest(dir: &Path) -> Result<(), CheckpointError> {
    let entries = folder_files(dir)?
        .into_iter()
        .map(|name| Ok((name.clone(), digest(&dir.join(&name))?)))
        .collect::<Result<std::collections::BTreeMap<_, _>, CheckpointError>>()?;
    let path = dir.join(MANIFEST);
    let text = serde_json::to_string_pretty(&entries).map_err(|source| CheckpointError::State {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text).map_err(io(&path))
}

/// A folder's files against its manifest. A folder of the older layout (no
/// manifest, but a state.json) is taken as it is.
fn verify(dir: &Path) -> Result<(), CheckpointError> {
    let damaged = |reason: String| CheckpointError::Damaged {
        path: dir.to_path_buf(),
        reason,
    };
    let path = dir.join(MANIFEST);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return match dir.join("state.json").is_file() {
            true => Ok(()),
            false => Err(damaged("no manifest.json: the write did not finish".into())),
        };
    };
    let entries: std::collections::BTreeMap<String, FileDigest> =
        serde_json::from_str(&text).map_err(|e| damaged(format!("manifest.json: {e}")))?;
    for (name, expected) in &entries {
        let found = digest(&dir.join(name)).map_err(|e| damaged(format!("{name}: {e}")))?;
        if found.bytes != expected.bytes {
            return Err(damaged(format!(
                "{name} has {} bytes, the manifest says {} (truncated?)",
                found.bytes, expected.bytes
            )));
        }
        if found.sha256 != expected.sha256 {
            return Err(damaged(format!(
                "{name}'s sha256 differs from the manifest's (corrupted)"
            )));
        }
    }
    Ok(())
}

/// What [`save`] wrote, read back.
pub struct Saved {
    pub learner: HashMap<String, Tensor>,
    pub replay: HashMap<String, Tensor>,
    pub state: LoopState,
}

/// The resume folders present, newest first: `resume/`, `resume.previous/` and
/// (a crash between the older layout's two renames) `resume.old/`.
fn resume_candidates(checkpoints: &Path) -> Vec<PathBuf> {
    [
        RESUME_DIR.to_string(),
        format!("{RESUME_DIR}{PREVIOUS_SUFFIX}"),
        format!("{RESUME_DIR}.old"),
    ]
    .into_iter()
    .map(|name| checkpoints.join(name))
    .filter(|d| d.is_dir())
    .collect()
}

/// Whether the run has written a resume checkpoint (loadable or not: loading
/// says which, and why not).
pub fn exists(checkpoints: &Path) -> bool {
    !resume_candidates(checkpoints).is_empty()
}

/// The resume folder to read: the newest of [`resume_candidates`] that matches
/// its manifest; each one passed over is logged with why.
fn resume_dir(checkpoints: &Path) -> Result<PathBuf, CheckpointError> {
    let candidates = resume_candidates(checkpoints);
    if candidates.is_empty() {
        return Err(CheckpointError::Missing(checkpoints.to_path_buf()));
    }
    let mut tried = Vec::new();
    for dir in candidates {
        match verify(&dir).and_then(|()| read_state(&dir).map(|_| ())) {
            Ok(()) => {
                if !tried.is_empty() {
                    tracing::warn!("resuming from {} instead", dir.display());
                }
                return Ok(dir);
            }
            Err(err) => {
                tracing::warn!("passing over a checkpoint: {err}");
                tried.push(err);
            }
        }
    }
    Err(CheckpointError::NoneLoadable {
        checkpoints: checkpoints.to_path_buf(),
        tried,
    })
}

fn read_state(dir: &Path) -> Result<LoopState, CheckpointError> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    serde_json::from_str(&text).map_err(|source| CheckpointError::State { path, source })
}

/// Only the loop's state (counters, generations), without the tensors.
pub fn load_state(checkpoints: &Path) -> Result<LoopState, CheckpointError> {
    read_state(&resume_dir(checkpoints)?)
}

/// Reads what [`save`] wrote.
pub fn load(checkpoints: &Path) -> Result<Saved, CheckpointError> {
    let dir = resume_dir(checkpoints)?;
    let read = |name: &str| -> Result<HashMap<String, Tensor>, CheckpointError> {
        let path = dir.join(name);
        Ok(Tensor::read_safetensors(&path)
            .map_err(tensors(&path))?
            .into_iter()
            .collect())
    };
    Ok(Saved {
        learner: read("learner.safetensors")?,
        replay: read("replay.safetensors")?,
        state: read_state(&dir)?,
    })
}

/// Tensors moved to host memory, where the file writer reads them: a learner
/// on a GPU writes the same files as one on the CPU, which either loads.
pub(crate) fn on_host(tensors: Vec<(String, Tensor)>) -> Vec<(String, Tensor)> {
    tensors
        .into_iter()
        .map(|(name, t)| (name, t.to_device(tch::Device::Cpu)))
        .collect()
}

/// Writes `params` as the best policy, with its evaluation, into `checkpoints/best/`.
pub fn save_best(
    checkpoints: &Path,
    policy: &himaq_common::policy::PolicyNet,
    params: &[f32],
    result: &EvaluationResult,
) -> Result<(), CheckpointError> {
    let dir = checkpoints.join("best");
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let mut snapshot = himaq_common::policy::PolicyNet::with_head(
        policy.obs_dim,
        policy.head,
        policy.hidden,
        tch::Device::Cpu,
    );
    snapshot
        .load_flat(params)
        .map_err(|e| CheckpointError::Tensors {
            path: dir.clone(),
            source: tch::TchError::Shape(e),
        })?;
    let path = dir.join("policy.safetensors");
    snapshot.vs.save(&path).map_err(tensors(&path))?;
    let json = dir.join("evaluation.json");
    himaq_common::run_dir::write_atomically(
        &json,
        serde_json::to_string_pretty(result).map_err(|source| CheckpointError::State {
            path: json.clone(),
            source,
        })?,
    )
    .map_err(io(&json))
}

#[cfg(test)]
mod tests;
