//! DAPG's expert policies (Rajeswaran et al., RSS 2018; hand_dapg's
//! `dapg/policies/<task>-v0.pickle`): read from their pickles without running any
//! code, and their mean action computed here.
//!
//! A policy is mjrl's Gaussian MLP. Its mean is `FCNetwork.forward`
//! (`mjrl/utils/fc_network.py`):
//!
//! ```text
//! x   = (obs - in_shift) / (in_scale + 1e-8)
//! x   = tanh(W_i x + b_i)            for every layer but the last
//! out = (W_L x + b_L) * out_scale + out_shift
//! ```
//!
//! and `MLP.get_action` (`mjrl/policies/gaussian_mlp.py`) acts with `out` in
//! evaluation mode, adding `exp(log_std) * N(0, I)` when exploring. These
//! policies are experts trained with RL from human demonstrations: their rollouts
//! are expert data, not human data.
//!
//! Search order for a task's policy: an explicit path (`--policy`), then the
//! folder `HIMAQ_POLICIES`, then the policies shipped in the repository
//! (`data/policies/`, with their licence and NOTICE).

use std::path::{Path, PathBuf};

use crate::demos::pickle::{self, NdArray, PickleError, Value};
use crate::task::Task;

/// Added to `in_scale` before dividing, as mjrl does.
const IN_SCALE_EPSILON: f64 = 1e-8;

#[derive(Debug, thiserror::Error)]
pub enum ExpertPolicyError {
    #[error("cannot read the policy {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a readable policy pickle: {source}")]
    Pickle { path: PathBuf, source: PickleError },
    #[error("{path} is not a DAPG (mjrl Gaussian MLP) policy: {message}")]
    Layout { path: PathBuf, message: String },
    #[error("{path} is a policy for {obs_dim}-dim observations and {act_dim}-dim actions; {task} has {} and {}", task.obs_dim(), task.act_dim())]
    WrongTask {
        path: PathBuf,
        task: Task,
        obs_dim: usize,
        act_dim: usize,
    },
    #[error("no {task} expert policy found (looked in: {}); pass --policy FILE (DAPG's `{task}-v0.pickle` from github.com/aravindr93/hand_dapg, dapg/policies/)", .looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    NotFound { task: Task, looked: Vec<PathBuf> },
    #[error("{path} does not exist")]
    Missing { path: PathBuf },
}

/// The activation between layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Tanh,
    Relu,
}

/// One fully connected layer: `weight` is out x in, row-major.
#[derive(Debug, Clone, PartialEq)]
struct Linear {
    inputs: usize,
    outputs: usize,
    weight: Vec<f64>,
    bias: Vec<f64>,
}

/// A DAPG policy's mean network and its exploration noise.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertPolicy {
    layers: Vec<Linear>,
    activation: Activation,
    in_shift: Vec<f64>,
    in_scale: Vec<f64>,
    out_shift: Vec<f64>,
    out_scale: Vec<f64>,
    /// The log standard deviation of the Gaussian the policy explored with.
    pub log_std: Vec<f64>,
}

/// The policies shipped with the project (`data/policies/` of this checkout).
pub fn shipped_dir() -> PathBuf {
    let common = Path::new(env!("CARGO_MANIFEST_DIR"));
    common.parent().unwrap_or(common).join("data/policies")
}

/// The file name DAPG gives a task's policy.
pub fn file_name(task: Task) -> String {
    format!("{task}-v0.pickle")
}

