//! `himaq demos inspect`, `himaq demos replay` and `himaq demos record`.

use std::process::ExitCode;

use anyhow::Context;
use himaq_actor::{assets, env::AdroitEnv, resimulate};
use himaq_common::demos::{self, Demonstration};
use serde_json::json;

use crate::cli::{DemosArgs, DemosCommand, RecordArgs, ReplayArgs};

pub fn run(command: &DemosCommand) -> anyhow::Result<ExitCode> {
    match command {
        DemosCommand::Inspect(args) => inspect(args),
        DemosCommand::Replay(args) => replay_all(args),
        DemosCommand::Record(args) => record(args),
    }
}

fn load(args: &DemosArgs) -> anyhow::Result<(demos::DemoSource, Vec<Demonstration>)> {
    let source = demos::locate(args.task, args.demos.as_deref())?;
    let loaded = demos::load(&source, args.task)?;
    Ok((source, loaded))
}

/// (min, max) over a slice, and the fraction of entries outside [-1, 1].
fn range(values: impl Iterator<Item = f64>) -> (f64, f64, f64) {
    let (mut lo, mut hi, mut outside, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0usize, 0usize);
    for v in values {
        lo = lo.min(v);
        hi = hi.max(v);
        outside += usize::from(v.abs() > 1.0);
        n += 1;
    }
    (lo, hi, outside as f64 / n.max(1) as f64)
}

