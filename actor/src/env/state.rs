//! The full state of an Adroit env: what `get_state` returns and `set_state` and
//! `reset_to` take.

use serde::{Deserialize, Serialize};

use himaq_common::Task;

/// The model fields each task randomises at reset. Named as in the demos'
/// `init_state_dict`; each holds the model field that `set_env_state` writes
/// (for relocate the object's `body_pos` and the target's `site_pos`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskFields {
    Door {
        door_body_pos: [f64; 3],
    },
    Hammer {
        board_pos: [f64; 3],
    },
    Pen {
        desired_orien: [f64; 4],
    },
    Relocate {
        obj_pos: [f64; 3],
        target_pos: [f64; 3],
    },
}

impl TaskFields {
    pub fn task(&self) -> Task {
        match self {
            TaskFields::Door { .. } => Task::Door,
            TaskFields::Hammer { .. } => Task::Hammer,
            TaskFields::Pen { .. } => Task::Pen,
            TaskFields::Relocate { .. } => Task::Relocate,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvState {
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    pub fields: TaskFields,
    /// The solver's warm start and the time; present in states taken from a live
    /// env so that continuing from them is bit-identical to never stopping. A
    /// demonstration's initial state has neither (both start from zero).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continuation: Option<Continuation>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Continuation {
    pub qacc_warmstart: Vec<f64>,
    pub time: f64,
    /// Env steps taken in the episode so far (the time limit counts on from it).
    pub steps: usize,
    /// Steps with the goal achieved so far in the episode.
    pub goal_steps: usize,
}
