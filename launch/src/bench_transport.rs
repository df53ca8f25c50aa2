//! `himaq bench transport`: what the runtime costs an actor, measured side by side.
//!
//! - overhead: macro steps/s of one actor with and without publishing its
//!   transitions to a learner (a draining subscriber on another thread);
//! - weight broadcast: latency from publishing the policy's parameters to an
//!   actor having swapped them into its network (p50, p99);
//! - scaling: total env steps/s with 1 and 2 actors (threads, each with its own
//!   env and networks) while the learner is idle, and with it training.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use himaq_actor::env::AdroitEnv;
use himaq_actor::macro_actor::MacroActor;
use himaq_actor::{assets, bench as env_bench};
use himaq_common::codebook::{CodebookShape, MacroVqVae};
use himaq_common::config::{CodebookSection, TrainConfig};
use himaq_common::messages::Transition;
use himaq_common::policy::PolicyNet;
use himaq_common::transport::{self, RunShape};
use himaq_common::Task;
use himaq_learner::algos::discrete_sac::DiscreteSac;
use himaq_learner::algos::{Algorithm, Data};
use himaq_learner::replay::Replay;
use rand::SeedableRng;
use serde::Serialize;
use tch::Device;

#[derive(Debug, Serialize)]
pub struct TransportReport {
    pub macro_steps_per_s_without_publishing: f64,
    pub macro_steps_per_s_publishing: f64,
    pub publishing_ratio: f64,
    pub weights_params: usize,
    pub weights_latency_p50_us: f64,
    pub weights_latency_p99_us: f64,
    pub weights_latency_max_us: f64,
    pub env_steps_per_s_1_actor: f64,
    pub env_steps_per_s_2_actors: f64,
    pub scaling_2_over_1: f64,
    pub env_steps_per_s_2_actors_learner_training: f64,
    pub learner_updates_per_s: f64,
}

pub(crate) fn make_actor(actor_id: u32) -> anyhow::Result<MacroActor> {
    let task = Task::Door;
    tch::manual_seed(0);
    let codebook = MacroVqVae::new(
        CodebookShape::new(task.obs_dim(), task.act_dim(), &CodebookSection::default()),
        Device::Cpu,
    );
    let policy = PolicyNet::new(
        task.obs_dim(),
        codebook.shape.policy_codes(),
        256,
        Device::Cpu,
    );
    let env = AdroitEnv::new(task, &assets::locate(None)?)?;
    Ok(MacroActor::new(actor_id, 1, env, Some(codebook), policy))
}

fn shape() -> RunShape {
    let policy = PolicyNet::new(Task::Door.obs_dim(), 64, 256, Device::Cpu);
    RunShape {
        actors: 2,
        obs_dim: Task::Door.obs_dim(),
        horizon: 9,
        act_dim: Task::Door.act_dim(),
        policy_params: policy.param_count(),
    }
}

