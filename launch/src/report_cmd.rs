//! `himaq report RUN...`: the paper's table layout from evaluated runs. Runs are
//! grouped into agents (HiMAQ = two-level codebook, MAQ = one level; + the
//! algorithm); per agent and task the mean and seed std of the normalised
//! DTW_s, DTW_a, WD_s, WD_a and success (both rules); an Average row per agent over its tasks
//! with the pooled seed std sqrt(mean s_i^2), as the paper aggregates. Writes
//! `report.md`, `report.csv`, and SVG plots: learning curves with seed bands and
//! bars of each agent's scores.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use himaq_common::config::{self, PolicyOver, TrainConfig};
use himaq_common::metrics::likeness::pooled_std;
use himaq_common::plot::{BarChart, LinePlot, Series};
use serde_json::Value;

use crate::cli::ReportArgs;

/// (key in eval.json, CSV column, label in tables and plots): the normalised
/// scores, then success by D4RL's rule and by MAQ's final-step rule (the paper's
/// success column is MAQ's).
const METRICS: [(&str, &str, &str); 6] = [
    ("dtw_s", "DTW_s", "DTW_s"),
    ("dtw_a", "DTW_a", "DTW_a"),
    ("wd_s", "WD_s", "WD_s"),
    ("wd_a", "WD_a", "WD_a"),
    ("success_d4rl", "success", "success (D4RL)"),
    ("success_final", "success_final", "success (final)"),
];

struct Evaluated {
    dir: PathBuf,
    agent: String,
    task: String,
    eval: Value,
}

fn agent_name(cfg: &TrainConfig) -> String {
    let base = if cfg.codebook.levels == 2 {
        "HiMAQ"
    } else {
        "MAQ"
    };
    let algo = cfg.train.algo.name().to_uppercase();
    let ablation = if cfg.train.policy_over == PolicyOver::Action && cfg.codebook.levels == 2 {
        " (policy over A)"
    } else {
        ""
    };
    format!("{base}+{algo}{ablation}")
}

