//! `himaq control RUN pause|resume|stop|evaluate`: commands to a live run's actors.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use himaq_common::config::{self, TrainConfig};
use himaq_common::messages::Control;
use himaq_common::transport;

use crate::cli::{ControlArgs, ControlVerb};
use crate::supervisor::{run_shape, RUNTIME_FILE};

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
    let shape = run_shape(&cfg)?;
    let node = transport::node("control")?;
    let sender = transport::ControlSender::new(&node, run_id, &shape)?;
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
    };
    let delivered = sender.send_when_connected(message, Duration::from_millis(500))?;
    println!(
        "{:?} sent to {delivered} subscriber(s) of run {run_id}",
        args.command
    );
    Ok(if delivered > 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