fn inspect(args: &DemosArgs) -> anyhow::Result<ExitCode> {
    let (source, demos) = load(args)?;
    let lengths: Vec<usize> = demos.iter().map(Demonstration::len).collect();
    let total: usize = lengths.iter().sum();
    let obs = range(
        demos
            .iter()
            .flat_map(|d| d.observations.data.iter().copied()),
    );
    let act = range(demos.iter().flat_map(|d| d.actions.data.iter().copied()));
    let rew = range(
        demos
            .iter()
            .flat_map(|d| d.rewards.iter().flatten().copied()),
    );
    let init_keys: Vec<String> = demos[0]
        .init_state
        .iter()
        .flat_map(|s| s.keys().cloned())
        .collect();
    let (min_len, max_len) = (
        *lengths.iter().min().unwrap(),
        *lengths.iter().max().unwrap(),
    );
    let origin = match demos::DemoOrigin::of_set(&demos) {
        Ok(demos::DemoOrigin::ExpertPolicy { policy }) => format!("expert (DAPG policy): {policy}"),
        Ok(demos::DemoOrigin::Human) => "human".to_string(),
        Err(mixed) => mixed,
    };
    if args.json {
        let report = json!({
            "task": args.task.name(), "path": source.path, "format": source.format.to_string(),
            "episodes": demos.len(), "steps": total, "lengths": lengths,
            "length_min": min_len, "length_max": max_len, "length_mean": total as f64 / demos.len() as f64,
            "obs_dim": args.task.obs_dim(), "act_dim": args.task.act_dim(),
            "observations": { "min": obs.0, "max": obs.1 },
            "actions": { "min": act.0, "max": act.1, "fraction_outside_unit": act.2 },
            "rewards": if demos[0].rewards.is_some() { json!({ "min": rew.0, "max": rew.1 }) } else { json!(null) },
            "init_state_fields": init_keys,
            "origin": origin,
        });
        println!("{report}");
    } else {
        println!(
            "{} ({}), task {}",
            source.path.display(),
            source.format,
            args.task
        );
        println!("demonstrations: {origin}");
        println!(
            "{} episodes, {total} steps; length {min_len}..{max_len} (mean {:.1})",
            demos.len(),
            total as f64 / demos.len() as f64
        );
        println!(
            "observations {} dims, range [{:.3}, {:.3}]",
            args.task.obs_dim(),
            obs.0,
            obs.1
        );
        println!(
            "actions {} dims, range [{:.3}, {:.3}], {:.1}% of entries outside [-1, 1] (the env clips them)",
            args.task.act_dim(),
            act.0,
            act.1,
            100.0 * act.2
        );
        if demos[0].rewards.is_some() {
            println!("rewards range [{:.3}, {:.3}]", rew.0, rew.1);
        }
        println!(
            "init_state_dict: {}",
            if init_keys.is_empty() {
                "none".to_string()
            } else {
                init_keys.join(", ")
            }
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn yes_no(flag: Option<bool>) -> &'static str {
    match flag {
        Some(true) => "yes",
        Some(false) => "no",
        None => "-",
    }
}

fn replay_all(args: &ReplayArgs) -> anyhow::Result<ExitCode> {
    let task = args.demos.task;
    let (source, demos) = load(&args.demos)?;
    let assets_dir = assets::locate(args.assets.as_deref())?;
    let mut env = AdroitEnv::new(task, &assets_dir)?;
    let mut reports = Vec::new();
    let mut resimulated = Vec::new();
    for (episode, demo) in demos.iter().enumerate() {
        let (report, demo) = resimulate::resimulate(&mut env, episode, demo)?;
        if !args.demos.json {
            println!(
                "demo {episode:>3}: {} steps, return {:9.2}, goal on {:3} steps, success d4rl {:3}, final {:3}; recorded obs: goal on {} steps; max obs gap {:.3}{}",
                report.length,
                report.return_,
                report.goal_steps,
                yes_no(Some(report.success_d4rl)),
                yes_no(Some(report.success_final)),
                report.recorded_goal_steps.map_or("-".to_string(), |n| n.to_string()),
                report.max_obs_gap,
                report.unstable.as_ref().map_or(String::new(), |why| format!("; stopped: {why}")),
            );
        }
        reports.push(report);
        resimulated.push(demo);
    }
    let n = reports.len();
    let count = |f: &dyn Fn(&resimulate::ResimulationReport) -> bool| {
        reports.iter().filter(|r| f(r)).count()
    };
    let (d4rl, last) = (count(&|r| r.success_d4rl), count(&|r| r.success_final));
    let recorded = reports[0].recorded_success_d4rl.is_some().then(|| {
        (
            count(&|r| r.recorded_success_d4rl == Some(true)),
            count(&|r| r.recorded_success_final == Some(true)),
        )
    });
    if let Some(out) = &args.write {
        demos::write_hand_dapg(out, &resimulated)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    if args.demos.json {
        let report = json!({
            "task": task.name(), "path": source.path, "demos": reports, "total": n,
            "succeed_d4rl": d4rl, "succeed_final": last,
            "recorded_succeed_d4rl": recorded.map(|r| r.0), "recorded_succeed_final": recorded.map(|r| r.1),
            "written": args.write,
        });
        println!("{report}");
    } else {
        if let Some((rd, rf)) = recorded {
            println!("recorded observations: {rd}/{n} (D4RL rule), {rf}/{n} (final step)");
        }
        if let Some(out) = &args.write {
            println!("wrote {n} re-simulated demos to {}", out.display());
        }
        println!("{d4rl}/{n} succeed (D4RL rule), {last}/{n} (final step)");
    }
    Ok(ExitCode::SUCCESS)
}

fn record(args: &RecordArgs) -> anyhow::Result<ExitCode> {
    use himaq_actor::record::{self, RecordOptions};
    use himaq_common::expert_policy::{self, ExpertPolicy};
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise must be a finite standard deviation >= 0, got {}",
        args.noise
    );
    let task = args.task;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| demos::default_dir().join(format!("{task}-v0_demos.pickle")));
    anyhow::ensure!(
        args.force || !out.exists(),
        "{} exists (it may hold human demonstrations); pass --force to replace it, or --out elsewhere",
        out.display()
    );
    let policy_path = expert_policy::locate(task, args.policy.as_deref())?;
    let policy = ExpertPolicy::load(&policy_path, task)?;
    let bytes = std::fs::read(&policy_path)?;
    let label = format!(
        "DAPG expert policy {} (sha256 {})",
        policy_path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy(),
        himaq_common::digest::sha256_hex(&bytes)
    );
    let assets_dir = assets::locate(args.assets.as_deref())?;
    let mut env = AdroitEnv::new(task, &assets_dir)?;
    let options = RecordOptions {
        episodes: args.episodes,
        seed: args.seed,
        noise_std: args.noise,
    };
    let (recorded, reports) = record::record(&mut env, &policy, &label, &options)?;
    anyhow::ensure!(
        !recorded.is_empty(),
        "every episode went unstable; nothing written"
    );
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    demos::write_hand_dapg(&out, &recorded)
        .with_context(|| format!("writing {}", out.display()))?;
    let n = reports.len();
    let d4rl = reports.iter().filter(|r| r.success_d4rl).count();
    let last = reports.iter().filter(|r| r.success_final).count();
    if args.json {
        let report = json!({
            "task": task.name(), "policy": policy_path, "policy_label": label,
            "noise_std": args.noise, "first_seed": args.seed, "episodes": reports,
            "total": n, "kept": recorded.len(), "succeed_d4rl": d4rl, "succeed_final": last,
            "written": out,
        });
        println!("{report}");
    } else {
        reports.iter().for_each(print_rollout);
        println!(
            "wrote {} expert (DAPG policy) demonstrations to {}",
            recorded.len(),
            out.display()
        );
        println!("{d4rl}/{n} succeed (D4RL rule), {last}/{n} (final step)");
    }
    Ok(ExitCode::SUCCESS)
}

fn print_rollout(r: &himaq_actor::record::RolloutReport) {
    println!(
        "episode {:>3} (seed {}): {} steps, return {:9.2}, goal on {:3} steps, success d4rl {:3}, final {:3}{}{}",
        r.episode,
        r.reset_seed,
        r.length,
        r.return_,
        r.goal_steps,
        yes_no(Some(r.success_d4rl)),
        yes_no(Some(r.success_final)),
        if r.terminated { "; terminated" } else { "" },
        r.unstable.as_ref().map_or(String::new(), |why| format!("; dropped: {why}")),
    );
}
