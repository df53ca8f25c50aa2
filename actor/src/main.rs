//! `himaq-actor`: one actor process. Started by `himaq train`; steps its env with
//! the latest policy weights and publishes macro transitions to the learner.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use clap::Parser;
use himaq_actor::assets;
use himaq_actor::env::AdroitEnv;
use himaq_actor::macro_actor::MacroActor;
use himaq_common::config::{Algorithm, TrainConfig};
use himaq_common::messages::{Control, EpisodeSummary, Heartbeat};
use himaq_common::transport::{self, RunShape};
use himaq_common::{config, logging};

#[derive(Debug, Parser)]
#[command(
    name = "himaq-actor",
    about = "One HiMAQ actor process (started by `himaq train`)"
)]
struct Args {
    /// The run folder holding config.toml.
    #[arg(long)]
    run_dir: PathBuf,
    /// The run's service namespace.
    #[arg(long)]
    run_id: String,
    #[arg(long)]
    actor_id: u32,
    /// How many times this actor id was started before (episode ids continue).
    #[arg(long, default_value_t = 0)]
    generation: u64,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    let result = start(&args).map(|()| std::process::ExitCode::SUCCESS);
    logging::exit_status(&format!("actor {}", args.actor_id), result)
}

fn start(args: &Args) -> anyhow::Result<()> {
    let cfg: TrainConfig = config::resolve(Some(&args.run_dir.join("config.toml")), &[])?;
    logging::init(&cfg.log);
    tch::set_num_threads(1);
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    run(args, &cfg, &stop)
}

fn run(args: &Args, cfg: &TrainConfig, stop: &Arc<AtomicBool>) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let task = cfg.run.task;
    let env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    let (codebook, policy) = himaq_actor::rollout::acting_parts(cfg)?;
    let what = match codebook {
        Some(_) => format!("{} codes", policy.codes()),
        None => format!("{}-dimensional primitive actions", task.act_dim()),
    };
    let shape = RunShape::for_run(cfg)?;
    let mut actor = MacroActor::new(args.actor_id, cfg.run.seed, env, codebook, policy);
    actor.start_generation(args.generation);

    let node = transport::node(&format!("actor-{}", args.actor_id))?;
    let transitions = transport::TransitionSender::new(&node, &args.run_id, &shape, stop.clone())?;
    let mut weights = transport::WeightsReceiver::new(&node, &args.run_id, &shape)?;
    let control = transport::ControlReceiver::new(&node, &args.run_id, &shape)?;
    let episodes = transport::EpisodeSender::new(&node, &args.run_id, &shape)?;
    let vitals = Arc::new(Vitals::default());
    let heartbeat = spawn_heartbeat(args, cfg, shape, vitals.clone())?;
    tracing::info!(
        actor = args.actor_id,
        generation = args.generation,
        "acting on {task} with {what}"
    );

    let (mut paused, mut evaluate_left, mut evaluated) = (false, 0u64, 0u64);
    let (mut evaluation_seeds, mut manual_evaluation) = (0u64, false);
    let launcher = himaq_common::run_dir::ParentWatch::new();
    // Evaluation episodes run on their own env, so the training episode in
    // progress goes on untouched afterwards.
    let mut evaluation_env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    // Before the learner's first weights: uniformly random codes (the warm-up,
    // which the learner ends by publishing), or, for IQL, which learns offline
    // first, nothing.
    let act_before_weights = cfg.train.algo != Algorithm::Iql;
    let actors = cfg.runtime.actors.max(1) as u64;
    while !stop.load(Ordering::Relaxed) {
        while let Some(command) = control.try_recv()? {
            if !command.applies_to(args.actor_id) {
                continue;
            }
            match command.command {
                Control::PAUSE => paused = true,
                Control::RESUME => paused = false,
                Control::STOP => stop.store(true, Ordering::Relaxed),
                Control::EVALUATE => {
                    evaluate_left = command.argument;
                    evaluated = 0;
                    evaluation_seeds = command.first_seed;
                    // `himaq control evaluate` asks for confirmation (a nonce);
                    // the learner's rounds do not.
                    manual_evaluation = command.nonce != 0;
                }
                _ => tracing::warn!("unknown control command {}", command.command),
            }
            if command.nonce != 0 {
                vitals
                    .applied_control
                    .store(command.nonce, Ordering::Relaxed);
            }
        }
        vitals.record(&actor);
        if !launcher.parent_alive() {
            tracing::warn!(actor = args.actor_id, "the launcher is gone: stopping");
            break;
        }
        if paused || stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        // Newer weights are swapped in between macro steps, never waited for;
        // an evaluation keeps the weights it started with.
        if evaluate_left == 0 || evaluated == 0 {
            if let Some(new) = weights.try_latest()? {
                match actor.policy.load_flat(&new.params) {
                    Ok(()) => actor.policy_version = new.version,
                    Err(err) => tracing::error!("ignoring weights v{}: {err}", new.version),
                }
            }
        }
        if evaluate_left > 0 {
            // Episode i of a round goes to actor i mod actors and resets with
            // the round's first seed + i.
            let index = evaluated * actors + u64::from(args.actor_id);
            let seed = evaluation_seeds.wrapping_add(index);
            let episode = actor.evaluate(&mut evaluation_env, seed)?;
            let mut summary = episode.summary(args.actor_id, index, actor.policy_version);
            if manual_evaluation {
                summary.evaluation = EpisodeSummary::MANUAL_EVALUATION;
            }
            episodes.send(summary)?;
            evaluated += 1;
            evaluate_left -= 1;
            continue;
        }
        if actor.policy_version == 0 && !act_before_weights {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        let step = actor.step(actor.policy_version == 0, false)?;
        // A full learner makes this wait: that is backpressure, not a hang.
        vitals.waiting_on_learner.store(true, Ordering::Relaxed);
        let sent = transitions.send(&step.transition);
        vitals.waiting_on_learner.store(false, Ordering::Relaxed);
        if stop.load(Ordering::Relaxed) {
            break; // a transition cut off by the stop is not data of the run
        }
        sent?;
        if let Some(summary) = step.summary {
            episodes.send(summary)?;
        }
    }
    // What this actor cost: env steps per CPU second is the physics rate under
    // the policy's own actions (contacts make it slower than random actions).
    let (cpu_s, wall_s) = (
        himaq_common::cpu::process_cpu_seconds(),
        started.elapsed().as_secs_f64(),
    );
    tracing::info!(
        actor = args.actor_id,
        macro_steps = actor.macro_steps,
        env_steps = actor.env_steps,
        cpu_s = format!("{cpu_s:.1}"),
        wall_s = format!("{wall_s:.1}"),
        env_steps_per_cpu_s = format!("{:.0}", actor.env_steps as f64 / cpu_s),
        "actor stopping"
    );
    vitals.stopping.store(true, Ordering::Relaxed);
    let _ = heartbeat.join();
    Ok(())
}

