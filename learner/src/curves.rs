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

/// `phase` of the line a resumed learner writes first (`runtime::Bookkeeping`),
/// with the counters of the checkpoint it took over from.
pub const RESUMED_PHASE: &str = "resumed";

/// A run's metrics lines as its finished state came about: where a sitting
/// stopped after its last checkpoint (a crash, a killed machine), the lines it
/// wrote since that checkpoint describe work the next sitting redid, and are
/// left out (the file itself keeps them).
pub fn read_metrics(run_dir: &Path) -> std::io::Result<Vec<Value>> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl"))?;
    let records = text
        .lines()
        .filter_map(|line| serde_json::from_str(line).ok())
        .collect();
    Ok(without_superseded(records))
}

/// Drops the lines each resume superseded: those past the resume on either
/// counter. A resume line names the checkpoint's counters exactly; runs from
/// before those lines show a resume only as counters that go back, and then
/// the first line of the new sitting stands in for the checkpoint (at most one
/// interval's lost lines stay).
pub fn without_superseded(records: Vec<Value>) -> Vec<Value> {
    let count = |r: &Value, key: &str| r.get(key).and_then(Value::as_u64).unwrap_or(0);
    let mut kept: Vec<Value> = Vec::with_capacity(records.len());
    for record in records {
        let (decisions, updates) = (count(&record, "macro_decisions"), count(&record, "updates"));
        let past =
            |r: &Value| count(r, "macro_decisions") > decisions || count(r, "updates") > updates;
        let marked = record.get("phase").and_then(Value::as_str) == Some(RESUMED_PHASE);
        if marked || kept.last().is_some_and(past) {
            kept.retain(|r| !past(r));
        }
        kept.push(record);
    }
    kept
}

/// Draws the run's plots from its `metrics.jsonl` ([`read_metrics`], [`draw`]).
pub fn write(run_dir: &Path) -> std::io::Result<()> {
    draw(run_dir, &read_metrics(run_dir)?)
}

/// Writes `plots/{return,success,losses,policy,values}.svg` from metrics lines
/// already read: episodes against macro decisions; losses, the policy's
/// entropy and values against gradient updates, which also count IQL's
/// offline stage (no decisions yet).
pub fn draw(run_dir: &Path, records: &[Value]) -> std::io::Result<()> {
    let dir = run_dir.join("plots");
    std::fs::create_dir_all(&dir)?;
    let named = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series(records, key),
        ..Default::default()
    };
    let per_update = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series_against(records, "updates", key),
        ..Default::default()
    };
    let negated = |name: &str, key: &str| Series {
        name: name.to_string(),
        points: series_against(records, "updates", key)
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

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn line(decisions: u64, updates: u64) -> Value {
        json!({ "phase": "online", "macro_decisions": decisions, "updates": updates })
    }

    fn decisions(records: &[Value]) -> Vec<u64> {
        records
            .iter()
            .map(|r| r["macro_decisions"].as_u64().unwrap())
            .collect()
    }

    #[test]
    fn a_resume_line_drops_what_its_checkpoint_lost() {
        // Checkpoint at 200 decisions; the sitting went on to 400 and died.
        let records = vec![
            line(100, 10),
            line(200, 20),
            line(300, 30),
            line(400, 40),
            json!({ "phase": RESUMED_PHASE, "macro_decisions": 200, "updates": 20 }),
            line(250, 25),
            line(350, 35),
        ];
        assert_eq!(
            decisions(&without_superseded(records)),
            [100, 200, 200, 250, 350]
        );
    }

    #[test]
    fn counters_that_go_back_mark_an_unlabelled_resume() {
        let records = vec![
            line(100, 10),
            line(200, 20),
            line(300, 30),
            line(250, 25),
            line(350, 35),
        ];
        assert_eq!(
            decisions(&without_superseded(records)),
            [100, 200, 250, 350]
        );
    }

    #[test]
    fn an_unlabelled_resume_in_the_warm_up_keeps_the_lines_before_it() {
        // No updates yet: only the decisions go back.
        let records = vec![line(100, 0), line(200, 0), line(300, 0), line(250, 0)];
        assert_eq!(decisions(&without_superseded(records)), [100, 200, 250]);
    }

    #[test]
    fn a_clean_resume_and_an_offline_stage_drop_nothing() {
        let offline = json!({ "phase": "offline", "macro_decisions": 0, "updates": 50 });
        let records = vec![
            offline.clone(),
            json!({ "phase": RESUMED_PHASE, "macro_decisions": 0, "updates": 50 }),
            line(0, 50),
            line(100, 60),
            json!({ "phase": RESUMED_PHASE, "macro_decisions": 100, "updates": 60 }),
            line(200, 70),
        ];
        assert_eq!(without_superseded(records.clone()), records);
    }
}
