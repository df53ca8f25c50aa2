//! `himaq pretrain` end to end on the real door demos (the copy in data/demos/,
//! or HIMAQ_DEMOS): the run folder, the checkpoint, and reproducibility.

use std::path::Path;

use himaq_tests::{binary, door_demos, pretrain_small, pretrain_small_logged, run};

fn pretrain(demos: &Path, out: &Path, levels: u8, seed: u64) -> String {
    pretrain_small(demos, out, levels, seed, 6)
}

#[test]
fn pretrain_writes_a_complete_run_folder() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let (stdout, log) = pretrain_small_logged(&demos, &out, 2, 1, 6);
    assert_eq!(stdout.trim(), out.display().to_string());
    // stderr is a pipe here, so the bar is hidden and progress comes as log lines:
    // the first and the last epoch at least.
    for epoch in ["epoch 1/6", "epoch 6/6"] {
        assert!(
            log.contains(&format!("pretraining {epoch} | recon ")),
            "{log}"
        );
    }
    for file in [
        "config.toml",
        "metrics.jsonl",
        "summary.json",
        "checkpoints/codebook.safetensors",
        "checkpoints/codebook.json",
        "plots/recon_mse.svg",
        "plots/code_usage.svg",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 6);
    assert!(lines[5]["reinit_level1"].as_u64().is_some() && lines[5]["level2"]["codes"] == 16);
    // The reinitialisation at epoch 5 brings dead subaction codes back.
    assert!(
        lines[4]["level1"]["used"].as_u64().unwrap() > lines[3]["level1"]["used"].as_u64().unwrap()
    );
    let first = lines[0]["test_recon_mse"].as_f64().unwrap();
    assert!(first.is_finite() && first > 0.0);
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(
        config.contains("levels = 2") && config.contains("hidden_dim = 32"),
        "{config}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["train_episodes"].as_array().unwrap().len(), 22);
    assert_eq!(summary["test_episodes"].as_array().unwrap().len(), 3);

    // An existing run is never overwritten.
    let (output, _, stderr) = run(binary("himaq")
        .args(["pretrain", "--task", "door", "--epochs", "1", "--demos"])
        .arg(&demos)
        .arg("--out")
        .arg(&out));
    assert!(
        !output.status.success() && stderr.contains("already holds a run"),
        "{stderr}"
    );
}

#[test]
fn same_seed_same_codebooks() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    pretrain(&demos, &a, 1, 10);
    pretrain(&demos, &b, 1, 10);
    pretrain(&demos, &c, 1, 100);
    let weights = |dir: &Path| std::fs::read(dir.join("checkpoints/codebook.safetensors")).unwrap();
    assert_eq!(weights(&a), weights(&b), "same seed, different codebooks");
    assert_ne!(weights(&a), weights(&c));
}

#[test]
fn a_set_mixing_human_and_policy_demos_is_refused_before_a_folder_is_made() {
    use himaq_common::demos::{load_hand_dapg, write_hand_dapg, DemoOrigin};
    use himaq_common::task::Task;
    let tmp = tempfile::tempdir().unwrap();
    let mut demos = load_hand_dapg(&door_demos(), Task::Door).unwrap();
    demos[3].origin = DemoOrigin::ExpertPolicy {
        policy: "DAPG door-v0.pickle, mean action".into(),
    };
    let mixed = tmp.path().join("door-v0_demos.pickle");
    write_hand_dapg(&mixed, &demos).unwrap();
    let out = tmp.path().join("run");
    let (output, _, stderr) = run(binary("himaq")
        .args(["pretrain", "--task", "door", "--epochs", "1", "--demos"])
        .arg(&mixed)
        .arg("--out")
        .arg(&out));
    assert!(!output.status.success());
    assert!(stderr.contains(&mixed.display().to_string()), "{stderr}");
    assert!(
        stderr.contains("demo 3 is expert (DAPG policy) but demo 0 is human"),
        "{stderr}"
    );
    assert!(!out.exists(), "a run folder was made for a refused set");
}
