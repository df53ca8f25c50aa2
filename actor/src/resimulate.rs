//! Re-simulating human demonstrations: reset to a demo's `init_state_dict`, then
//! step its clipped actions, as D4RL's v1 datasets were made.

use std::collections::BTreeMap;

use himaq_common::demos::{Demonstration, Matrix};
use himaq_common::Task;
use serde::Serialize;

use crate::env::{AdroitEnv, EnvError, EnvState, EpisodeEnd, TaskFields};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("demo {episode} has no init_state_dict to reset to")]
    NoInitialState { episode: usize },
    #[error("demo {episode}: init_state_dict lacks `{field}` (a {task} state needs qpos, qvel{})", task_fields_hint(*.task))]
    MissingField {
        episode: usize,
        task: Task,
        field: &'static str,
    },
    #[error("demo {episode}: init_state_dict `{field}` has {found} values, expected {expected}")]
    FieldSize {
        episode: usize,
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("demo {episode}: {source}")]
    Env { episode: usize, source: EnvError },
}

fn task_fields_hint(task: Task) -> &'static str {
    match task {
        Task::Door => ", door_body_pos",
        Task::Hammer => ", board_pos",
        Task::Pen => ", desired_orien",
        Task::Relocate => ", obj_pos, target_pos",
    }
}

/// The env state a demo starts from, from its `init_state_dict`.
pub fn initial_state(
    task: Task,
    episode: usize,
    init: &BTreeMap<String, Vec<f64>>,
) -> Result<EnvState, ReplayError> {
    let get = |field: &'static str, len: Option<usize>| -> Result<Vec<f64>, ReplayError> {
        let values = init.get(field).ok_or(ReplayError::MissingField {
            episode,
            task,
            field,
        })?;
        match len {
            Some(expected) if values.len() != expected => Err(ReplayError::FieldSize {
                episode,
                field,
                expected,
                found: values.len(),
            }),
            _ => Ok(values.clone()),
        }
    };
    let three = |field| get(field, Some(3)).map(|v| [v[0], v[1], v[2]]);
    let fields = match task {
        Task::Door => TaskFields::Door {
            door_body_pos: three("door_body_pos")?,
        },
        Task::Hammer => TaskFields::Hammer {
            board_pos: three("board_pos")?,
        },
        Task::Pen => {
            let q = get("desired_orien", Some(4))?;
            TaskFields::Pen {
                desired_orien: [q[0], q[1], q[2], q[3]],
            }
        }
        Task::Relocate => TaskFields::Relocate {
            obj_pos: three("obj_pos")?,
            target_pos: three("target_pos")?,
        },
    };
    Ok(EnvState {
        qpos: get("qpos", None)?,
        qvel: get("qvel", None)?,
        fields,
        continuation: None,
    })
}

/// The `init_state_dict` of a state: the inverse of [`initial_state`] (qpos, qvel
/// and the task's fields, by the names hand_dapg's files use).
pub fn init_state_dict(state: &EnvState) -> BTreeMap<String, Vec<f64>> {
    let mut dict = BTreeMap::from([
        ("qpos".to_string(), state.qpos.clone()),
        ("qvel".to_string(), state.qvel.clone()),
    ]);
    let fields: Vec<(&str, Vec<f64>)> = match &state.fields {
        TaskFields::Door { door_body_pos } => vec![("door_body_pos", door_body_pos.to_vec())],
        TaskFields::Hammer { board_pos } => vec![("board_pos", board_pos.to_vec())],
        TaskFields::Pen { desired_orien } => vec![("desired_orien", desired_orien.to_vec())],
        TaskFields::Relocate {
            obj_pos,
            target_pos,
        } => vec![
            ("obj_pos", obj_pos.to_vec()),
            ("target_pos", target_pos.to_vec()),
        ],
    };
    dict.extend(fields.into_iter().map(|(k, v)| (k.to_string(), v)));
    dict
}