/// Finds the policy of `task`: `explicit`, then `$HIMAQ_POLICIES/<task>-v0.pickle`,
/// then the shipped one. An explicit path that does not exist is an error.
pub fn locate(task: Task, explicit: Option<&Path>) -> Result<PathBuf, ExpertPolicyError> {
    if let Some(path) = explicit {
        return match path.is_file() {
            true => Ok(path.to_path_buf()),
            false => Err(ExpertPolicyError::Missing {
                path: path.to_path_buf(),
            }),
        };
    }
    let from_env = std::env::var_os("HIMAQ_POLICIES").map(PathBuf::from);
    let looked: Vec<PathBuf> = from_env
        .into_iter()
        .chain([shipped_dir()])
        .map(|dir| dir.join(file_name(task)))
        .collect();
    match looked.iter().find(|p| p.is_file()) {
        Some(path) => Ok(path.clone()),
        None => Err(ExpertPolicyError::NotFound { task, looked }),
    }
}

impl ExpertPolicy {
    /// Reads a policy pickle and checks it against `task`'s dimensions.
    pub fn load(path: &Path, task: Task) -> Result<Self, ExpertPolicyError> {
        let bytes = std::fs::read(path).map_err(|source| ExpertPolicyError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let value =
            pickle::parse_torch_module(&bytes).map_err(|source| ExpertPolicyError::Pickle {
                path: path.to_path_buf(),
                source,
            })?;
        let policy = Self::from_value(&value).map_err(|message| ExpertPolicyError::Layout {
            path: path.to_path_buf(),
            message,
        })?;
        if policy.obs_dim() != task.obs_dim() || policy.act_dim() != task.act_dim() {
            return Err(ExpertPolicyError::WrongTask {
                path: path.to_path_buf(),
                task,
                obs_dim: policy.obs_dim(),
                act_dim: policy.act_dim(),
            });
        }
        Ok(policy)
    }

    /// The policy in a decoded pickle: an `MLP` whose `model` is an `FCNetwork`.
    pub fn from_value(root: &Value) -> Result<Self, String> {
        let mlp = object_state(root, "mjrl.policies.gaussian_mlp.MLP")?;
        let network = object_state(field(mlp, "model")?, "mjrl.utils.fc_network.FCNetwork")?;
        let list = object_state(
            field(field(network, "_modules")?, "fc_layers")?,
            "torch.nn.modules.container.ModuleList",
        )?;
        let layers = linear_layers(field(list, "_modules")?)?;
        let activation = match field(network, "nonlinearity")? {
            Value::Function(name) if name == "torch.tanh" => Activation::Tanh,
            Value::Function(name) if name == "torch.relu" => Activation::Relu,
            other => return Err(format!("`model.nonlinearity` is a {}", other.kind())),
        };
        let vector = |name: &str| -> Result<Vec<f64>, String> {
            Ok(array(field(network, name)?, name)?.data.clone())
        };
        let policy = ExpertPolicy {
            activation,
            in_shift: vector("in_shift")?,
            in_scale: vector("in_scale")?,
            out_shift: vector("out_shift")?,
            out_scale: vector("out_scale")?,
            log_std: array(field(mlp, "log_std")?, "log_std")?.data.clone(),
            layers,
        };
        policy.check_shapes()?;
        Ok(policy)
    }

    fn check_shapes(&self) -> Result<(), String> {
        for pair in self.layers.windows(2) {
            if pair[0].outputs != pair[1].inputs {
                return Err(format!(
                    "a layer of {} outputs feeds one of {} inputs",
                    pair[0].outputs, pair[1].inputs
                ));
            }
        }
        let (obs, act) = (self.obs_dim(), self.act_dim());
        for (name, values, expected) in [
            ("in_shift", &self.in_shift, obs),
            ("in_scale", &self.in_scale, obs),
            ("out_shift", &self.out_shift, act),
            ("out_scale", &self.out_scale, act),
            ("log_std", &self.log_std, act),
        ] {
            if values.len() != expected {
                return Err(format!(
                    "`{name}` has {} entries, expected {expected}",
                    values.len()
                ));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(format!("`{name}` holds a non-finite value"));
            }
        }
        if self
            .layers
            .iter()
            .any(|l| l.weight.iter().chain(&l.bias).any(|v| !v.is_finite()))
        {
            return Err("a layer holds a non-finite weight".into());
        }
        Ok(())
    }

    pub fn obs_dim(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn act_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].outputs
    }