/// Normalised score (or success) of one evaluation.
fn value(eval: &Value, key: &str) -> f64 {
    eval[key]["normalized"]
        .as_f64()
        .or_else(|| eval[key].as_f64())
        .unwrap_or(f64::NAN)
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = if values.len() > 1 {
        (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (mean, std)
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let mut runs = Vec::new();
    for dir in &args.runs {
        let cfg: TrainConfig = config::resolve(Some(&dir.join("config.toml")), &[])
            .with_context(|| format!("{} is not a training run", dir.display()))?;
        let eval_path = dir.join("eval/eval.json");
        let eval: Value =
            serde_json::from_str(&std::fs::read_to_string(&eval_path).with_context(|| {
                format!(
                    "{} has no evaluation: run `himaq eval {}` first",
                    dir.display(),
                    dir.display()
                )
            })?)?;
        runs.push(Evaluated {
            dir: dir.clone(),
            agent: agent_name(&cfg),
            task: cfg.run.task.name().to_string(),
            eval,
        });
    }
    let out = match &args.out {
        Some(out) => out.clone(),
        None => {
            PathBuf::from("reports").join(format!("report-{}", himaq_common::run_dir::timestamp()))
        }
    };
    std::fs::create_dir_all(out.join("plots"))?;

    // (agent, task) -> runs
    let mut groups: BTreeMap<(String, String), Vec<&Evaluated>> = BTreeMap::new();
    for r in &runs {
        groups
            .entry((r.agent.clone(), r.task.clone()))
            .or_default()
            .push(r);
    }
    let mut md = String::from("# HiMAQ report\n\nNormalised human-likeness scores (higher is better; 1 = the train-split humans, 0 = uniformly random actions) and success (D4RL's rule: the goal on more than 25 steps; MAQ's: at the final step): mean ± seed std.\n\n| agent | task | seeds |");
    for (_, _, label) in METRICS {
        md += &format!(" {label} |");
    }
    md += &format!("\n| --- | --- | --- |{}\n", " --- |".repeat(METRICS.len()));
    let mut csv = String::from("agent,task,seeds");
    for (_, column, _) in METRICS {
        csv += &format!(",{column},{column}_std");
    }
    csv += ",d4rl_score,raw_dtw_s,raw_dtw_a,raw_wd_s,raw_wd_a\n";
    let mut per_agent: BTreeMap<String, Vec<Vec<(f64, f64)>>> = BTreeMap::new();
    for ((agent, task), members) in &groups {
        let stats: Vec<(f64, f64)> = METRICS
            .iter()
            .map(|(key, _, _)| {
                mean_std(
                    &members
                        .iter()
                        .map(|r| value(&r.eval, key))
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        let extra = |f: &dyn Fn(&Value) -> f64| {
            mean_std(&members.iter().map(|r| f(&r.eval)).collect::<Vec<_>>()).0
        };
        md += &format!(
            "| {agent} | {task} | {} |{}\n",
            members.len(),
            md_cells(&stats, false)
        );
        csv += &format!("{agent},{task},{}{}", members.len(), csv_cells(&stats));
        csv += &format!(
            ",{},{},{},{},{}\n",
            extra(&|e| e["d4rl_score"].as_f64().unwrap_or(f64::NAN)),
            extra(&|e| e["dtw_s"]["raw"].as_f64().unwrap_or(f64::NAN)),
            extra(&|e| e["dtw_a"]["raw"].as_f64().unwrap_or(f64::NAN)),
            extra(&|e| e["wd_s"]["raw"].as_f64().unwrap_or(f64::NAN)),
            extra(&|e| e["wd_a"]["raw"].as_f64().unwrap_or(f64::NAN)),
        );
        per_agent.entry(agent.clone()).or_default().push(stats);
    }
    let mut averages: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (agent, tasks) in &per_agent {
        let avg: Vec<(f64, f64)> = (0..METRICS.len())
            .map(|k| {
                let means: Vec<f64> = tasks.iter().map(|t| t[k].0).collect();
                let stds: Vec<f64> = tasks.iter().map(|t| t[k].1).collect();
                (
                    means.iter().sum::<f64>() / means.len() as f64,
                    pooled_std(&stds),
                )
            })
            .collect();
        md += &format!(
            "| **{agent}** | **Average** ({} tasks) | |{}\n",
            tasks.len(),
            md_cells(&avg, true)
        );
        csv += &format!("{agent},Average,{}{},,,,,\n", tasks.len(), csv_cells(&avg));
        averages.push((agent.clone(), avg));
    }
    md += "\nRaw distances, success by the final-step rule and the D4RL score per run:\n\n| run | agent | task | seed | DTW_s | DTW_a | WD_s | WD_a | success (final) | D4RL score |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
    for r in &runs {
        let e = &r.eval;
        let raw = |k: &str| e[k]["raw"].as_f64().unwrap_or(f64::NAN);
        md += &format!(
            "| {} | {} | {} | {} | {:.1} | {:.1} | {:.2} | {:.2} | {:.2} | {:.1} |\n",
            r.dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            r.agent,
            r.task,
            e["seed"],
            raw("dtw_s"),
            raw("dtw_a"),
            raw("wd_s"),
            raw("wd_a"),
            e["success_final"].as_f64().unwrap_or(f64::NAN),
            e["d4rl_score"].as_f64().unwrap_or(f64::NAN)
        );
    }
    std::fs::write(out.join("report.md"), &md)?;
    std::fs::write(out.join("report.csv"), &csv)?;
    let bars = BarChart {
        title: "Human-likeness and success per agent (average over tasks)".into(),
        y_label: "normalised score".into(),
        categories: METRICS
            .iter()
            .map(|(_, _, label)| label.to_string())
            .collect(),
        series: averages,
    };
    std::fs::write(out.join("plots/scores.svg"), bars.to_svg())?;
    for (key, title, file) in [
        ("return", "Training episode return", "return.svg"),
        (
            "success_d4rl",
            "Training success (D4RL rule)",
            "success.svg",
        ),
    ] {
        let plot = LinePlot {
            title: format!("{title}: mean ± std over seeds"),
            x_label: "macro decisions".into(),
            y_label: key.into(),
            series: groups
                .iter()
                .map(|((agent, task), members)| seed_band(&format!("{agent} {task}"), members, key))
                .collect(),
            log_y: false,
        };
        std::fs::write(out.join("plots").join(file), plot.to_svg())?;
    }
    print!("{md}");
    eprintln!("report written to {}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// `mean ± std` table cells (means in bold for the Average rows).
fn md_cells(stats: &[(f64, f64)], bold: bool) -> String {
    let b = if bold { "**" } else { "" };
    stats
        .iter()
        .map(|(m, s)| format!(" {b}{m:.2}{b} ± {s:.2} |"))
        .collect()
}

/// `,mean,std` CSV cells.
fn csv_cells(stats: &[(f64, f64)]) -> String {
    stats.iter().map(|(m, s)| format!(",{m},{s}")).collect()
}

/// Mean and mean +- std of `key` over the runs, on a common grid of macro
/// decisions (each run's curve interpolated linearly, up to the shortest run).
fn seed_band(name: &str, members: &[&Evaluated], key: &str) -> Series {
    let curves: Vec<Vec<(f64, f64)>> = members
        .iter()
        .filter_map(|r| read_curve(&r.dir, key).ok())
        .filter(|c| c.len() >= 2)
        .collect();
    let Some(end) = curves
        .iter()
        .map(|c| c.last().map_or(0.0, |p| p.0))
        .reduce(f64::min)
    else {
        return Series {
            name: name.into(),
            ..Default::default()
        };
    };
    let start = curves
        .iter()
        .map(|c| c[0].0)
        .fold(f64::NEG_INFINITY, f64::max);
    let grid: Vec<f64> = (0..=60)
        .map(|i| start + (end - start) * i as f64 / 60.0)
        .collect();
    let mut points = Vec::new();
    let mut band = Vec::new();
    for &x in &grid {
        let ys: Vec<f64> = curves.iter().map(|c| interpolate(c, x)).collect();
        let (m, s) = mean_std(&ys);
        points.push((x, m));
        band.push((x, m - s, m + s));
    }
    Series {
        name: name.into(),
        points,
        band,
    }
}

fn read_curve(dir: &Path, key: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    let records = himaq_learner::curves::read_metrics(dir)?;
    Ok(himaq_learner::curves::series(&records, key))
}

fn interpolate(curve: &[(f64, f64)], x: f64) -> f64 {
    match curve.iter().position(|p| p.0 >= x) {
        Some(0) => curve[0].1,
        Some(i) => {
            let ((x0, y0), (x1, y1)) = (curve[i - 1], curve[i]);
            if x1 == x0 {
                y1
            } else {
                y0 + (y1 - y0) * (x - x0) / (x1 - x0)
            }
        }
        None => curve[curve.len() - 1].1,
    }
}