/// Macro steps/s over `steps` macro steps, optionally publishing each transition.
/// Every call replays the same episodes (same seeds, the deterministic policy), so
/// the two variants simulate identical trajectories.
fn acting_rate(
    actor: &mut MacroActor,
    steps: u64,
    publish: Option<&transport::TransitionSender>,
) -> anyhow::Result<f64> {
    actor.start_generation(0);
    let start = Instant::now();
    for _ in 0..steps {
        let step = actor.step(false, true)?;
        if let Some(sender) = publish {
            sender.send(&step.transition)?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn overhead(run_id: &str, seconds: f64, repeats: usize) -> anyhow::Result<(f64, f64)> {
    let shape = shape();
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(Barrier::new(2));
    let drain = {
        let (run_id, stop, ready) = (run_id.to_string(), stop.clone(), ready.clone());
        std::thread::spawn(move || -> anyhow::Result<u64> {
            env_bench::pin_to_core(1);
            let node = transport::node("bench-learner")?;
            let receiver = transport::TransitionReceiver::new(&node, &run_id, &shape)?;
            ready.wait();
            let mut received = 0;
            while !stop.load(Ordering::Relaxed) {
                match receiver.try_recv()? {
                    Some(t) => {
                        t?;
                        received += 1;
                    }
                    None => std::thread::sleep(Duration::from_micros(200)),
                }
            }
            Ok(received)
        })
    };
    ready.wait();
    env_bench::pin_to_core(0);
    let node = transport::node("bench-actor")?;
    let sender = transport::TransitionSender::new(&node, run_id, &shape, stop.clone())?;
    let mut actor = make_actor(0)?;
    acting_rate(&mut actor, 50, Some(&sender))?; // warm-up, and the connection
                                                 // About `seconds` per run at ~300 macro steps/s.
    let steps = (seconds * 300.0) as u64;
    let (mut plain, mut publishing) = (0.0f64, 0.0f64);
    for _ in 0..repeats {
        plain = plain.max(acting_rate(&mut actor, steps, None)?);
        publishing = publishing.max(acting_rate(&mut actor, steps, Some(&sender))?);
    }
    stop.store(true, Ordering::Relaxed);
    drain.join().expect("drain thread")?;
    Ok((plain, publishing))
}

fn weights_latency(run_id: &str, samples: usize) -> anyhow::Result<(usize, Vec<f64>)> {
    let shape = shape();
    let published_at = Arc::new((0..=samples).map(|_| AtomicU64::new(0)).collect::<Vec<_>>());
    let epoch = Instant::now();
    let ready = Arc::new(Barrier::new(2));
    let swapped = Arc::new(AtomicU64::new(0));
    let receiver = {
        let (run_id, published_at, ready, swapped) = (
            run_id.to_string(),
            published_at.clone(),
            ready.clone(),
            swapped.clone(),
        );
        std::thread::spawn(move || -> anyhow::Result<Vec<f64>> {
            env_bench::pin_to_core(1);
            let node = transport::node("bench-weights-actor")?;
            let mut weights = transport::WeightsReceiver::new(&node, &run_id, &shape)?;
            let mut policy = PolicyNet::new(Task::Door.obs_dim(), 64, 256, Device::Cpu);
            ready.wait();
            let mut latencies = Vec::new();
            while latencies.len() < samples {
                if let Some(w) = weights.try_latest()? {
                    policy.load_flat(&w.params).map_err(anyhow::Error::msg)?;
                    let now = epoch.elapsed().as_nanos() as u64;
                    let sent = published_at[w.version as usize].load(Ordering::Acquire);
                    latencies.push((now - sent) as f64 / 1e3);
                    swapped.store(w.version, Ordering::Release);
                }
            }
            Ok(latencies)
        })
    };
    env_bench::pin_to_core(0);
    let node = transport::node("bench-weights-learner")?;
    let sender = transport::WeightsSender::new(&node, run_id, &shape)?;
    let policy = PolicyNet::new(Task::Door.obs_dim(), 64, 256, Device::Cpu);
    let params = policy.flat_params();
    ready.wait();
    for version in 1..=samples as u64 {
        published_at[version as usize].store(epoch.elapsed().as_nanos() as u64, Ordering::Release);
        sender.send(version, &params)?;
        // As in training, the next publish comes well after the last was taken.
        let wait = Instant::now();
        while swapped.load(Ordering::Acquire) < version && wait.elapsed() < Duration::from_secs(1) {
            std::hint::spin_loop();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut latencies = receiver.join().expect("receiver thread")?;
    latencies.sort_by(|a, b| a.total_cmp(b));
    Ok((params.len(), latencies))
}

/// Total env steps/s of `actors` acting threads over `seconds`, optionally with a
/// learner thread updating meanwhile (returns its updates/s too).
fn scaling(actors: usize, seconds: f64, learner: bool) -> anyhow::Result<(f64, f64)> {
    let stop = Arc::new(AtomicBool::new(false));
    let start_line = Arc::new(Barrier::new(actors + 1 + usize::from(learner)));
    let mut handles = Vec::new();
    for id in 0..actors {
        let (stop, start_line) = (stop.clone(), start_line.clone());
        handles.push(std::thread::spawn(move || -> anyhow::Result<u64> {
            tch::set_num_threads(1);
            env_bench::pin_to_core(id % 2);
            let mut actor = make_actor(id as u32)?;
            start_line.wait();
            let before = actor.env_steps;
            while !stop.load(Ordering::Relaxed) {
                actor.step(false, false)?;
            }
            Ok(actor.env_steps - before)
        }));
    }
    let updater = learner.then(|| {
        let (stop, start_line) = (stop.clone(), start_line.clone());
        std::thread::spawn(move || -> u64 {
            let cfg = TrainConfig::default();
            // The learner's real update: MAQ's RLPD (discrete SAC, 64 + 64).
            let mut update = DiscreteSac::new(
                &cfg.sac,
                cfg.rlpd.human_fraction,
                cfg.train.gamma,
                PolicyNet::new(39, 64, 256, Device::Cpu),
                cfg.run.init,
                Device::Cpu,
            );
            let mut replay = Replay::new(10_000, 39);
            let t = Transition {
                actor_id: 0,
                episode_id: 0,
                step: 0,
                code: 3,
                policy_version: 0,
                reward: 1.0,
                flags: Default::default(),
                executed: 9,
                horizon: 9,
                state: vec![0.1; 39],
                next_state: vec![0.2; 39],
                actions: vec![0.0; 9 * 28],
            };
            for code in 0..1000 {
                replay.push(
                    &Transition {
                        code: code % 64,
                        reward: f64::from(code % 7),
                        ..t.clone()
                    },
                    cfg.train.time_limit,
                );
            }
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
            start_line.wait();
            let mut updates = 0;
            while !stop.load(Ordering::Relaxed) {
                update.update(
                    &Data {
                        online: &replay,
                        human: &replay,
                    },
                    &mut rng,
                );
                updates += 1;
            }
            updates
        })
    });
    start_line.wait();
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop.store(true, Ordering::Relaxed);
    let mut steps = 0;
    for h in handles {
        steps += h.join().expect("actor thread")?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let updates = updater
        .map(|h| h.join().expect("learner thread"))
        .unwrap_or(0);
    Ok((steps as f64 / elapsed, updates as f64 / elapsed))
}

pub fn run(seconds: f64, repeats: usize) -> anyhow::Result<TransportReport> {
    tch::set_num_threads(1);
    let run_id = format!("bench{:x}", std::process::id());
    let (plain, publishing) = overhead(&run_id, seconds, repeats)?;
    let (params, latencies) = weights_latency(&run_id, 1000)?;
    let pct = |p: f64| latencies[((latencies.len() - 1) as f64 * p).round() as usize];
    let (one, _) = scaling(1, seconds * 2.0, false)?;
    let (two, _) = scaling(2, seconds * 2.0, false)?;
    let (two_training, updates) = scaling(2, seconds * 2.0, true)?;
    Ok(TransportReport {
        macro_steps_per_s_without_publishing: plain,
        macro_steps_per_s_publishing: publishing,
        publishing_ratio: publishing / plain,
        weights_params: params,
        weights_latency_p50_us: pct(0.5),
        weights_latency_p99_us: pct(0.99),
        weights_latency_max_us: *latencies.last().unwrap(),
        env_steps_per_s_1_actor: one,
        env_steps_per_s_2_actors: two,
        scaling_2_over_1: two / one,
        env_steps_per_s_2_actors_learner_training: two_training,
        learner_updates_per_s: updates,
    })
}