    /// The hidden layer widths, e.g. `[32, 32]`.
    pub fn hidden_sizes(&self) -> Vec<usize> {
        self.layers[..self.layers.len() - 1]
            .iter()
            .map(|l| l.outputs)
            .collect()
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The mean action for one observation (the policy's evaluation-mode action),
    /// computed in f64 from the file's float32 weights. Not clipped: the env clips.
    ///
    /// # Panics
    /// If `obs` does not have [`Self::obs_dim`] entries.
    pub fn mean_action(&self, obs: &[f64]) -> Vec<f64> {
        assert_eq!(obs.len(), self.obs_dim(), "observation size");
        let mut x: Vec<f64> = obs
            .iter()
            .zip(self.in_shift.iter().zip(&self.in_scale))
            .map(|(o, (shift, scale))| (o - shift) / (scale + IN_SCALE_EPSILON))
            .collect();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.apply(&x);
            if i < last {
                x.iter_mut().for_each(|v| {
                    *v = match self.activation {
                        Activation::Tanh => v.tanh(),
                        Activation::Relu => v.max(0.0),
                    }
                });
            }
        }
        x.iter()
            .zip(self.out_scale.iter().zip(&self.out_shift))
            .map(|(v, (scale, shift))| v * scale + shift)
            .collect()
    }
}

impl Linear {
    fn apply(&self, x: &[f64]) -> Vec<f64> {
        self.weight
            .chunks_exact(self.inputs)
            .zip(&self.bias)
            .map(|(row, b)| b + row.iter().zip(x).map(|(w, v)| w * v).sum::<f64>())
            .collect()
    }
}

/// The state dict of an object of `class`.
fn object_state<'a>(value: &'a Value, class: &str) -> Result<&'a Value, String> {
    match value {
        Value::Object {
            class: found,
            state,
        } if found == class => Ok(state),
        Value::Object { class: found, .. } => {
            Err(format!("found a `{found}` where a `{class}` was expected"))
        }
        other => Err(format!(
            "found a {} where a `{class}` was expected",
            other.kind()
        )),
    }
}

fn field<'a>(dict: &'a Value, name: &str) -> Result<&'a Value, String> {
    dict.get(name).ok_or_else(|| format!("`{name}` is missing"))
}

fn array<'a>(value: &'a Value, name: &str) -> Result<&'a NdArray, String> {
    match value {
        Value::Array(a) => Ok(a),
        other => Err(format!("`{name}` is a {}, expected a tensor", other.kind())),
    }
}

/// `ModuleList._modules`: `Linear`s keyed "0", "1", ... in order.
fn linear_layers(modules: &Value) -> Result<Vec<Linear>, String> {
    let Value::Dict(items) = modules else {
        return Err("`fc_layers._modules` is not a dict".into());
    };
    if items.is_empty() {
        return Err("the network has no layers".into());
    }
    items
        .iter()
        .enumerate()
        .map(|(i, (key, module))| {
            if key != &Value::Str(i.to_string()) {
                return Err(format!("layer {i} is keyed {key:?}"));
            }
            let parameters = field(
                object_state(module, "torch.nn.modules.linear.Linear")?,
                "_parameters",
            )?;
            let weight = array(field(parameters, "weight")?, "weight")?;
            let bias = array(field(parameters, "bias")?, "bias")?;
            let [outputs, inputs] = weight.shape[..] else {
                return Err(format!("layer {i}'s weight has shape {:?}", weight.shape));
            };
            if bias.shape != [outputs] {
                return Err(format!(
                    "layer {i}'s bias has shape {:?}, expected [{outputs}]",
                    bias.shape
                ));
            }
            Ok(Linear {
                inputs,
                outputs,
                weight: weight.data.clone(),
                bias: bias.data.clone(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests;
