//! `himaq`: the one command users run. See `himaq --help`.

mod actors_cmd;
mod bc_train;
mod bench_cmd;
mod bench_remote;
mod bench_soak;
mod bench_transport;
mod cli;
mod config_cmd;
mod control_cmd;
mod demos_cmd;
mod doctor;
mod eval_cmd;
mod plots_cmd;
mod pretrain_cmd;
mod provenance;
mod render_cmd;
mod report_cmd;
mod study_cmd;
mod supervisor;
mod train_cmd;
mod video;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cli::Cli::parse();
    himaq_common::logging::init(&cli.log_section());
    let outcome = match cli.command {
        cli::Command::Doctor(args) => doctor::run(&args),
        cli::Command::Config(args) => config_cmd::run(&args),
        cli::Command::Demos(args) => demos_cmd::run(&args),
        cli::Command::Bench(args) => bench_cmd::run(&args),
        cli::Command::Pretrain(args) => pretrain_cmd::run(&args),
        cli::Command::Train(args) => train_cmd::run(&args),
        cli::Command::Actors(args) => actors_cmd::run(&args),
        cli::Command::Control(args) => control_cmd::run(&args),
        cli::Command::Eval(args) => eval_cmd::run(&args),
        cli::Command::Render(args) => render_cmd::run(&args),
        cli::Command::Study(command) => study_cmd::run(&command),
        cli::Command::Report(args) => report_cmd::run(&args),
        cli::Command::Plots(args) => plots_cmd::run(&args),
    };
    match outcome {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {}", himaq_common::logging::error_chain(err.chain()));
            std::process::ExitCode::FAILURE
        }
    }
}
