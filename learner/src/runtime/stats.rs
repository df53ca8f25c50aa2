//! What the loop accumulates between two metrics lines, and how it prints them.

use himaq_common::messages::EpisodeSummary;

use super::LearnerError;
use crate::algos::UpdateStats;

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

pub(super) fn short(v: &serde_json::Value) -> String {
    v.as_f64().map_or_else(|| "-".into(), |x| format!("{x:.2}"))
}

pub(super) fn format_duration(seconds: f64) -> String {
    let s = seconds.round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}
