//! `himaq-learner`: the learner process, started by `himaq train`.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use himaq_common::codebook::MacroVqVae;
use himaq_common::config::{Algorithm, PrimitiveAgent, TrainConfig};
use himaq_common::policy::{PolicyHead, PolicyNet};
use himaq_common::transport::RunShape;
use himaq_common::{config, demos, logging};
use himaq_learner::algos::{
    self, continuous_iql, continuous_iql::ContinuousIql, continuous_sac::ContinuousSac,
    discrete_sac::DiscreteSac, iql::Iql,
};
use himaq_learner::replay::Replay;
use himaq_learner::{human_data, pretrain, runtime};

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
    /// Continue from the run's checkpoint.
    #[arg(long)]
    resume: bool,
}

fn main() -> std::process::ExitCode {
    let result = run(&Args::parse()).map(|()| std::process::ExitCode::SUCCESS);
    logging::exit_status("learner", result)
}

fn run(args: &Args) -> anyhow::Result<()> {
    let cfg: TrainConfig = config::resolve(Some(&args.run_dir.join("config.toml")), &[])?;
    logging::init(&cfg.log);
    // Before any thread that computes starts, so that they all inherit it.
    himaq_common::torch_runtime::apply_flush_denormals(cfg.run.flush_denormals);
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
    himaq_common::torch_runtime::keep_freed_memory();
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    let device = himaq_common::torch_runtime::select_device(cfg.run.device)?;
    if cfg.train.algo == Algorithm::Bc {
        anyhow::bail!(
            "train.algo = \"bc\" trains within `himaq train` itself, not in a learner process"
        );
    }
    let (human, mut algo) = match cfg.primitive_agent() {
        Some(PrimitiveAgent::Sac(primitive)) => primitive_sac_agent(&cfg, primitive, device)?,
        Some(PrimitiveAgent::Iql(primitive)) => primitive_iql_agent(&cfg, primitive, device)?,
        None => agent_over_codes(&cfg, device)?,
    };
    let shape = RunShape::for_run(&cfg)?;
    let inputs = runtime::LearnerInputs {
        cfg: &cfg,
        run_dir: &args.run_dir,
        run_id: &args.run_id,
        shape,
        human: &human,
        resume: args.resume,
    };
    let counters = runtime::run(inputs, algo.as_mut(), &stop)?;
    tracing::info!(
        "learner done: {:.1} CPU seconds; {} macro decisions, {} updates, {} episodes, {} dropped, {} corrupt, {} out of order",
        himaq_common::cpu::process_cpu_seconds(),
        counters.macro_decisions,
        counters.updates,
        counters.episodes,
        counters.dropped_episodes,
        counters.corrupt_transitions,
        counters.order_violations
    );
    Ok(())
}

/// The learner's algorithm over the codebooks' codes, and its human data.
fn agent_over_codes(
    cfg: &TrainConfig,
    device: tch::Device,
) -> anyhow::Result<(Replay, Box<dyn algos::Algorithm>)> {
    let codebook = MacroVqVae::load_for_training(cfg, device)?;
    let task = cfg.run.task;
    // The networks' initial weights follow the run seed (a resumed run loads them).
    tch::manual_seed(cfg.run.seed as i64);
    let policy = PolicyNet::new(
        task.obs_dim(),
        codebook.shape.policy_codes(),
        cfg.train.hidden_dim,
        device,
    );
    himaq_common::nets::initialise(&policy.vs, cfg.run.init);
    let human = match cfg.train.algo {
        Algorithm::Sac => Replay::new(1, task.obs_dim()),
        _ => human_transitions(cfg, &codebook)?,
    };
    let algo: Box<dyn algos::Algorithm> = match cfg.train.algo {
        Algorithm::Rlpd | Algorithm::Sac => {
            let human_fraction = if cfg.train.algo == Algorithm::Rlpd {
                cfg.rlpd.human_fraction
            } else {
                0.0
            };
            Box::new(
                DiscreteSac::new(
                    &cfg.sac,
                    human_fraction,
                    cfg.train.gamma,
                    policy,
                    cfg.run.init,
                    device,
                )
                .with_parallel(cfg.run.parallel_update),
            )
        }
        Algorithm::Iql => Box::new(
            Iql::new(&cfg.iql, cfg.train.gamma, policy, cfg.run.init, device)
                .with_parallel(cfg.run.parallel_update),
        ),
        Algorithm::Bc => unreachable!("refused before"),
    };
    Ok((human, algo))
}

