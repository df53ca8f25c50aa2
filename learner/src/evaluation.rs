//! Periodic evaluation: every `train.eval_every_decisions` the learner asks each
//! actor for its share of `train.eval_episodes` deterministic episodes, gathers
//! their summaries, and keeps the best policy by evaluation success, then return.

use himaq_common::messages::EpisodeSummary;
use serde::{Deserialize, Serialize};

/// One evaluation round's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationResult {
    /// Macro decisions when the round was asked for.
    pub macro_decisions: u64,
    pub policy_version: u64,
    pub episodes: u64,
    pub success_d4rl: f64,
    pub success_final: f64,
    #[serde(rename = "return")]
    pub mean_return: f64,
}

impl EvaluationResult {
    /// Better by success (D4RL rule), then by return.
    pub fn beats(&self, other: &EvaluationResult) -> bool {
        (self.success_d4rl, self.mean_return) > (other.success_d4rl, other.mean_return)
    }
}

/// A round in progress.
pub struct Round {
    pub macro_decisions: u64,
    pub policy_version: u64,
    /// The policy's parameters when the round was asked for: the best checkpoint
    /// is these, not what the learner has moved on to meanwhile.
    pub params: Vec<f32>,
    expected: u64,
    summaries: Vec<EpisodeSummary>,
}

impl Round {
    pub fn new(macro_decisions: u64, policy_version: u64, params: Vec<f32>, expected: u64) -> Self {
        Self {
            macro_decisions,
            policy_version,
            params,
            expected,
            summaries: Vec::new(),
        }
    }

    pub fn add(&mut self, summary: EpisodeSummary) {
        self.summaries.push(summary);
    }

    pub fn complete(&self) -> bool {
        self.summaries.len() as u64 >= self.expected
    }

    /// The round's figures (None when no episode came back).
    pub fn result(&self) -> Option<EvaluationResult> {
        let n = self.summaries.len();
        if n == 0 {
            return None;
        }
        let mean = |f: &dyn Fn(&EpisodeSummary) -> f64| {
            self.summaries.iter().map(f).sum::<f64>() / n as f64
        };
        Some(EvaluationResult {
            macro_decisions: self.macro_decisions,
            policy_version: self.policy_version,
            episodes: n as u64,
            success_d4rl: mean(&|s| f64::from(s.success_d4rl)),
            success_final: mean(&|s| f64::from(s.success_final)),
            mean_return: mean(&|s| s.episode_return),
        })
    }
}

/// Episodes per actor for a round of `episodes` over `actors` (the first actors
/// take one more when they do not divide).
pub fn shares(episodes: usize, actors: usize) -> Vec<u64> {
    let actors = actors.max(1);
    (0..actors)
        .map(|i| (episodes / actors + usize::from(i < episodes % actors)) as u64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(success: bool, ret: f64) -> EpisodeSummary {
        EpisodeSummary {
            evaluation: 1,
            success_d4rl: u32::from(success),
            success_final: u32::from(success),
            episode_return: ret,
            ..Default::default()
        }
    }

    #[test]
    fn success_first_then_return() {
        let mut round = Round::new(100, 3, vec![], 2);
        round.add(summary(true, 10.0));
        assert!(!round.complete());
        round.add(summary(false, 30.0));
        assert!(round.complete());
        let a = round.result().unwrap();
        assert_eq!((a.success_d4rl, a.mean_return), (0.5, 20.0));
        let b = EvaluationResult {
            success_d4rl: 0.5,
            mean_return: 25.0,
            ..a.clone()
        };
        let c = EvaluationResult {
            success_d4rl: 1.0,
            mean_return: -5.0,
            ..a.clone()
        };
        assert!(b.beats(&a) && c.beats(&b) && !a.beats(&a));
    }

    #[test]
    fn shares_cover_every_episode() {
        assert_eq!(shares(10, 4), vec![3, 3, 2, 2]);
        assert_eq!(shares(1, 2), vec![1, 0]);
        assert_eq!(shares(10, 4).iter().sum::<u64>(), 10);
    }
}
