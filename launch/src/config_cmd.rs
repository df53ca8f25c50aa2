//! `himaq config show`.

use std::process::ExitCode;

use himaq_common::config::{self, PretrainConfig, RunKind, TrainConfig};

use crate::cli::{ConfigCommand, RunKindArg};

pub fn run(command: &ConfigCommand) -> anyhow::Result<ExitCode> {
    match command {
        ConfigCommand::Show(args) => {
            let text = match args.kind {
                RunKindArg::Pretrain => show::<PretrainConfig>(&args.config)?,
                RunKindArg::Train => show::<TrainConfig>(&args.config)?,
            };
            print!("{text}");
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn show<C: RunKind>(args: &crate::cli::ConfigArgs) -> anyhow::Result<String> {
    let resolved: C = config::resolve(args.config.as_deref(), &args.set)?;
    Ok(format!(
        "# himaq {} configuration (resolved)\n{}",
        C::NAME,
        config::to_toml(&resolved)
    ))
}