/// What the heartbeat thread reports, written by the acting loop.
#[derive(Default)]
struct Vitals {
    macro_steps: AtomicU64,
    env_steps: AtomicU64,
    episodes: AtomicU64,
    policy_version: AtomicU64,
    /// When the acting loop last went round (ms since the Unix epoch).
    last_progress_ms: AtomicU64,
    waiting_on_learner: AtomicBool,
    stopping: AtomicBool,
    /// The last applied control command's nonce, for the heartbeats that
    /// confirm commands.
    applied_control: AtomicU64,
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

impl Vitals {
    fn record(&self, actor: &MacroActor) {
        self.macro_steps.store(actor.macro_steps, Ordering::Relaxed);
        self.env_steps.store(actor.env_steps, Ordering::Relaxed);
        self.episodes.store(actor.episodes, Ordering::Relaxed);
        self.policy_version
            .store(actor.policy_version, Ordering::Relaxed);
        self.last_progress_ms.store(now_ms(), Ordering::Relaxed);
    }
}

/// Heartbeats come from their own thread (with its own node: iceoryx2 ports stay
/// on one thread), so an actor waiting on a busy learner stays alive; a loop that
/// makes no progress while not waiting goes silent and gets restarted.
fn spawn_heartbeat(
    args: &Args,
    cfg: &TrainConfig,
    shape: RunShape,
    vitals: Arc<Vitals>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let (actor_id, run_id) = (args.actor_id, args.run_id.clone());
    let every = Duration::from_millis(cfg.runtime.heartbeat_ms);
    let stuck_after_ms = cfg.runtime.heartbeat_timeout_ms;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let ports = transport::node(&format!("actor-{actor_id}-health")).and_then(|node| {
            transport::HeartbeatSender::new(&node, &run_id, &shape).map(|sender| (node, sender))
        });
        let (_node, health) = match ports {
            Ok(ports) => {
                let _ = ready_tx.send(Ok(()));
                ports
            }
            Err(err) => {
                let _ = ready_tx.send(Err(err));
                return;
            }
        };
        while !vitals.stopping.load(Ordering::Relaxed) {
            let progressing = now_ms()
                .saturating_sub(vitals.last_progress_ms.load(Ordering::Relaxed))
                < stuck_after_ms;
            if progressing || vitals.waiting_on_learner.load(Ordering::Relaxed) {
                let beat = Heartbeat {
                    actor_id,
                    pid: std::process::id(),
                    macro_steps: vitals.macro_steps.load(Ordering::Relaxed),
                    env_steps: vitals.env_steps.load(Ordering::Relaxed),
                    episodes: vitals.episodes.load(Ordering::Relaxed),
                    policy_version: vitals.policy_version.load(Ordering::Relaxed),
                    sent_at: now_ms() as f64 / 1e3,
                    applied_control: vitals.applied_control.load(Ordering::Relaxed),
                };
                if let Err(err) = health.send(beat) {
                    tracing::warn!("heartbeat not sent: {err}");
                }
            }
            std::thread::sleep(every);
        }
    });
    ready_rx.recv()??;
    Ok(handle)
}