/// What re-simulating one demo showed.
#[derive(Debug, Clone, Serialize)]
pub struct ResimulationReport {
    pub episode: usize,
    pub length: usize,
    /// Sum of the re-simulated dense rewards.
    pub return_: f64,
    pub goal_steps: usize,
    pub success_d4rl: bool,
    pub success_final: bool,
    /// The step at which the env reported a true terminal (pen dropped), if any.
    pub terminated_at: Option<usize>,
    /// Why re-simulation stopped early, if it did.
    pub unstable: Option<String>,
    /// The largest |re-simulated - recorded| observation entry over the episode.
    pub max_obs_gap: f64,
    /// The same rules judged on the recorded observations (where they allow it).
    pub recorded_goal_steps: Option<usize>,
    pub recorded_success_d4rl: Option<bool>,
    pub recorded_success_final: Option<bool>,
}

/// Replays one demo; returns the report and the re-simulated demo (re-simulated
/// observations and rewards, clipped actions, the same initial state).
pub fn resimulate(
    env: &mut AdroitEnv,
    episode: usize,
    demo: &Demonstration,
) -> Result<(ResimulationReport, Demonstration), ReplayError> {
    let task = env.task();
    let init = demo
        .init_state
        .as_ref()
        .ok_or(ReplayError::NoInitialState { episode })?;
    let state = initial_state(task, episode, init)?;
    let mut observations = env
        .reset_to(&state)
        .map_err(|source| ReplayError::Env { episode, source })?
        .to_vec();
    let (mut actions, mut rewards) = (Vec::new(), Vec::new());
    let (mut return_, mut goal_steps, mut last_goal) = (0.0, 0, false);
    let (mut terminated_at, mut unstable) = (None, None);
    let mut max_obs_gap = 0.0f64;
    for t in 0..demo.len() {
        let obs_now = &observations[t * task.obs_dim()..];
        let gap = obs_now
            .iter()
            .zip(demo.observations.row(t))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        max_obs_gap = max_obs_gap.max(gap);
        let action: Vec<f64> = demo
            .actions
            .row(t)
            .iter()
            .map(|a| a.clamp(-1.0, 1.0))
            .collect();
        let step = env
            .step(&action)
            .map_err(|source| ReplayError::Env { episode, source })?;
        if let Some(EpisodeEnd::Unstable(why)) = &step.end {
            unstable = Some(why.to_string());
            break;
        }
        if step.end == Some(EpisodeEnd::Terminated) && terminated_at.is_none() {
            terminated_at = Some(t + 1);
        }
        return_ += step.reward;
        goal_steps += usize::from(step.goal_achieved);
        last_goal = step.goal_achieved;
        actions.extend(action);
        rewards.push(step.reward);
        if t + 1 < demo.len() {
            observations.extend_from_slice(env.observation());
        }
    }
    let length = rewards.len();
    observations.truncate(length * task.obs_dim());
    let recorded: Option<Vec<bool>> = demo
        .observations
        .rows()
        .map(|obs| task.goal_from_observation(obs))
        .collect();
    let report = ResimulationReport {
        episode,
        length,
        return_,
        goal_steps,
        success_d4rl: goal_steps > task.success_min_goal_steps(),
        success_final: last_goal && unstable.is_none(),
        terminated_at,
        unstable,
        max_obs_gap,
        recorded_goal_steps: recorded.as_ref().map(|g| g.iter().filter(|x| **x).count()),
        recorded_success_d4rl: recorded
            .as_ref()
            .map(|g| g.iter().filter(|x| **x).count() > task.success_min_goal_steps()),
        recorded_success_final: recorded.as_ref().map(|g| *g.last().unwrap_or(&false)),
    };
    let resimulated = Demonstration {
        observations: Matrix {
            rows: length,
            cols: task.obs_dim(),
            data: observations,
        },
        actions: Matrix {
            rows: length,
            cols: task.act_dim(),
            data: actions,
        },
        rewards: Some(rewards),
        init_state: demo.init_state.clone(),
        origin: demo.origin.clone(),
    };
    Ok((report, resimulated))
}