/// RLPD or SAC over primitive actions (no codebook), and RLPD's human data: the
/// train split's one-step transitions.
fn primitive_sac_agent(
    cfg: &TrainConfig,
    primitive: &config::ContinuousSacConfig,
    device: tch::Device,
) -> anyhow::Result<(Replay, Box<dyn algos::Algorithm>)> {
    let task = cfg.run.task;
    let policy = primitive_policy(cfg, device);
    let (human, human_fraction) = if cfg.train.algo == Algorithm::Rlpd {
        let split = train_split(cfg)?;
        let human = human_data::primitive_transitions(
            &split.demos,
            &split.train,
            (task.obs_dim(), task.act_dim()),
            Some(human_data::TANH_ACTION_LIMIT),
        )?;
        log_primitive_transitions(&human, &split);
        (human, cfg.rlpd.human_fraction)
    } else {
        (Replay::with_actions(1, task.obs_dim(), task.act_dim()), 0.0)
    };
    let algo = ContinuousSac::new(
        primitive,
        human_fraction,
        cfg.train.gamma,
        policy,
        cfg.run.init,
        device,
    );
    Ok((human, Box::new(algo)))
}

/// IQL over primitive actions, and its offline data: the train split's one-step
/// transitions, actions as recorded; its networks read states normalised by
/// the train split's observation moments.
fn primitive_iql_agent(
    cfg: &TrainConfig,
    primitive: &config::ContinuousIqlConfig,
    device: tch::Device,
) -> anyhow::Result<(Replay, Box<dyn algos::Algorithm>)> {
    let task = cfg.run.task;
    let mut policy = primitive_policy(cfg, device);
    let split = train_split(cfg)?;
    let human = human_data::primitive_transitions(
        &split.demos,
        &split.train,
        (task.obs_dim(), task.act_dim()),
        None,
    )?;
    log_primitive_transitions(&human, &split);
    let (shift, scale) =
        continuous_iql::state_moments(&human.states, task.obs_dim(), primitive.normalize_states);
    policy.set_input_moments(&shift, &scale);
    let algo = ContinuousIql::new(primitive, cfg.train.gamma, policy, cfg.run.init, device);
    Ok((human, Box::new(algo)))
}

/// The algorithm's policy over primitive actions, its initial weights from the
/// run seed (a resumed run loads them).
fn primitive_policy(cfg: &TrainConfig, device: tch::Device) -> PolicyNet {
    let task = cfg.run.task;
    tch::manual_seed(cfg.run.seed as i64);
    let head = PolicyHead::primitive(cfg.train.algo, task.act_dim());
    let policy = PolicyNet::with_head(task.obs_dim(), head, cfg.train.hidden_dim, device);
    himaq_common::nets::initialise(&policy.vs, cfg.run.init);
    policy
}

fn log_primitive_transitions(human: &Replay, split: &TrainSplit) {
    tracing::info!(
        "{} {} one-step transitions from {} train demos of {}",
        human.len(),
        split.origin.label(),
        split.train.len(),
        split.source.path.display()
    );
}

/// The task's demos, who made them, and the pretraining run's train split.
struct TrainSplit {
    demos: Vec<demos::Demonstration>,
    train: Vec<usize>,
    source: demos::DemoSource,
    origin: demos::DemoOrigin,
}

fn train_split(cfg: &TrainConfig) -> anyhow::Result<TrainSplit> {
    let pretrained = himaq_common::codebook::pretrained_run(cfg)?;
    let source = demos::locate(cfg.run.task, cfg.data.demos.as_deref())?;
    let (demos, origin) = demos::load_one_origin(&source, cfg.run.task)?;
    let (train, _) = pretrain::read_split(pretrained, demos.len())
        .with_context(|| format!("the demos in {}", source.path.display()))?;
    Ok(TrainSplit {
        demos,
        train,
        source,
        origin,
    })
}

/// The train split of the pretraining run's demos, relabelled with policy codes.
fn human_transitions(cfg: &TrainConfig, codebook: &MacroVqVae) -> anyhow::Result<Replay> {
    let split = train_split(cfg)?;
    let semantics = match cfg.train.algo {
        Algorithm::Iql => cfg.iql.human_transitions,
        Algorithm::Rlpd | Algorithm::Sac | Algorithm::Bc => cfg.rlpd.human_transitions,
    };
    let human = human_data::relabel(
        codebook,
        &split.demos,
        &split.train,
        semantics,
        cfg.train.algo,
    )?;
    // Recorded expert rollouts fill the same replay half as people's demos;
    // the log says which the run learns from.
    tracing::info!(
        "{} {} macro transitions relabelled from {} train demos of {}",
        human.len(),
        split.origin.label(),
        split.train.len(),
        split.source.path.display()
    );
    Ok(human)
}
