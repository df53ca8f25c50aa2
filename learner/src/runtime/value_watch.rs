//! Watches the critics for divergence. Each metrics line gets the largest return
//! the rewards seen so far allow (`q_bound` = max |macro reward| / (1 - gamma)) and
//! the critics' Q on a fixed spread of the relabelled human windows
//! (`human_q_min`, `human_q_mean`, `human_q_max`). The batch mean `q_mean` can look
//! healthy while the values of whole demos drift (IQL's plain critics did: mean Q
//! inside the bound, V over one demo's states at -197,000): the spread over the
//! human windows shows it, and a warning names the guard once either leaves three
//! times the bound.

use tch::Device;

use crate::algos::Algorithm;
use crate::replay::{Batch, Replay};

/// At most this many human windows are valued per metrics line, evenly spread
/// over the buffer: about 4 GFLOP for a ten-critic ensemble, under 1% of a
/// 10-second interval on one core.
const PROBE_WINDOWS: usize = 2048;

/// How far past the bound an estimate goes before the warning.
const WARN_FACTOR: f64 = 3.0;

pub struct ValueWatch {
    /// The probed human transitions; None without human data (SAC).
    probe: Option<Batch>,
    largest_reward: f64,
    gamma: f64,
    /// The `--set` that guards this algorithm's critics, for the warning.
    guard: String,
    warned: bool,
}

/// The critics' values of the probed human windows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanValues {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
}

impl ValueWatch {
    pub fn new(human: &Replay, gamma: f64, guard: String, device: Device) -> Self {
        let probe = (!human.is_empty()).then(|| {
            let n = human.len().min(PROBE_WINDOWS);
            let indices: Vec<usize> = (0..n).map(|i| i * human.len() / n).collect();
            human.batch(&indices, device)
        });
        let largest_reward = human
            .rewards
            .iter()
            .fold(0.0f64, |m, r| m.max(f64::from(r.abs())));
        Self {
            probe,
            largest_reward,
            gamma,
            guard,
            warned: false,
        }
    }

    /// Widens the bound by a reward from online data.
    pub fn see_reward(&mut self, reward: f64) {
        self.largest_reward = self.largest_reward.max(reward.abs());
    }

    /// max |macro reward| / (1 - gamma): no true Q-value lies beyond it.
    pub fn bound(&self) -> f64 {
        self.largest_reward / (1.0 - self.gamma)
    }

    pub fn human_values(&self, algo: &dyn Algorithm) -> Option<HumanValues> {
        let q = algo.q_of(self.probe.as_ref()?);
        Some(HumanValues {
            min: q.min().double_value(&[]),
            mean: q.mean(tch::Kind::Float).double_value(&[]),
            max: q.max().double_value(&[]),
        })
    }

    /// Adds `q_bound` and the human windows' values to a metrics line and warns
    /// (once per process) when an estimate is far past the bound.
    pub fn annotate(&mut self, record: &mut serde_json::Value, algo: &dyn Algorithm) {
        let bound = self.bound();
        record["q_bound"] = bound.into();
        let human = self.human_values(algo);
        if let Some(h) = human {
            record["human_q_min"] = h.min.into();
            record["human_q_mean"] = h.mean.into();
            record["human_q_max"] = h.max.into();
        }
        let estimates = [
            ("the batch's mean Q", record["q_mean"].as_f64()),
            ("Q on a human window", human.map(|h| h.min)),
            ("Q on a human window", human.map(|h| h.max)),
        ];
        let Some((what, q)) = estimates
            .into_iter()
            .filter_map(|(what, q)| Some((what, q?)))
            .find(|(_, q)| far_past(*q, bound))
        else {
            return;
        };
        if !self.warned {
            tracing::warn!(
                "{what} ({q:.0}) is past {WARN_FACTOR}x the largest possible return ({bound:.0}): the critics are diverging; LayerNorm critics ({}) guard against this",
                self.guard
            );
            self.warned = true;
        }
    }
}

fn far_past(q: f64, bound: f64) -> bool {
    bound > 0.0 && q.abs() > WARN_FACTOR * bound
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_estimates_far_past_the_bound_count() {
        assert!(!far_past(17_000.0, 18_000.0));
        assert!(!far_past(-50_000.0, 18_000.0));
        assert!(far_past(-60_000.0, 18_000.0));
        assert!(far_past(f64::INFINITY, 18_000.0));
        // No reward seen yet: no bound to be past.
        assert!(!far_past(1e9, 0.0));
    }
}
