//! `himaq bench ...`: each benchmark measures its variants side by side in one run
//! and prints the ratios (no timing lives in the tests: the machines are shared).

use std::process::ExitCode;

use himaq_actor::{assets, bench};

use crate::cli::{BenchCommand, BenchEnvArgs};

pub fn run(command: &BenchCommand) -> anyhow::Result<ExitCode> {
    match command {
        BenchCommand::Env(args) => env(args),
    }
}

fn env(args: &BenchEnvArgs) -> anyhow::Result<ExitCode> {
    let assets_dir = assets::locate(None)?;
    bench::pin_to_core(args.core);
    if !args.json {
        println!(
            "env steps/s on core {}, {} steps per run, best of {} (Rust); frame_skip 5",
            args.core, args.steps, args.repeats
        );
        println!(
            "{:<9} {:>10} {:>10} {:>10} {:>12} {:>11}",
            "task", "raw", "env", "python", "env/raw", "env/python"
        );
    }
    let mut rows = Vec::new();
    for &task in &args.tasks {
        let row = bench::run(task, &assets_dir, args.steps, args.repeats, !args.no_python)?;
        if !args.json {
            let python = row
                .python_steps_per_s
                .map_or("-".into(), |p| format!("{p:.0}"));
            let vs_python = row
                .python_steps_per_s
                .map_or("-".into(), |p| format!("{:.2}x", row.env_steps_per_s / p));
            println!(
                "{:<9} {:>10.0} {:>10.0} {:>10} {:>11.3}x {:>11}   (env overhead {:+.1}%)",
                task.name(),
                row.raw_steps_per_s,
                row.env_steps_per_s,
                python,
                row.env_steps_per_s / row.raw_steps_per_s,
                vs_python,
                100.0 * row.env_overhead()
            );
        }
        rows.push(row);
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "benchmark": "env", "steps": args.steps, "rows": rows })
        );
    }
    Ok(ExitCode::SUCCESS)
}
