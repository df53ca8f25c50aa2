//! Beyond door: pen end to end on demonstrations recorded from DAPG's expert
//! policy (pen is the task with 100-step episodes and a true terminal when the
//! pen drops): record, pretrain, train, evaluate and report, each labelled as
//! expert rather than human data.

use himaq_tests::{binary, eval_two_episodes, pretrain_small_task, report_markdown, run};
use serde_json::Value;

#[test]
fn pen_trains_and_evaluates_on_recorded_expert_demos() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = tmp.path().join("pen-v0_demos.pickle");
    // Noise makes some rollouts drop the pen, so the demos hold true terminals.
    let (output, _, stderr) = run(binary("himaq")
        .args([
            "demos",
            "record",
            "--task",
            "pen",
            "--episodes",
            "8",
            "--noise",
            "0.3",
            "--out",
        ])
        .arg(&demos));
    assert!(output.status.success(), "{stderr}");
    let pretrained = tmp.path().join("pretrain");
    pretrain_small_task("pen", &demos, &pretrained, 2, 1, 2);

    let out = tmp.path().join("rlpd");
    let (output, _, stderr) = run(binary("himaq")
        .args([
            "train",
            "--task",
            "pen",
            "--actors",
            "1",
            "--steps",
            "400",
            "--pretrained",
        ])
        .arg(&pretrained)
        .arg("--demos")
        .arg(&demos)
        .arg("--out")
        .arg(&out)
        .args([
            "--set",
            "train.warmup_decisions=100",
            "--set",
            "train.hidden_dim=64",
        ])
        .args([
            "--set",
            "sac.batch_size=64",
            "--set",
            "sac.updates_per_decision=1",
        ])
        .args([
            "--set",
            "train.eval_every_decisions=200",
            "--set",
            "train.eval_episodes=2",
        ]));
    assert!(output.status.success(), "{stderr}");
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let last: Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
    assert!(last["macro_decisions"].as_u64().unwrap() >= 400, "{last}");
    // 100-step episodes of 9-step macros: an episode is at most 12 decisions.
    let episodes = last["episodes"].as_u64().unwrap();
    assert!(episodes * 12 >= 400, "{last}");

    let (eval, _) = eval_two_episodes(&out, &[]);
    assert_eq!(eval["task"], "pen");
    assert_eq!(eval["demonstrations"], "expert (DAPG policy)");
    let table = std::fs::read_to_string(out.join("eval/eval.md")).unwrap();
    assert!(table.contains("not human ones"), "{table}");

    let md = report_markdown(&[&out], &tmp.path().join("report"));
    assert!(md.contains("| pen (expert demos) |"), "{md}");
    assert!(
        md.contains("scored against expert (DAPG policy) demonstrations"),
        "{md}"
    );
}
