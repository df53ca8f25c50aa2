//! What the loop accumulates between two metrics lines, and how it prints them.

use himaq_common::messages::EpisodeSummary;

use super::{LearnerCounters, LearnerError};
use crate::algos::UpdateStats;
use crate::checkpoint::LoopState;
use crate::evaluation::EvaluationResult;
use crate::replay::Replay;

/// Running means of the figures updates report, between two metrics lines.
#[derive(Default)]
pub(super) struct StatMeans(Vec<(&'static str, f64, u64)>);

impl StatMeans {
    pub(super) fn add(&mut self, stats: &UpdateStats) {
        for &(name, value) in &stats.0 {
            match self.0.iter_mut().find(|(n, _, _)| *n == name) {
                Some(entry) => {
                    entry.1 += value;
                    entry.2 += 1;
                }
                None => self.0.push((name, value, 1)),
            }
        }
    }

    pub(super) fn drain_into(&mut self, record: &mut serde_json::Value) {
        for (name, sum, n) in self.0.drain(..) {
            record[name] = (sum / n as f64).into();
        }
    }
}

pub(super) fn check_finite(
    stats: &UpdateStats,
    what: &'static str,
    update: u64,
) -> Result<(), LearnerError> {
    match stats.0.iter().find(|(_, v)| !v.is_finite()) {
        Some(&(name, value)) => Err(LearnerError::Diverged {
            what,
            name,
            value,
            update,
        }),
        None => Ok(()),
    }
}

/// Training episodes between two metrics lines.
#[derive(Default)]
pub(super) struct EpisodeWindow {
    episodes: u64,
    return_sum: f64,
    successes: u64,
    finals: u64,
}

impl EpisodeWindow {
    pub(super) fn add(&mut self, s: &EpisodeSummary) {
        self.episodes += 1;
        self.return_sum += s.episode_return;
        self.successes += u64::from(s.success_d4rl);
        self.finals += u64::from(s.success_final);
    }

    /// Mean return, success (D4RL rule) and success (final step); null without episodes.
    pub(super) fn means(&self) -> [serde_json::Value; 3] {
        let mean = |total: f64| {
            if self.episodes == 0 {
                serde_json::Value::Null
            } else {
                (total / self.episodes as f64).into()
            }
        };
        [
            mean(self.return_sum),
            mean(self.successes as f64),
            mean(self.finals as f64),
        ]
    }
}

/// What happened since the last metrics line.
pub(super) struct Interval {
    pub(super) decisions_at_start: u64,
    pub(super) env_steps_at_start: u64,
    pub(super) updates_at_start: u64,
    pub(super) episodes: EpisodeWindow,
    /// Weights versions the transitions' policies were behind, summed.
    pub(super) lag_sum: u64,
    pub(super) lag_count: u64,
    /// The evaluation round that ended in the interval, if one did.
    pub(super) evaluation: Option<EvaluationResult>,
}

impl Interval {
    pub(super) fn new(c: &LearnerCounters) -> Self {
        Self {
            decisions_at_start: c.macro_decisions,
            env_steps_at_start: c.env_steps,
            updates_at_start: c.updates,
            episodes: EpisodeWindow::default(),
            lag_sum: 0,
            lag_count: 0,
            evaluation: None,
        }
    }

    /// The interval's metrics line (rates over `dt` seconds), less the update
    /// means and the run's clock, which the loop adds.
    pub(super) fn record(
        &self,
        st: &LoopState,
        published: bool,
        online: &Replay,
        human: &Replay,
        dt: f64,
    ) -> serde_json::Value {
        let c = &st.counters;
        let [mean_return, success_d4rl, success_final] = self.episodes.means();
        let mut record = serde_json::json!({
            "phase": if published { "online" } else { "warmup" },
            "step": c.macro_decisions, "macro_decisions": c.macro_decisions,
            "env_steps": c.env_steps, "episodes": c.episodes, "updates": c.updates,
            "offline_updates": st.offline_updates_done,
            "evaluation_episodes": c.evaluation_episodes,
            "return": mean_return, "success_d4rl": success_d4rl, "success_final": success_final,
            "updates_per_s": (c.updates - self.updates_at_start) as f64 / dt,
            "env_steps_per_s": (c.env_steps - self.env_steps_at_start) as f64 / dt,
            "macro_decisions_per_s": (c.macro_decisions - self.decisions_at_start) as f64 / dt,
            "policy_lag": if self.lag_count == 0 { 0.0 } else { self.lag_sum as f64 / self.lag_count as f64 },
            "weights_version": c.weights_version,
            "online_replay": online.len(), "human_replay": human.len(),
            "corrupt_transitions": c.corrupt_transitions, "order_violations": c.order_violations,
            "dropped_episodes": c.dropped_episodes, "joined_episodes": c.joined_episodes, "transitions_per_actor": c.transitions_per_actor,
            "policy_version_per_actor": c.policy_version_per_actor,
        });
        if let Some(e) = &self.evaluation {
            record["eval_success_d4rl"] = e.success_d4rl.into();
            record["eval_success_final"] = e.success_final.into();
            record["eval_return"] = e.mean_return.into();
            record["eval_episodes"] = e.episodes.into();
        }
        record
    }
}

pub(super) fn short(v: &serde_json::Value) -> String {
    v.as_f64().map_or_else(|| "-".into(), |x| format!("{x:.2}"))
}

pub(super) fn format_duration(seconds: f64) -> String {
    let s = seconds.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}
