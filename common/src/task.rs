//! The four Adroit dexterous-manipulation tasks and the facts about each that
//! every process needs (dimensions, time limits, the success rule).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    Door,
    Hammer,
    Pen,
    Relocate,
}

impl Task {
    pub const ALL: [Task; 4] = [Task::Door, Task::Hammer, Task::Pen, Task::Relocate];

    pub fn name(self) -> &'static str {
        match self {
            Task::Door => "door",
            Task::Hammer => "hammer",
            Task::Pen => "pen",
            Task::Relocate => "relocate",
        }
    }

    /// Length of the observation vector (D4RL's `-v1` observation).
    /// D4RL's reference returns (random, expert) for `<task>-human-v0`, from its
    /// `infos.py`: the normalised score is 100 (R - random) / (expert - random).
    pub fn d4rl_reference_returns(self) -> (f64, f64) {
        match self {
            Task::Door => (-56.512833, 2880.5693087298737),
            Task::Hammer => (-274.856578, 12794.134825156867),
            Task::Pen => (96.262799, 3076.8331017826877),
            Task::Relocate => (-6.425911, 4233.877797728884),
        }
    }

    /// D4RL's normalised score of an episode return.
    pub fn d4rl_score(self, episode_return: f64) -> f64 {
        let (random, expert) = self.d4rl_reference_returns();
        100.0 * (episode_return - random) / (expert - random)
    }

    pub fn obs_dim(self) -> usize {
        match self {
            Task::Door => 39,
            Task::Hammer => 46,
            Task::Pen => 45,
            Task::Relocate => 39,
        }
    }

    /// Number of actuators, i.e. the primitive action dimension.
    pub fn act_dim(self) -> usize {
        match self {
            Task::Door => 28,
            Task::Hammer => 26,
            Task::Pen => 24,
            Task::Relocate => 30,
        }
    }

    /// Time limit in env steps (D4RL registration).
    pub fn max_episode_steps(self) -> usize {
        match self {
            Task::Pen => 100,
            _ => 200,
        }
    }

    /// D4RL's episode-level success: `goal_achieved` on more than this many steps.
    pub fn success_min_goal_steps(self) -> usize {
        match self {
            Task::Pen => 20,
            _ => 25,
        }
    }

    /// `goal_achieved` judged from an observation alone, where the observation
    /// holds what the rule needs (door: hinge angle; pen: position and orientation
    /// differences; relocate: object-target offset). Hammer's nail depth is not in
    /// its observation: `None`.
    pub fn goal_from_observation(self, obs: &[f64]) -> Option<bool> {
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        match self {
            Task::Door => Some(obs[28] >= 1.35),
            Task::Pen => {
                let similarity: f64 = obs[33..36]
                    .iter()
                    .zip(&obs[36..39])
                    .map(|(a, b)| a * b)
                    .sum();
                Some(norm(&obs[39..42]) < 0.075 && similarity > 0.95)
            }
            Task::Relocate => Some(norm(&obs[36..39]) < 0.1),
            Task::Hammer => None,
        }
    }

    /// File name of the MJCF model inside the Adroit assets folder.
    pub fn model_file(self) -> String {
        format!("adroit_{}.xml", self.name())
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown task `{0}`: expected one of door, hammer, pen, relocate")]
pub struct UnknownTask(pub String);

impl FromStr for Task {
    type Err = UnknownTask;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|task| task.name() == s)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for task in Task::ALL {
            assert_eq!(task.name().parse::<Task>().unwrap(), task);
        }
        assert!("drawer".parse::<Task>().is_err());
    }
}
