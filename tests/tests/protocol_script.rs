//! `scripts/protocol.sh`, the resumable batch over seeds and agents: it reuses
//! codebooks already pretrained, trains, evaluates both policies and reports; run
//! again it does nothing new; with a larger budget it resumes and re-evaluates;
//! a run folder that never checkpointed is moved aside, not deleted.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use himaq_tests::{bin_dir, door_demos, pretrain_small, repo_root, run};

/// Small networks and a short warm-up, so that a run of a few hundred decisions
/// trains; one evaluation round of one episode, so that a best checkpoint exists.
const TRAIN_FLAGS: [&str; 14] = [
    "--actors",
    "1",
    "--set",
    "train.warmup_decisions=300",
    "--set",
    "train.hidden_dim=64",
    "--set",
    "sac.batch_size=64",
    "--set",
    "train.eval_every_decisions=400",
    "--set",
    "train.eval_episodes=1",
    "--set",
    "log.interval_s=1",
];

fn protocol(out: &Path, demos: &Path, args: &[&str]) -> Command {
    let mut cmd = Command::new("bash");
    cmd.arg(repo_root().join("scripts/protocol.sh"))
        .args(["--seeds", "1", "--agents", "himaq-rlpd", "--episodes", "2"])
        .arg("--out")
        .arg(out)
        .args(args)
        .env("HIMAQ", bin_dir().join("himaq"))
        .env("HIMAQ_DEMOS", demos);
    cmd
}

/// `--steps N -- <train flags>`.
fn with_budget(steps: &str) -> Vec<&str> {
    let mut args = vec!["--steps", steps, "--"];
    args.extend(TRAIN_FLAGS);
    args
}

fn metrics_lines(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .map(|text| text.lines().count())
        .unwrap_or(0)
}

fn decisions(run_dir: &Path) -> u64 {
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("checkpoints/resume/state.json")).unwrap(),
    )
    .unwrap();
    state["counters"]["macro_decisions"].as_u64().unwrap()
}

#[test]
fn protocol_trains_evaluates_reports_and_resumes() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("protocol");
    // Codebooks already where the script keeps them: reused, not pretrained again.
    pretrain_small(&demos, &out.join("pretrain/door-l2-s1"), 2, 1, 3);

    let (output, _, stderr) = run(&mut protocol(&out, &demos, &with_budget("600")));
    assert!(output.status.success(), "{stderr}");
    assert!(!stderr.contains("pretraining"), "{stderr}");
    let agent = out.join("himaq-rlpd-s1");
    assert!(decisions(&agent) >= 600);
    for file in [
        "eval/eval.json",
        "eval/latest.json",
        "eval/latest.md",
        "eval/random-codes.json",
        "eval/protocol.done",
    ] {
        assert!(agent.join(file).is_file(), "{file} missing: {stderr}");
    }
    let best: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(agent.join("eval/eval.json")).unwrap())
            .unwrap();
    assert_eq!(
        best["checkpoint"], "best",
        "the report reads the best policy"
    );
    let report = std::fs::read_to_string(out.join("report/report.md")).unwrap();
    assert!(report.contains("| HiMAQ+RLPD | door | 1 |"), "{report}");
    assert!(
        report.contains("| HiMAQ codebook, codes at random | door | 1 |"),
        "{report}"
    );
    assert_eq!(
        stderr.matches("report over").count(),
        1,
        "one report after the last evaluation, none repeated: {stderr}"
    );

    // Again with the same budget: nothing to train or evaluate, only the report.
    let (output, _, stderr) = run(&mut protocol(&out, &demos, &with_budget("600")));
    assert!(output.status.success(), "{stderr}");
    assert!(
        !stderr.contains("new run")
            && !stderr.contains("resuming")
            && !stderr.contains("evaluating"),
        "{stderr}"
    );
    assert!(stderr.contains("report over 1 run(s)"), "{stderr}");

    // A larger budget resumes the run and evaluates it again.
    let (output, _, stderr) = run(&mut protocol(&out, &demos, &with_budget("900")));
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("resuming at") && stderr.contains("evaluating"),
        "{stderr}"
    );
    assert!(decisions(&agent) >= 900);

    // Ctrl-C (SIGINT to the whole process group, as a terminal sends it): the run
    // checkpoints, the script stops with 130 and evaluates nothing.
    let stamp = std::fs::metadata(agent.join("eval/protocol.done"))
        .unwrap()
        .modified()
        .unwrap();
    let logged = metrics_lines(&agent);
    let mut child = protocol(&out, &demos, &with_budget("1000000"))
        .process_group(0)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = decisions(&agent);
    let deadline = Instant::now() + Duration::from_secs(120);
    // Its resume line and two more.
    while metrics_lines(&agent) < logged + 3 {
        assert!(Instant::now() < deadline, "the resumed run logged nothing");
        std::thread::sleep(Duration::from_millis(200));
    }
    run(Command::new("kill").args(["-INT", "--", &format!("-{}", child.id())]));
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert_eq!(child.wait().unwrap().code(), Some(130), "{stderr}");
    assert!(stderr.contains("run the same command again"), "{stderr}");
    assert!(
        decisions(&agent) > started,
        "the stopped run checkpointed: {stderr}"
    );
    let after = std::fs::metadata(agent.join("eval/protocol.done"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(after, stamp, "a stopped run is not evaluated");

    // A folder that never reached a checkpoint is kept under another name.
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(broken.join("himaq-rlpd-s1")).unwrap();
    std::fs::write(broken.join("himaq-rlpd-s1/config.toml"), "").unwrap();
    let (output, _, stderr) = run(&mut protocol(&broken, &demos, &["--dry-run"]));
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("never finished its first stage") && stderr.contains("+ mv"),
        "{stderr}"
    );
    assert!(
        broken.join("himaq-rlpd-s1/config.toml").is_file(),
        "a dry run moves nothing"
    );
}

#[test]
fn protocol_rejects_bad_arguments_before_running_anything() {
    let tmp = tempfile::tempdir().unwrap();
    for (args, message) in [
        (
            vec!["--agents", "himaq-rlpd maq-ppo"],
            "unknown agent 'maq-ppo'",
        ),
        (vec!["--seeds", "1 x"], "seed 'x' is not a whole number"),
        (vec!["--steps", "1e6"], "whole numbers"),
        (vec!["--bogus"], "unknown argument '--bogus'"),
    ] {
        let (output, _, stderr) = run(Command::new("bash")
            .arg(repo_root().join("scripts/protocol.sh"))
            .args(&args)
            .arg("--out")
            .arg(tmp.path().join("p"))
            .env("HIMAQ", "/nonexistent/himaq"));
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
        assert!(!tmp.path().join("p").exists(), "{args:?} created files");
    }
}
