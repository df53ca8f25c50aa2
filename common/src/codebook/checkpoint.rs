//! Saving and loading trained codebooks: `codebook.safetensors` (every network and
//! codebook tensor, plus the level-1 -> level-2 lookup table) and `codebook.json`
//! (the shapes and where they came from).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::model::{CodebookShape, MacroVqVae};
use crate::config::{DecoderInput, TrainConfig};

pub const WEIGHTS_FILE: &str = "codebook.safetensors";
pub const META_FILE: &str = "codebook.json";
/// Every file a saved codebook is made of (what another host needs to load it).
pub const CHECKPOINT_FILES: [&str; 2] = [META_FILE, WEIGHTS_FILE];

/// `codebook.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CodebookMeta {
    pub task: String,
    pub seed: u64,
    pub epochs: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub horizon: usize,
    pub levels: u8,
    pub k: usize,
    pub alpha: usize,
    pub latent_dim: usize,
    pub hidden_dim: usize,
    pub decoder_input: DecoderInput,
    pub float64: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum CodebookLoadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not valid codebook metadata: {message}")]
    Meta { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Weights { path: PathBuf, message: String },
}

/// Why a training run's codebooks could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PretrainedError {
    #[error("config.toml has no train.pretrained (the pretraining run whose codebooks the policy acts through)")]
    NotSet,
    #[error(transparent)]
    Load(#[from] CodebookLoadError),
}

/// The pretraining run a training run's codebooks come from (`train.pretrained`).
pub fn pretrained_run(cfg: &TrainConfig) -> Result<&Path, PretrainedError> {
    cfg.train
        .pretrained
        .as_deref()
        .ok_or(PretrainedError::NotSet)
}

impl CodebookMeta {
    /// Reads `codebook.json` from `dir` (a run's `checkpoints/` folder).
    pub fn read(dir: &Path) -> Result<Self, CodebookLoadError> {
        let path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| CodebookLoadError::Io {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| CodebookLoadError::Meta {
            path,
            message: e.to_string(),
        })
    }

    /// The metadata of a model of `shape`, trained for `task` with `seed`.
    pub fn describe(task: &str, seed: u64, epochs: usize, shape: &CodebookShape) -> Self {
        Self {
            task: task.to_string(),
            seed,
            epochs,
            obs_dim: shape.obs_dim,
            act_dim: shape.act_dim,
            horizon: shape.horizon,
            levels: shape.levels,
            k: shape.k,
            alpha: shape.alpha,
            latent_dim: shape.latent_dim,
            hidden_dim: shape.hidden_dim,
            decoder_input: shape.decoder_input,
            float64: shape.kind == Kind::Double,
        }
    }

    pub fn shape(&self) -> CodebookShape {
        CodebookShape {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            horizon: self.horizon,
            levels: self.levels,
            k: self.k,
            alpha: self.alpha,
            latent_dim: self.latent_dim,
            hidden_dim: self.hidden_dim,
            decoder_input: self.decoder_input,
            kind: if self.float64 {
                Kind::Double
            } else {
                Kind::Float
            },
            policy_over: crate::config::PolicyOver::Subaction,
        }
    }
}

impl MacroVqVae {
    /// Writes both files into `dir`.
    pub fn save(&self, dir: &Path, meta: &CodebookMeta) -> Result<(), tch::TchError> {
        let mut named: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named.push(("lookup_table".into(), self.lookup_table()));
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
        Tensor::write_safetensors(&refs, dir.join(WEIGHTS_FILE))?;
        let json = serde_json::to_string_pretty(meta).expect("metadata serialises");
        std::fs::write(dir.join(META_FILE), json)
            .map_err(|e| tch::TchError::FileFormat(e.to_string()))
    }

    /// The codebooks a training run acts through: its `train.pretrained` run's,
    /// with the policy over the codes that `train.policy_over` names.
    pub fn load_for_training(cfg: &TrainConfig, device: Device) -> Result<Self, PretrainedError> {
        let (mut model, _) = Self::load(&pretrained_run(cfg)?.join("checkpoints"), device)?;
        model.shape.policy_over = cfg.train.policy_over;
        Ok(model)
    }

    /// Loads a saved codebook from `dir` (a run's `checkpoints/` folder).
    pub fn load(dir: &Path, device: Device) -> Result<(Self, CodebookMeta), CodebookLoadError> {
        let meta = CodebookMeta::read(dir)?;
        let weights = dir.join(WEIGHTS_FILE);
        let weight_error = |message: String| CodebookLoadError::Weights {
            path: weights.clone(),
            message,
        };
        let mut model = MacroVqVae::new(meta.shape(), device);
        let tensors =
            Tensor::read_safetensors(&weights).map_err(|e| weight_error(e.to_string()))?;
        let mut stored: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
        for (name, mut var) in model.vs.variables() {
            let value = stored
                .remove(&name)
                .ok_or_else(|| weight_error(format!("lacks tensor `{name}`")))?;
            if value.size() != var.size() {
                return Err(weight_error(format!(
                    "`{name}` has shape {:?}, the metadata implies {:?}",
                    value.size(),
                    var.size()
                )));
            }
            if value.isnan().any().int64_value(&[]) != 0 {
                return Err(weight_error(format!("`{name}` holds NaN")));
            }
            tch::no_grad(|| var.copy_(&value));
        }
        if let Some(table) = stored.remove("lookup_table") {
            if !table.to_device(device).equal(&model.lookup_table()) {
                return Err(weight_error(
                    "the stored lookup table disagrees with the codebooks".into(),
                ));
            }
        }
        model.vs.freeze();
        Ok((model, meta))
    }
}
