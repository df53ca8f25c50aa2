//! Learning-curve plots of one run, drawn from its `metrics.jsonl` into `plots/`.

use std::path::Path;

use himaq_common::plot::{LinePlot, Series};
use serde_json::Value;

/// (x, y) points of `key` against macro decisions, from the lines that have it.
pub fn series(records: &[Value], key: &str) -> Vec<(f64, f64)> {
    series_against(records, "macro_decisions", key)
}

/// (x, y) points of `key` against `x_key`, from the lines that have both.
pub fn series_against(records: &[Value], x_key: &str, key: &str) -> Vec<(f64, f64)> {
    records
        .iter()
        .filter_map(|r| Some((r.get(x_key)?.as_f64()?, r.get(key)?.as_f64()?)))
        .filter(|(_, y)| y.is_finite())
        .collect()
}

pub fn read_metrics(run_dir: &Path) -> std::io::Result<Vec<Value>> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl"))?;
    Ok(text
        .lines()
        .filter_map(|line| serde_json::from_str(line).ok())
        .collect())
}

/// Writes `plots/{return,success,losses,policy,values}.svg`: episodes against
/// macro decisions; losses, the policy's entropy and values against gradient
/// updates, which also count IQL's offline stage (no decisions yet).
pub fn write(run_dir: &Path) -> std::io::Result<()> {
    let records = read_metrics(run_dir)?;
    let dir = run_dir.join("plots");
    std::fs::create_dir_all(&dir)?;
    let named = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series(&records, key),
        ..Default::default()
    };
    let per_update = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series_against(&records, "updates", key),
        ..Default::default()
    };
    let negated = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series_against(&records, "updates", key)
            .into_iter()
            .map(|(x, y)| (x, -y))
            .collect(),
        ..Default::default()
    };
    let plots = [
        (
            "return.svg",
            LinePlot {
                title: "Episode return".into(),
                x_label: "macro decisions".into(),
                y_label: "return".into(),
                series: vec![
                    named("training", "return"),
                    named("evaluation", "eval_return"),
                ],
                log_y: false,
            },
        ),
        (
            "success.svg",
            LinePlot {
                title: "Success rate (D4RL rule)".into(),
                x_label: "macro decisions".into(),
                y_label: "success".into(),
                series: vec![
                    named("training", "success_d4rl"),
                    named("evaluation", "eval_success_d4rl"),
                ],
                log_y: false,
            },
        ),
        (
            "losses.svg",
            LinePlot {
                title: "Losses".into(),
                x_label: "gradient updates".into(),
                y_label: "loss (log10)".into(),
                series: ["critic_loss", "value_loss", "policy_loss", "prior_kl"]
                    .into_iter()
                    .map(|k| per_update(k, k))
                    .filter(|s| !s.points.is_empty())
                    .collect(),
                log_y: true,
            },
        ),
        (
            // A policy that stops exploring (entropy near 0) learns little online.
            "policy.svg",
            LinePlot {
                title: "Policy entropy on the batch (nats); IQL: share of advantage weights at the clamp".into(),
                x_label: "gradient updates".into(),
                y_label: "entropy / share".into(),
                series: vec![
                    per_update("entropy", "entropy"),
                    per_update("weights at the clamp", "advantage_weight_clamped"),
                ]
                .into_iter()
                .filter(|s| !s.points.is_empty())
                .collect(),
                log_y: false,
            },
        ),
        (
            // Estimates outside +-bound are impossible returns: diverging critics.
            "values.svg",
            LinePlot {
                title: "Critics' Q: batch mean, range over human windows, possible returns".into(),
                x_label: "gradient updates".into(),
                y_label: "Q".into(),
                series: vec![
                    per_update("batch mean", "q_mean"),
                    per_update("human min", "human_q_min"),
                    per_update("human max", "human_q_max"),
                    per_update("+bound", "q_bound"),
                    negated("-bound", "q_bound"),
                ]
                .into_iter()
                .filter(|s| !s.points.is_empty())
                .collect(),
                log_y: false,
            },
        ),
    ];
    for (file, plot) in plots {
        if plot.series.iter().any(|s| !s.points.is_empty()) {
            himaq_common::run_dir::write_atomically(&dir.join(file), plot.to_svg())?;
        }
    }
    Ok(())
}
