//! `himaq plots RUN`: redraws a run's plots from its metrics through the real
//! binary, leaving out the lines a resume superseded, and refuses bad input
//! without touching the old plots.

use std::path::Path;

use himaq_tests::{binary, run};

fn line(decisions: u64, updates: u64, ret: f64) -> String {
    serde_json::json!({
        "step": decisions, "macro_decisions": decisions, "updates": updates,
        "episodes": decisions / 10, "return": ret, "success_d4rl": 0.5,
        "critic_loss": 1.0, "entropy": 0.3, "q_mean": 2.0,
    })
    .to_string()
}

fn write_metrics(run_dir: &Path, lines: &[String]) {
    std::fs::write(run_dir.join("metrics.jsonl"), lines.join("\n") + "\n").unwrap();
}

#[test]
fn redraws_from_the_lines_a_resume_kept() {
    let dir = tempfile::tempdir().unwrap();
    let resumed = serde_json::json!({
        "phase": "resumed", "macro_decisions": 200, "updates": 20, "elapsed_s": 9.0,
    });
    // The first sitting reached 300 decisions; its checkpoint was at 200, so
    // the line at 300 was redone by the second sitting and must not count.
    write_metrics(
        dir.path(),
        &[
            line(100, 10, 1.0),
            line(200, 20, 2.0),
            line(300, 30, 99.0),
            resumed.to_string(),
            line(300, 30, 3.0),
            line(400, 40, 4.0),
        ],
    );
    let (output, stdout, stderr) = run(binary("himaq").arg("plots").arg(dir.path()));
    assert!(output.status.success(), "{stderr}");
    assert!(
        stdout.contains("plots redrawn from 5 metrics line(s)"),
        "{stdout}"
    );
    for file in [
        "return.svg",
        "success.svg",
        "losses.svg",
        "policy.svg",
        "values.svg",
    ] {
        let svg = std::fs::read_to_string(dir.path().join("plots").join(file)).unwrap();
        assert!(svg.contains("<svg"), "{file}");
    }
}

#[test]
fn missing_or_empty_metrics_name_the_file_and_keep_the_plots() {
    let missing = tempfile::tempdir().unwrap();
    let (output, _, stderr) = run(binary("himaq").arg("plots").arg(missing.path()));
    assert!(!output.status.success());
    assert!(stderr.contains("metrics.jsonl"), "{stderr}");

    let empty = tempfile::tempdir().unwrap();
    write_metrics(empty.path(), &["not json".to_string()]);
    let plots = empty.path().join("plots");
    std::fs::create_dir_all(&plots).unwrap();
    std::fs::write(plots.join("return.svg"), "old").unwrap();
    let (output, _, stderr) = run(binary("himaq").arg("plots").arg(empty.path()));
    assert!(!output.status.success());
    assert!(stderr.contains("no metrics lines"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(plots.join("return.svg")).unwrap(),
        "old"
    );
}
