//! The learner process's loop: receive macro transitions from every actor, check
//! them (checksums, per-actor order), keep replay, run the update step, broadcast
//! weights every `runtime.publish_weights_every` updates, track policy lag, and
//! write metrics; on stop, checkpoint.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use himaq_common::config::TrainConfig;
use himaq_common::messages::Transition;
use himaq_common::run_dir::{self, MetricsLog};
use himaq_common::transport::{self, RunShape, TransportError};
use rand::SeedableRng;
use serde::Serialize;

use crate::replay::Replay;
use crate::update::Update;

/// Why the learner loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("writing the run folder: {0}")]
    Io(#[from] std::io::Error),
    #[error("saving the policy: {0}")]
    Save(#[from] tch::TchError),
    #[error("encoding the learner state: {0}")]
    State(#[from] serde_json::Error),
}

/// Where each actor's stream stands, to check order and spot dropped episodes.
#[derive(Debug, Default)]
struct ActorStream {
    episode_id: u64,
    next_step: u32,
    open: bool,
    received: u64,
}

/// Counters the learner reports (metrics lines and the final report).
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnerCounters {
    pub macro_decisions: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub weights_version: u64,
    pub episodes: u64,
    pub evaluation_episodes: u64,
    pub corrupt_transitions: u64,
    pub order_violations: u64,
    /// Episodes left unfinished by an actor that crashed or restarted.
    pub dropped_episodes: u64,
    pub transitions_per_actor: std::collections::BTreeMap<u32, u64>,
    /// The newest policy version each actor acted with: shows weights arriving.
    pub policy_version_per_actor: std::collections::BTreeMap<u32, u64>,
}

fn check_order(
    streams: &mut HashMap<u32, ActorStream>,
    counters: &mut LearnerCounters,
    t: &Transition,
) {
    let stream = streams.entry(t.actor_id).or_default();
    stream.received += 1;
    if stream.open && t.episode_id == stream.episode_id {
        if t.step != stream.next_step {
            counters.order_violations += 1;
            tracing::warn!(
                actor = t.actor_id,
                "transition {} of episode {} arrived, expected {}",
                t.step,
                t.episode_id,
                stream.next_step
            );
        }
    } else {
        if stream.open {
            counters.dropped_episodes += 1;
            tracing::info!(
                actor = t.actor_id,
                "episode {} left unfinished: dropped",
                stream.episode_id
            );
        }
        if t.step != 0 {
            counters.order_violations += 1;
            tracing::warn!(
                actor = t.actor_id,
                "episode {} began at step {}",
                t.episode_id,
                t.step
            );
        }
        stream.episode_id = t.episode_id;
    }
    stream.next_step = t.step + 1;
    stream.open = !t.flags.episode_ended();
}

pub fn run(
    cfg: &TrainConfig,
    run_dir: &Path,
    run_id: &str,
    shape: RunShape,
    mut update: impl Update,
    stop: &AtomicBool,
) -> Result<LearnerCounters, LearnerError> {
    let node = transport::node("learner")?;
    let transitions = transport::TransitionReceiver::new(&node, run_id, &shape)?;
    let weights = transport::WeightsSender::new(&node, run_id, &shape)?;
    let episodes = transport::EpisodeReceiver::new(&node, run_id, &shape)?;
    let mut metrics = MetricsLog::open(&run_dir.join("metrics.jsonl"))?;
    let mut replay = Replay::new(cfg.train.replay_capacity, shape.obs_dim);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.run.seed);
    let mut counters = LearnerCounters::default();
    let mut streams: HashMap<u32, ActorStream> = HashMap::new();

    // Version 1 is the initial policy, so actors can sync before any update.
    counters.weights_version = 1;
    weights.send(counters.weights_version, &update.policy().flat_params())?;

    let interval = Duration::from_secs_f64(cfg.log.interval_s);
    let started = Instant::now();
    let (mut last_log, mut last_counts) = (Instant::now(), (0u64, 0u64, 0u64));
    let (mut lag_sum, mut lag_n, mut loss_sum, mut loss_n) = (0u64, 0u64, 0.0, 0u64);
    let (mut returns, mut successes, mut finals) = (Vec::new(), 0u64, 0u64);
    let launcher = run_dir::ParentWatch::new();
    loop {
        // The last round only drains episode summaries and writes the final
        // metrics line, so that a run always ends with one.
        let finishing = stop.load(Ordering::Relaxed)
            || counters.macro_decisions >= cfg.train.macro_decisions
            || {
                let gone = !launcher.parent_alive();
                if gone {
                    tracing::warn!("the launcher is gone: checkpointing and stopping");
                }
                gone
            };
        let mut got = 0;
        // Take what is waiting (bounded, so updates keep pace).
        while got < 256 {
            let Some(received) = transitions.try_recv()? else {
                break;
            };
            got += 1;
            let t = match received {
                Ok(t) => t,
                Err(err) => {
                    counters.corrupt_transitions += 1;
                    tracing::warn!("dropping a transition: {err}");
                    continue;
                }
            };
            check_order(&mut streams, &mut counters, &t);
            *counters
                .transitions_per_actor
                .entry(t.actor_id)
                .or_default() += 1;
            let seen = counters
                .policy_version_per_actor
                .entry(t.actor_id)
                .or_default();
            *seen = (*seen).max(t.policy_version);
            counters.macro_decisions += 1;
            counters.env_steps += u64::from(t.executed);
            lag_sum += counters.weights_version.saturating_sub(t.policy_version);
            lag_n += 1;
            if !t.flags.unstable {
                replay.push(&t);
            }
        }
        // One gradient step per macro transition (MAQ's ratio).
        while !finishing && counters.updates < counters.macro_decisions {
            let Some(stats) = update.update(&replay, &mut rng) else {
                break;
            };
            counters.updates += 1;
            loss_sum += stats.loss;
            loss_n += 1;
            if counters.updates % cfg.runtime.publish_weights_every == 0 {
                counters.weights_version += 1;
                weights.send(counters.weights_version, &update.policy().flat_params())?;
            }
            if got == 0 {
                break;
            }
        }
        while let Some(summary) = episodes.try_recv()? {
            if summary.evaluation != 0 {
                counters.evaluation_episodes += 1;
                continue;
            }
            counters.episodes += 1;
            returns.push(summary.episode_return);
            successes += u64::from(summary.success_d4rl);
            finals += u64::from(summary.success_final);
        }
        if finishing || last_log.elapsed() >= interval {
            let dt = last_log.elapsed().as_secs_f64().max(1e-3);
            let (d0, e0, u0) = last_counts;
            let n_ep = returns.len().max(1) as f64;
            let record = serde_json::json!({
                "step": counters.macro_decisions, "macro_decisions": counters.macro_decisions,
                "env_steps": counters.env_steps, "episodes": counters.episodes, "updates": counters.updates,
                "evaluation_episodes": counters.evaluation_episodes,
                "return": if returns.is_empty() { serde_json::Value::Null } else { (returns.iter().sum::<f64>() / n_ep).into() },
                "success_d4rl": if returns.is_empty() { serde_json::Value::Null } else { (successes as f64 / n_ep).into() },
                "success_final": if returns.is_empty() { serde_json::Value::Null } else { (finals as f64 / n_ep).into() },
                "loss": if loss_n == 0 { serde_json::Value::Null } else { (loss_sum / loss_n as f64).into() },
                "updates_per_s": (counters.updates - u0) as f64 / dt,
                "env_steps_per_s": (counters.env_steps - e0) as f64 / dt,
                "macro_decisions_per_s": (counters.macro_decisions - d0) as f64 / dt,
                "policy_lag": if lag_n == 0 { 0.0 } else { lag_sum as f64 / lag_n as f64 },
                "weights_version": counters.weights_version,
                "corrupt_transitions": counters.corrupt_transitions, "order_violations": counters.order_violations,
                "dropped_episodes": counters.dropped_episodes, "transitions_per_actor": counters.transitions_per_actor,
                "policy_version_per_actor": counters.policy_version_per_actor,
                "elapsed_s": started.elapsed().as_secs_f64(),
            });
            metrics.write(&record)?;
            tracing::info!(
                "decisions {} | env steps {} ({:.0}/s) | episodes {} | return {} | success {} | updates {:.0}/s | lag {:.2}",
                counters.macro_decisions,
                counters.env_steps,
                (counters.env_steps - e0) as f64 / dt,
                counters.episodes,
                record["return"],
                record["success_d4rl"],
                (counters.updates - u0) as f64 / dt,
                record["policy_lag"].as_f64().unwrap_or(0.0)
            );
            last_counts = (
                counters.macro_decisions,
                counters.env_steps,
                counters.updates,
            );
            last_log = Instant::now();
            (lag_sum, lag_n, loss_sum, loss_n) = (0, 0, 0.0, 0);
            returns.clear();
            (successes, finals) = (0, 0);
        }
        if finishing {
            break;
        }
        if got == 0 {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    save_checkpoint(run_dir, &update, &counters)?;
    Ok(counters)
}

fn save_checkpoint(
    run_dir: &Path,
    update: &impl Update,
    counters: &LearnerCounters,
) -> Result<(), LearnerError> {
    let dir = run_dir.join("checkpoints");
    std::fs::create_dir_all(&dir)?;
    update.policy().vs.save(dir.join("policy.safetensors"))?;
    run_dir::write_atomically(
        &dir.join("learner_state.json"),
        serde_json::to_string_pretty(counters)?,
    )?;
    tracing::info!("checkpoint written to {}", dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use himaq_common::messages::TransitionFlags;

    fn t(actor_id: u32, episode_id: u64, step: u32, ended: bool) -> Transition {
        Transition {
            actor_id,
            episode_id,
            step,
            code: 0,
            policy_version: 0,
            reward: 0.0,
            flags: TransitionFlags {
                time_limit: ended,
                ..Default::default()
            },
            executed: 1,
            horizon: 1,
            state: vec![0.0],
            next_state: vec![0.0],
            actions: vec![0.0],
        }
    }

    #[test]
    fn order_checks_and_dropped_episodes() {
        let (mut streams, mut c) = (HashMap::new(), LearnerCounters::default());
        for tr in [
            t(0, 1, 0, false),
            t(1, 9, 0, false),
            t(0, 1, 1, true),
            t(0, 2, 0, false),
            t(1, 9, 1, false),
        ] {
            check_order(&mut streams, &mut c, &tr);
        }
        assert_eq!((c.order_violations, c.dropped_episodes), (0, 0));
        // Actor 1 restarted: a new episode while 9 was open drops 9.
        check_order(&mut streams, &mut c, &t(1, 100, 0, false));
        assert_eq!(c.dropped_episodes, 1);
        // A gap inside an episode, and an episode that does not start at 0.
        check_order(&mut streams, &mut c, &t(0, 2, 2, false));
        check_order(&mut streams, &mut c, &t(1, 101, 3, false));
        assert_eq!(c.order_violations, 2);
    }
}
