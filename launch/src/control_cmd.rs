//! `himaq control RUN pause|resume|stop|evaluate`: commands to a live run's actors.

use std::collections::BTreeSet;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use himaq_common::config::{self, TrainConfig};
use himaq_common::messages::Control;
use himaq_common::transport;

use crate::cli::{ControlArgs, ControlVerb};
use crate::supervisor::RUNTIME_FILE;

pub fn run(args: &ControlArgs) -> anyhow::Result<ExitCode> {
    let runtime_file = args.run.join(RUNTIME_FILE);
    let runtime: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&runtime_file).with_context(|| {
            format!(
                "{} is not a live run ({} missing)",
                args.run.display(),
                runtime_file.display()
            )
        })?)?;
    let run_id = runtime["run_id"]
        .as_str()
        .context("runtime.json has no run_id")?;
    let cfg: TrainConfig = config::resolve(Some(&args.run.join("config.toml")), &[])?;
    let shape = transport::RunShape::for_run(&cfg)?;
    let node = transport::node("control")?;
    let sender = transport::ControlSender::new(&node, run_id, &shape)?;
    let health = transport::HeartbeatReceiver::new(&node, run_id, &shape)?;
    let command = match args.command {
        ControlVerb::Pause => Control::PAUSE,
        ControlVerb::Resume => Control::RESUME,
        ControlVerb::Stop => Control::STOP,
        ControlVerb::Evaluate => Control::EVALUATE,
    };
    let message = Control {
        command,
        target: args.actor.unwrap_or(Control::ALL_ACTORS),
        argument: args.episodes,
        first_seed: himaq_common::seeds::EvaluationPurpose::Manual.first_seed(cfg.run.seed),
        nonce: nonce(),
    };
    let delivered = sender.send_when_connected(message, Duration::from_millis(500))?;
    // A sample whose publisher has gone is not delivered, so this process (the
    // publisher) waits until every actor it was meant for confirms it in a
    // heartbeat. An actor confirms between macro steps, or after the evaluation
    // episode it is in.
    let expected: BTreeSet<u32> = match args.actor {
        Some(actor) => [actor].into(),
        None => (0..cfg.runtime.actors as u32).collect(),
    };
    let mut confirmed = BTreeSet::new();
    let started = Instant::now();
    while confirmed != expected && started.elapsed() < CONFIRM_TIMEOUT {
        while let Some(beat) = health.try_recv()? {
            if beat.applied_control == message.nonce {
                confirmed.insert(beat.actor_id);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!(
        "{:?} sent to {delivered} subscriber(s) of run {run_id}, applied by {} of {} actor(s)",
        args.command,
        confirmed.len(),
        expected.len()
    );
    if confirmed != expected {
        let missing: Vec<String> = expected
            .difference(&confirmed)
            .map(|a| a.to_string())
            .collect();
        eprintln!(
            "actor(s) {} did not confirm within {} s (not running, or busy in a long evaluation episode)",
            missing.join(", "),
            CONFIRM_TIMEOUT.as_secs()
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// How long the command waits for every actor's confirmation.
const CONFIRM_TIMEOUT: Duration = Duration::from_secs(20);

/// A command's id, unique enough between the commands of one run: the clock in
/// nanoseconds mixed with the process id, never 0.
fn nonce() -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1);
    (nanos ^ (u64::from(std::process::id()) << 40)).max(1)
}
