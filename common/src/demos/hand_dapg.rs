//! hand_dapg's `<task>-v0_demos.pickle`: a list of dicts with `observations`,
//! `actions`, `rewards` (numpy float64 arrays) and `init_state_dict`. Files
//! HiMAQ records from a policy (`himaq demos record`) add `source`
//! (`"policy rollout"`) and `policy` (which policy, and how it was rolled out).

use std::collections::BTreeMap;
use std::path::Path;

use super::pickle::{self, NdArray, Value};
use super::{validate, DemoLoadError, DemoOrigin, Demonstration, Matrix};
use crate::task::Task;

pub fn load_hand_dapg(path: &Path, task: Task) -> Result<Vec<Demonstration>, DemoLoadError> {
    let bytes = std::fs::read(path).map_err(|source| DemoLoadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let root = pickle::parse(&bytes).map_err(|source| DemoLoadError::Pickle {
        path: path.to_path_buf(),
        source,
    })?;
    let Value::List(episodes) = root else {
        return Err(DemoLoadError::Layout {
            path: path.to_path_buf(),
            message: format!(
                "the top level is a {}, hand_dapg files hold a list of episodes",
                root.kind()
            ),
        });
    };
    if episodes.is_empty() {
        return Err(DemoLoadError::Layout {
            path: path.to_path_buf(),
            message: "the file holds no episodes".into(),
        });
    }
    episodes
        .iter()
        .enumerate()
        .map(|(episode, value)| {
            let demo = episode_from(path, episode, value)?;
            validate(path, episode, &demo, task)?;
            Ok(demo)
        })
        .collect()
}

fn episode_from(
    path: &Path,
    episode: usize,
    value: &Value,
) -> Result<Demonstration, DemoLoadError> {
    let field_error = |field: &str, message: String| DemoLoadError::Field {
        path: path.to_path_buf(),
        episode,
        field: field.to_string(),
        message,
    };
    if !matches!(value, Value::Dict(_)) {
        return Err(field_error(
            "(episode)",
            format!("is a {}, expected a dict", value.kind()),
        ));
    }
    let array = |field: &str| -> Result<&NdArray, DemoLoadError> {
        match value.get(field) {
            Some(Value::Array(a)) => Ok(a),
            Some(other) => Err(field_error(
                field,
                format!("is a {}, expected a numpy array", other.kind()),
            )),
            None => Err(field_error(field, "is missing".into())),
        }
    };
    let matrix = |field: &str| -> Result<Matrix, DemoLoadError> {
        let a = array(field)?;
        match a.shape[..] {
            [rows, cols] => Ok(Matrix {
                rows,
                cols,
                data: a.data.clone(),
            }),
            _ => Err(field_error(
                field,
                format!("has shape {:?}, expected (steps, dim)", a.shape),
            )),
        }
    };
    let rewards = match value.get("rewards") {
        None => None,
        Some(_) => {
            let a = array("rewards")?;
            if a.shape.len() != 1 {
                return Err(field_error(
                    "rewards",
                    format!("has shape {:?}, expected (steps,)", a.shape),
                ));
            }
            Some(a.data.clone())
        }
    };
    let init_state = match value.get("init_state_dict") {
        None => None,
        Some(Value::Dict(items)) => {
            let mut state = BTreeMap::new();
            for (key, item) in items {
                let Value::Str(name) = key else {
                    return Err(field_error(
                        "init_state_dict",
                        "has a key that is not a string".into(),
                    ));
                };
                let values = match item {
                    Value::Array(a) => a.data.clone(),
                    Value::Float(f) => vec![*f],
                    Value::Int(i) => vec![*i as f64],
                    other => {
                        return Err(field_error(
                            &format!("init_state_dict.{name}"),
                            format!("is a {}", other.kind()),
                        ))
                    }
                };
                if values.iter().any(|v| !v.is_finite()) {
                    return Err(field_error(
                        &format!("init_state_dict.{name}"),
                        "holds a non-finite value".into(),
                    ));
                }
                state.insert(name.clone(), values);
            }
            Some(state)
        }
        Some(other) => {
            return Err(field_error(
                "init_state_dict",
                format!("is a {}, expected a dict", other.kind()),
            ))
        }
    };
    Ok(Demonstration {
        observations: matrix("observations")?,
        actions: matrix("actions")?,
        rewards,
        init_state,
        origin: origin_from(value).map_err(|(field, message)| field_error(field, message))?,
    })
}

/// `source` absent or `"human"`: a person's; `"policy rollout"`: a policy's,
/// described by `policy`.
pub(super) fn origin_from(value: &Value) -> Result<DemoOrigin, (&'static str, String)> {
    let text = |field: &'static str| match value.get(field) {
        None => Ok(None),
        Some(Value::Str(s)) => Ok(Some(s.clone())),
        Some(other) => Err((field, format!("is a {}, expected a string", other.kind()))),
    };
    match text("source")?.as_deref() {
        None | Some("human") => Ok(DemoOrigin::Human),
        Some(DemoOrigin::POLICY_SOURCE) => Ok(DemoOrigin::ExpertPolicy {
            policy: text("policy")?.unwrap_or_else(|| "an unnamed policy".into()),
        }),
        Some(other) => Err((
            "source",
            format!(
                "is `{other}`; HiMAQ knows `human` and `{}`",
                DemoOrigin::POLICY_SOURCE
            ),
        )),
    }
}

/// Writes demonstrations in the same format (readable by Python's `pickle` with
/// numpy, and by [`load_hand_dapg`]).
pub fn write_hand_dapg(path: &Path, demos: &[Demonstration]) -> std::io::Result<()> {
    let array = |shape: Vec<usize>, data: &[f64]| {
        Value::Array(NdArray {
            shape,
            data: data.to_vec(),
        })
    };
    let key = |k: &str| Value::Str(k.to_string());
    let episodes = demos
        .iter()
        .map(|demo| {
            let mut items = vec![
                (
                    key("observations"),
                    array(
                        vec![demo.observations.rows, demo.observations.cols],
                        &demo.observations.data,
                    ),
                ),
                (
                    key("actions"),
                    array(
                        vec![demo.actions.rows, demo.actions.cols],
                        &demo.actions.data,
                    ),
                ),
            ];
            if let Some(rewards) = &demo.rewards {
                items.push((key("rewards"), array(vec![rewards.len()], rewards)));
            }
            if let Some(state) = &demo.init_state {
                let fields = state
                    .iter()
                    .map(|(k, v)| (key(k), array(vec![v.len()], v)))
                    .collect();
                items.push((key("init_state_dict"), Value::Dict(fields)));
            }
            if let DemoOrigin::ExpertPolicy { policy } = &demo.origin {
                items.push((key("source"), key(DemoOrigin::POLICY_SOURCE)));
                items.push((key("policy"), key(policy)));
            }
            Value::Dict(items)
        })
        .collect();
    let mut bytes = Vec::new();
    pickle::write(&Value::List(episodes), &mut bytes);
    // Write beside the target, then rename: a crash never leaves half a file.
    let tmp = path.with_extension("pickle.partial");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}
