//! Periodic evaluation: every `train.eval_every_decisions` the learner asks each
//! actor for its share of `train.eval_episodes` deterministic episodes from the
//! round's seeds, gathers their summaries, and keeps the best policy by
//! `train.select_by` (MAQ: the highest mean return).

use himaq_common::config::Selection;
use himaq_common::messages::EpisodeSummary;
use himaq_common::seeds::SeedRange;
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
    /// The episodes' reset seeds (absent in checkpoints of older builds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<SeedRange>,
}

impl EvaluationResult {
    /// Strictly better than `other` by `rule` (so ties keep the earlier round).
    pub fn beats(&self, other: &EvaluationResult, rule: Selection) -> bool {
        let key = |r: &EvaluationResult| match rule {
            Selection::Return => (r.mean_return, 0.0),
            Selection::SuccessD4rl => (r.success_d4rl, r.mean_return),
            Selection::SuccessFinal => (r.success_final, r.mean_return),
        };
        key(self) > key(other)
    }
}

/// A round in progress.
pub struct Round {
    pub macro_decisions: u64,
    pub policy_version: u64,
    /// The policy's parameters when the round was asked for: the best checkpoint
    /// is these, not what the learner has moved on to meanwhile.
    pub params: Vec<f32>,
    pub seeds: SeedRange,
    summaries: Vec<EpisodeSummary>,
}

impl Round {
    pub fn new(
        macro_decisions: u64,
        policy_version: u64,
        params: Vec<f32>,
        seeds: SeedRange,
    ) -> Self {
        Self {
            macro_decisions,
            policy_version,
            params,
            seeds,
            summaries: Vec::new(),
        }
    }

    pub fn add(&mut self, summary: EpisodeSummary) {
        self.summaries.push(summary);
    }

    pub fn complete(&self) -> bool {
        self.summaries.len() as u64 >= self.seeds.count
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
            seeds: Some(self.seeds),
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
    fn each_rule_ranks_rounds_ties_keep_the_earlier() {
        let seeds = SeedRange { first: 7, count: 2 };
        let mut round = Round::new(100, 3, vec![], seeds);
        round.add(summary(true, 10.0));
        assert!(!round.complete());
        round.add(summary(false, 30.0));
        assert!(round.complete());
        let a = round.result().unwrap();
        assert_eq!((a.success_d4rl, a.mean_return), (0.5, 20.0));
        assert_eq!(a.seeds, Some(seeds));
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
        let rule = Selection::SuccessD4rl;
        assert!(b.beats(&a, rule) && c.beats(&b, rule) && !a.beats(&a, rule));
        // MAQ's rule: return alone.
        let rule = Selection::Return;
        assert!(b.beats(&a, rule) && !c.beats(&b, rule) && !a.beats(&a, rule));
        let d = EvaluationResult {
            success_final: 1.0,
            success_d4rl: 0.0,
            ..a.clone()
        };
        assert!(d.beats(&c, Selection::SuccessFinal) && !d.beats(&c, Selection::SuccessD4rl));
    }

    #[test]
    fn shares_cover_every_episode() {
        assert_eq!(shares(10, 4), vec![3, 3, 2, 2]);
        assert_eq!(shares(1, 2), vec![1, 0]);
        assert_eq!(shares(10, 4).iter().sum::<u64>(), 10);
    }
}
