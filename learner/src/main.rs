//! `himaq-learner`: the learner process, started by `himaq train`.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;
use himaq_common::codebook::CodebookMeta;
use himaq_common::config::TrainConfig;
use himaq_common::policy::PolicyNet;
use himaq_common::transport::RunShape;
use himaq_common::{config, logging};
use himaq_learner::runtime;
use himaq_learner::update::BehaviourUpdate;

#[derive(Debug, Parser)]
#[command(
    name = "himaq-learner",
    about = "The HiMAQ learner process (started by `himaq train`)"
)]
struct Args {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    run_id: String,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let cfg: TrainConfig = config::resolve(Some(&args.run_dir.join("config.toml")), &[])?;
    logging::init(&cfg.log);
    // libtorch's default (one thread per core) oversubscribes the cores the actors
    // use: measured 292 vs 479 updates/s with 2 actors on 2 cores. Unless
    // configured, the learner takes the cores the actors leave, at least one.
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let threads = match cfg.run.torch_threads {
        0 => cores.saturating_sub(cfg.runtime.actors).max(1),
        n => n,
    };
    himaq_common::torch_runtime::set_threads(threads);
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    let pretrained = cfg
        .train
        .pretrained
        .clone()
        .ok_or_else(|| anyhow::anyhow!("config.toml has no train.pretrained"))?;
    let meta: CodebookMeta = serde_json::from_str(&std::fs::read_to_string(
        pretrained.join("checkpoints/codebook.json"),
    )?)?;
    let task = cfg.run.task;
    let device = himaq_common::torch_runtime::select_device(cfg.run.device)?;
    let policy = PolicyNet::new(
        task.obs_dim(),
        meta.shape().policy_codes(),
        cfg.train.hidden_dim,
        device,
    );
    let shape = RunShape {
        actors: cfg.runtime.actors,
        obs_dim: task.obs_dim(),
        horizon: meta.horizon,
        act_dim: task.act_dim(),
        policy_params: policy.param_count(),
    };
    let update = BehaviourUpdate::new(policy, cfg.train.learning_rate, cfg.train.batch_size);
    let counters = runtime::run(&cfg, &args.run_dir, &args.run_id, shape, update, &stop)?;
    tracing::info!(
        "learner done: {} macro decisions, {} updates, {} episodes, {} dropped, {} corrupt, {} out of order",
        counters.macro_decisions,
        counters.updates,
        counters.episodes,
        counters.dropped_episodes,
        counters.corrupt_transitions,
        counters.order_violations
    );
    Ok(())
}
