//! Learning-curve plots of one run, drawn from its `metrics.jsonl` into `plots/`.

use std::path::Path;

use himaq_common::plot::{LinePlot, Series};
use serde_json::Value;

/// (x, y) points of `key` against macro decisions, from the lines that have it.
pub fn series(records: &[Value], key: &str) -> Vec<(f64, f64)> {
    records
        .iter()
        .filter_map(|r| Some((r.get("macro_decisions")?.as_f64()?, r.get(key)?.as_f64()?)))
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

/// Writes `plots/{return,success,losses}.svg`.
pub fn write(run_dir: &Path) -> std::io::Result<()> {
    let records = read_metrics(run_dir)?;
    let dir = run_dir.join("plots");
    std::fs::create_dir_all(&dir)?;
    let named = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series(&records, key),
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
                x_label: "macro decisions".into(),
                y_label: "loss (log10)".into(),
                series: ["critic_loss", "value_loss", "policy_loss", "prior_kl"]
                    .into_iter()
                    .map(|k| named(k, k))
                    .filter(|s| !s.points.is_empty())
                    .collect(),
                log_y: true,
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
