//! The RL stage end to end with the real processes, MuJoCo and iceoryx2: a short
//! RLPD run on door whose metrics must show learning (the critics' advantage of
//! the human codes rises, the policy's entropy falls below uniform, the UTD ratio
//! holds), evaluation rounds with a best checkpoint, a stop and a resume that
//! neither loses nor double-counts anything, and short IQL and SAC runs.

use std::path::Path;

use himaq_tests::{binary, door_demos, eval_two_episodes, pretrain_small, report_markdown, run};
use serde_json::Value;

fn metrics(run_dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn state(run_dir: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("checkpoints/resume/state.json")).unwrap(),
    )
    .unwrap()
}

/// A short run that still learns: one update per decision (the paper's 0.125
/// would give this run's 2,200 decisions under 300 updates).
const SMALL: [&str; 8] = [
    "sac.updates_per_decision=1",
    "log.interval_s=1",
    "train.warmup_decisions=300",
    "train.hidden_dim=64",
    "sac.batch_size=64",
    "train.eval_every_decisions=1000",
    "train.eval_episodes=2",
    "runtime.publish_weights_every=50",
];

fn train(args: &[&str], sets: &[&str], out: Option<&Path>) -> String {
    let mut cmd = binary("himaq");
    cmd.arg("train").args(args);
    if let Some(out) = out {
        cmd.arg("--out").arg(out);
    }
    for s in sets {
        cmd.args(["--set", s]);
    }
    let (output, _, stderr) = run(&mut cmd);
    assert!(output.status.success(), "{stderr}");
    stderr
}

#[test]
fn rlpd_learns_evaluates_stops_and_resumes() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 3);
    let out = tmp.path().join("rlpd");
    let p = pretrained.to_str().unwrap();
    let sets: Vec<&str> = SMALL.iter().copied().filter(|s| !s.is_empty()).collect();
    train(
        &["--actors", "2", "--steps", "2500", "--pretrained", p],
        &sets,
        Some(&out),
    );

    let lines = metrics(&out);
    let last = lines.last().unwrap();
    let online: Vec<&Value> = lines
        .iter()
        .filter(|r| r["human_advantage"].is_f64())
        .collect();
    assert!(
        online.len() >= 2,
        "too few metrics lines with updates: {lines:?}"
    );
    let (first, latest) = (online[0], online[online.len() - 1]);
    // The critics learn what the human half of RLPD's batches shows ...
    let advantage = latest["human_advantage"].as_f64().unwrap();
    assert!(
        advantage > 1.0,
        "human codes not preferred by the critics: {latest}"
    );
    assert!(latest["q_mean"].as_f64().unwrap() > first["q_mean"].as_f64().unwrap());
    // ... and the actor follows them: well below the uniform policy's ln 64.
    let entropy = latest["entropy"].as_f64().unwrap();
    assert!(entropy < 0.5 * 64f64.ln(), "policy still uniform: {latest}");
    // One update per macro decision after the warm-up, within the learner's lag bound.
    let (decisions, updates) = (
        last["macro_decisions"].as_u64().unwrap(),
        last["updates"].as_u64().unwrap(),
    );
    assert!(decisions >= 2500);
    assert!(
        updates + 300 + 256 + 600 >= decisions && updates <= decisions - 300,
        "{last}"
    );

    // Evaluation rounds came back, the best policy was kept, plots were drawn.
    let st = state(&out);
    assert!(!st["evaluations"].as_array().unwrap().is_empty(), "{st}");
    assert!(out.join("checkpoints/best/policy.safetensors").is_file());
    assert!(out.join("checkpoints/best/evaluation.json").is_file());
    assert!(lines.iter().any(|r| r["eval_success_d4rl"].is_f64()));
    assert!(
        online.iter().all(|r| r["human_q_max"].is_f64()),
        "no Q on the human windows: {latest}"
    );
    for plot in [
        "return.svg",
        "success.svg",
        "losses.svg",
        "policy.svg",
        "values.svg",
    ] {
        assert!(out.join("plots").join(plot).is_file(), "{plot} missing");
    }

    // Resume to a larger budget with one actor fewer: everything continues from
    // the checkpoint, and the run's configuration records the change.
    let before = st["counters"].clone();
    let log = train(
        &[
            "--resume",
            out.to_str().unwrap(),
            "--steps",
            "3500",
            "--actors",
            "1",
        ],
        &[],
        None,
    );
    assert!(log.contains("resumed at"), "{log}");
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config.contains("actors = 1"), "{config}");
    let after = state(&out);
    for key in ["macro_decisions", "updates", "episodes", "env_steps"] {
        assert!(
            after["counters"][key].as_u64() > before[key].as_u64(),
            "{key}: {} then {}",
            before[key],
            after["counters"][key]
        );
    }
    assert_eq!(after["counters"]["order_violations"], 0);
    // Episode ids went on past the first run's generations.
    assert!(after["next_generation"].as_u64() > st["next_generation"].as_u64());
    // The new sitting's first line names the checkpoint it took over from.
    let resumed = metrics(&out);
    let mark = &resumed[lines.len()];
    assert_eq!(mark["phase"], "resumed", "{mark}");
    assert_eq!(mark["macro_decisions"], before["macro_decisions"], "{mark}");
    assert_eq!(mark["updates"], before["updates"], "{mark}");
    let first_after = &resumed[lines.len() + 1];
    assert!(first_after["macro_decisions"].as_u64() >= before["macro_decisions"].as_u64());
    assert!(first_after["updates"].as_u64() >= before["updates"].as_u64());
    assert!(first_after["elapsed_s"].as_f64() >= last["elapsed_s"].as_f64());

    // Evaluation: the interface's JSON, references cached on first use.
    let eval = |extra: &[&str]| eval_two_episodes(&out, extra);
    let (e, log) = eval(&[]);
    assert!(log.contains("computing D_random"), "{log}");
    for key in [
        "task",
        "algo",
        "levels",
        "seed",
        "episodes",
        "success_d4rl",
        "success_final",
        "d4rl_score",
    ] {
        assert!(!e[key].is_null(), "{key} missing: {e}");
    }
    for key in ["dtw_s", "dtw_a", "wd_s", "wd_a"] {
        let (raw, norm) = (
            e[key]["raw"].as_f64().unwrap(),
            e[key]["normalized"].as_f64().unwrap(),
        );
        assert!(raw > 0.0 && norm.is_finite(), "{key}: {e}");
        let (r, h) = (
            e["reference"]["random"][key].as_f64().unwrap(),
            e["reference"]["human"][key].as_f64().unwrap(),
        );
        assert!(
            ((r - raw) / (r - h) - norm).abs() < 1e-9,
            "{key}: the spec's formula"
        );
    }
    assert_eq!(e["checkpoint"], "best");
    // The paper's success is the final-step rule; the final episodes' seeds are
    // apart from those the best checkpoint was picked on.
    assert_eq!(e["success"], e["success_final"]);
    let seeds = &e["episode_seeds"];
    let range = |r: &Value| (r["first"].as_u64().unwrap(), r["count"].as_u64().unwrap());
    let (final_first, final_count) = range(&seeds["final"]);
    let (select_first, select_count) = range(&seeds["selection"]);
    assert_eq!(final_count, 2);
    assert!(select_count >= 2, "{seeds}");
    assert!(
        final_first.wrapping_sub(select_first) >= select_count
            && select_first.wrapping_sub(final_first) >= final_count,
        "{seeds}"
    );
    let (again, log) = eval(&[]);
    assert!(
        log.contains("from") && !log.contains("computing D_random"),
        "{log}"
    );
    assert_eq!(
        again["dtw_s"], e["dtw_s"],
        "deterministic episodes: same distances"
    );
    assert!(out.join("eval/eval.md").is_file());
    // Only IQL has an offline stage whose policy is kept.
    let (output, _, stderr) = run(binary("himaq")
        .arg("eval")
        .arg(&out)
        .args(["--checkpoint", "offline"]));
    assert!(!output.status.success());
    assert!(stderr.contains("no offline-stage policy"), "{stderr}");
    let (fast, _) = eval(&["--dtw", "fast"]);
    assert!(
        fast["dtw_s"]["raw"].as_f64() >= e["dtw_s"]["raw"].as_f64().map(|v| v - 1e-9),
        "fastdtw >= exact"
    );
    // The latest policy's results go beside the best one's, not over them.
    let (latest, _) = eval(&["--checkpoint", "latest"]);
    assert_eq!(latest["checkpoint"], "latest");
    let saved = |name: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("eval").join(name)).unwrap())
            .unwrap()
    };
    assert_eq!(saved("latest.json")["checkpoint"], "latest");
    assert_eq!(saved("eval.json")["checkpoint"], "best");
    assert!(out.join("eval/latest.md").is_file());
    // No policy at all: codes drawn at random through the run's codebook, the
    // floor its scores are read against; beside the others, on the same seeds.
    let (random, _) = eval(&["--random-codes"]);
    assert_eq!(random["checkpoint"], "random-codes");
    assert!(random["policy"].is_null(), "{random}");
    assert_eq!(
        random["episode_seeds"]["final"],
        e["episode_seeds"]["final"]
    );
    assert_eq!(saved("random-codes.json")["checkpoint"], "random-codes");
    assert_eq!(saved("eval.json")["checkpoint"], "best");
    let (output, _, stderr) = run(binary("himaq").arg("eval").arg(&out).args([
        "--random-codes",
        "--checkpoint",
        "latest",
    ]));
    assert!(!output.status.success());
    assert!(stderr.contains("cannot be used with"), "{stderr}");

    // The report over the (one-seed) run.
    let report = tmp.path().join("report");
    let (output, stdout, stderr) = run(binary("himaq")
        .arg("report")
        .arg(&out)
        .arg("--out")
        .arg(&report));
    assert!(output.status.success(), "{stderr}");
    assert!(
        stdout.contains("| HiMAQ+RLPD (sac.updates_per_decision=1.0) | door | 1 |")
            && stdout.contains("| HiMAQ codebook, codes at random | door | 1 |")
            && stdout.contains("Average")
            && stdout.contains("| success | success (D4RL) |")
            && stdout.contains("95% bootstrap confidence interval"),
        "{stdout}"
    );
    // The per-run row ends with the latest policy's success, beside the best's.
    let run_name = out.file_name().unwrap().to_string_lossy().into_owned();
    let latest_cell = format!("| {:.2} |", latest["success_final"].as_f64().unwrap());
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with(&format!("| {run_name} | HiMAQ+RLPD"))
                && l.ends_with(&latest_cell)),
        "{stdout}"
    );
    for file in [
        "report.md",
        "report.csv",
        "plots/scores.svg",
        "plots/return.svg",
        "plots/success.svg",
    ] {
        assert!(report.join(file).is_file(), "{file} missing");
    }
    // A folder with the random codes' results alone reports the codebook's floor.
    let floor = tmp.path().join("floor");
    std::fs::create_dir_all(floor.join("eval")).unwrap();
    std::fs::copy(out.join("config.toml"), floor.join("config.toml")).unwrap();
    std::fs::copy(
        out.join("eval/random-codes.json"),
        floor.join("eval/random-codes.json"),
    )
    .unwrap();
    let table = report_markdown(&[&floor], &tmp.path().join("floor-report"));
    assert!(
        table.contains("| HiMAQ codebook, codes at random | door | 1 |")
            && !table.contains("| HiMAQ+RLPD"),
        "{table}"
    );

    // A finished run refuses to resume without a larger budget.
    let (output, _, stderr) = run(binary("himaq").args(["train", "--resume"]).arg(&out));
    assert!(!output.status.success());
    assert!(stderr.contains("raise the budget with --steps"), "{stderr}");
}

#[test]
fn iql_learns_offline_first_and_sac_needs_no_demos() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 3);
    let p = pretrained.to_str().unwrap();
    let iql = tmp.path().join("iql");
    let log = train(
        &[
            "--algo",
            "iql",
            "--actors",
            "2",
            "--steps",
            "600",
            "--pretrained",
            p,
        ],
        &[
            "log.interval_s=1",
            "train.hidden_dim=64",
            "iql.offline_updates=400",
            "iql.prior_epochs=2",
            "train.eval_episodes=0",
        ],
        Some(&iql),
    );
    assert!(log.contains("offline updates 400/400"), "{log}");
    assert!(log.contains("behaviour prior fitted on"), "{log}");
    let lines = metrics(&iql);
    let offline: Vec<&Value> = lines.iter().filter(|r| r["phase"] == "offline").collect();
    assert!(!offline.is_empty());
    assert!(offline
        .iter()
        .all(|r| r["value_loss"].as_f64().unwrap().is_finite()));
    // The critics' values of the human windows are watched from the first line on.
    for r in &offline {
        let [low, mean, high, bound] = ["human_q_min", "human_q_mean", "human_q_max", "q_bound"]
            .map(|k| r[k].as_f64().unwrap_or(f64::NAN));
        assert!(low <= mean && mean <= high && high.is_finite(), "{r}");
        assert!(bound > 0.0, "{r}");
    }
    assert!(log.contains("Q on human windows"), "{log}");
    assert!(iql.join("plots/values.svg").is_file());
    assert!(iql.join("plots/policy.svg").is_file());
    let updated: Vec<&&Value> = offline
        .iter()
        .filter(|r| r["policy_loss"].is_f64())
        .collect();
    assert!(!updated.is_empty());
    for r in updated {
        let (entropy, clamped) = (
            r["entropy"].as_f64(),
            r["advantage_weight_clamped"].as_f64(),
        );
        assert!(
            matches!((entropy, clamped), (Some(e), Some(c)) if e >= 0.0 && (0.0..=1.0).contains(&c)),
            "IQL's lines carry the policy's entropy and the clamped share: {r}"
        );
    }
    let kl: Vec<f64> = offline
        .iter()
        .filter_map(|r| r["prior_kl"].as_f64())
        .collect();
    assert!(
        !kl.is_empty() && kl.iter().all(|k| k.is_finite() && *k >= 0.0),
        "{kl:?}"
    );
    let last = lines.last().unwrap();
    assert!(last["macro_decisions"].as_u64().unwrap() >= 600);
    assert!(last["updates"].as_u64().unwrap() >= 400 + 300, "{last}");
    // The offline stage's policy is kept apart; online updates moved the latest on.
    assert!(log.contains("offline stage done"), "{log}");
    let read = |name: &str| std::fs::read(iql.join("checkpoints").join(name)).unwrap();
    assert_ne!(
        read("offline/policy.safetensors"),
        read("policy.safetensors")
    );

    // A new online stage from the offline checkpoint: no offline update again,
    // the source's offline curve kept, the new settings recorded.
    let fork = tmp.path().join("iql-fork");
    let log = train(
        &["--from-offline", iql.to_str().unwrap(), "--steps", "300"],
        &["iql.temperature=1.5"],
        Some(&fork),
    );
    assert!(
        log.contains("resumed at 0 macro decisions, 400 updates"),
        "{log}"
    );
    assert!(!log.contains("offline updates 400/400"), "{log}");
    let forked = metrics(&fork);
    let copied: Vec<&Value> = forked.iter().filter(|r| r["phase"] == "offline").collect();
    assert_eq!(copied.len(), offline.len());
    let last = forked.last().unwrap();
    assert!(last["macro_decisions"].as_u64().unwrap() >= 300, "{last}");
    // MAQ's one ring: the human windows, then the online transitions.
    assert!(
        last["online_replay"].as_u64().unwrap() > 1000 + 300,
        "{last}"
    );
    let config = std::fs::read_to_string(fork.join("config.toml")).unwrap();
    assert!(config.contains("temperature = 1.5"), "{config}");
    let source = std::fs::read_to_string(fork.join("source.json")).unwrap();
    assert!(source.contains("offline_stage_of"), "{source}");
    assert_eq!(
        std::fs::read(fork.join("checkpoints/offline/policy.safetensors")).unwrap(),
        read("offline/policy.safetensors")
    );

    // SAC learns from online data alone: no demos needed once codebooks exist.
    let sac = tmp.path().join("sac");
    let mut cmd = binary("himaq");
    cmd.args([
        "train",
        "--algo",
        "sac",
        "--actors",
        "1",
        "--steps",
        "500",
        "--pretrained",
        p,
    ])
    .arg("--out")
    .arg(&sac)
    .args([
        "--set",
        "train.warmup_decisions=100",
        "--set",
        "train.hidden_dim=64",
        "--set",
        "train.eval_episodes=0",
        // A demo path that does not exist: any attempt to read demos fails.
        "--demos",
        "/nonexistent/door-v0_demos.pickle",
    ])
    .env_remove("HIMAQ_DEMOS")
    .env("HOME", tmp.path());
    let (output, _, stderr) = run(&mut cmd);
    assert!(output.status.success(), "{stderr}");
    // The losses are means over a log interval: the closing record has none when
    // the budget was reached right after a log line (seen on a loaded machine).
    let lines = metrics(&sac);
    let losses: Vec<f64> = lines
        .iter()
        .filter_map(|r| r["critic_loss"].as_f64())
        .collect();
    assert!(!losses.is_empty(), "no update logged: {lines:?}");
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    let last = lines.last().unwrap();
    assert_eq!(last["human_replay"], 0);
    assert!(last["human_agreement"].is_null());
    // Only IQL has an offline stage to start new online stages from.
    let mut cmd = binary("himaq");
    cmd.args(["train", "--from-offline"]).arg(&sac);
    let (output, _, stderr) = run(&mut cmd);
    assert!(!output.status.success());
    assert!(stderr.contains("no offline-stage checkpoint"), "{stderr}");
}

/// Behaviour cloning end to end: `himaq train --algo bc` clones the train split
/// in-process (no actors), writes a metrics line per epoch and a policy that
/// `himaq eval` rolls out like any agent, and `himaq report` names it BC beside
/// the paper's BC row.
#[test]
fn bc_clones_the_train_split_and_is_evaluated_and_reported() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 3);
    let out = tmp.path().join("bc");
    let log = train(
        &["--algo", "bc", "--pretrained", pretrained.to_str().unwrap()],
        &["bc.epochs=8", "bc.hidden_dim=64"],
        Some(&out),
    );
    assert!(!log.contains("actor"), "BC started actors: {log}");
    let lines = metrics(&out);
    assert_eq!(lines.len(), 8, "{lines:?}");
    let loss = |r: &Value| r["bc_loss"].as_f64().unwrap();
    assert!(loss(&lines[7]) < 0.5 * loss(&lines[0]), "{lines:?}");
    assert!(lines
        .iter()
        .all(|r| r["bc_test_loss"].is_f64() && r["phase"] == "bc"));
    assert!(out.join("checkpoints/policy.safetensors").is_file());

    let (result, stderr) = eval_two_episodes(&out, &[]);
    assert!(!stderr.contains("no best checkpoint"), "{stderr}");
    assert_eq!(result["algo"], "bc");
    assert_eq!(result["episodes"], 2);
    assert!(result["dtw_a"]["normalized"].is_f64(), "{result}");

    let table = report_markdown(&[&out], &tmp.path().join("report"));
    assert!(table.contains("| BC | door |"), "{table}");
    let (output, _, stderr) = run(binary("himaq").arg("eval").arg(&out).arg("--random-codes"));
    assert!(!output.status.success());
    assert!(stderr.contains("acts without one"), "{stderr}");
    assert!(table.contains("| BC (paper) | door | 0.18"), "{table}");

    let (output, _, stderr) = run(binary("himaq").args(["train", "--resume"]).arg(&out));
    assert!(!output.status.success());
    assert!(stderr.contains("trains in one go"), "{stderr}");
}

/// The paper's comparators over primitive actions end to end: `--actions
/// primitive` runs RLPD (human one-step transitions in half of each batch), SAC
/// and IQL (an offline stage first) over the same runtime with one env step per
/// decision, resumes, is evaluated like every agent and named "RLPD" / "SAC" /
/// "IQL" in the report beside the paper's rows.
#[test]
fn rlpd_sac_and_iql_over_primitive_actions_train_resume_and_are_reported() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 3);
    let p = pretrained.to_str().unwrap();
    let small = [
        "log.interval_s=1",
        "train.hidden_dim=64",
        "train.eval_every_decisions=400",
        "train.eval_episodes=2",
        "runtime.publish_weights_every=50",
    ];
    let rlpd = tmp.path().join("rlpd");
    let mut sets = small.to_vec();
    sets.extend([
        "primitive_rlpd.random_steps=300",
        "primitive_rlpd.updates_per_step=0.5",
        "primitive_rlpd.batch_size=64",
        "primitive_rlpd.critics=4",
    ]);
    let args = |steps: &'static str| {
        vec![
            "--algo",
            "rlpd",
            "--actions",
            "primitive",
            "--actors",
            "2",
            "--steps",
            steps,
            "--pretrained",
            p,
        ]
    };
    let log = train(&args("1000"), &sets, Some(&rlpd));
    assert!(log.contains("primitive actions"), "{log}");
    assert!(log.contains("human one-step transitions"), "{log}");
    let lines = metrics(&rlpd);
    let last = lines.last().unwrap();
    assert!(last["macro_decisions"].as_u64().unwrap() >= 1000, "{last}");
    // One env step per decision: the env steps are the decisions.
    assert_eq!(last["env_steps"], last["macro_decisions"], "{last}");
    let online: Vec<&Value> = lines.iter().filter(|r| r["phase"] == "online").collect();
    assert!(!online.is_empty(), "{lines:?}");
    // A line whose interval made no update has no losses.
    let losses: Vec<f64> = online
        .iter()
        .filter_map(|r| r["critic_loss"].as_f64())
        .collect();
    assert!(
        !losses.is_empty() && losses.iter().all(|l| l.is_finite()),
        "{online:?}"
    );
    assert!(
        online.iter().any(|r| r["human_q_mean"].is_f64()),
        "{online:?}"
    );
    // Rounds open at 400 and 800 decisions: the first closes long before the end.
    assert!(rlpd.join("checkpoints/best/policy.safetensors").is_file());
    assert_eq!(last["corrupt_transitions"], 0, "{last}");

    // The stop drains what the actors had in flight: resume past what was made.
    let made = state(&rlpd)["counters"]["macro_decisions"]
        .as_u64()
        .unwrap();
    let budget = (made + 400).to_string();
    let (output, _, stderr) = run(binary("himaq")
        .args(["train", "--resume"])
        .arg(&rlpd)
        .args(["--steps", &budget]));
    assert!(output.status.success(), "{stderr}");
    let resumed = state(&rlpd);
    assert!(
        resumed["counters"]["macro_decisions"].as_u64().unwrap() >= made + 400,
        "{resumed}"
    );

    let sac = tmp.path().join("sac");
    let mut sets = small.to_vec();
    sets.extend([
        "primitive_sac.batch_size=64",
        "primitive_sac.updates_per_step=0.5",
    ]);
    let args = [
        "--algo",
        "sac",
        "--actions",
        "primitive",
        "--actors",
        "1",
        "--steps",
        "600",
        "--pretrained",
        p,
    ];
    train(&args, &sets, Some(&sac));

    let (result, _) = eval_two_episodes(&rlpd, &[]);
    assert_eq!(result["episodes"], 2);
    assert!(result["dtw_a"]["normalized"].is_f64(), "{result}");
    eval_two_episodes(&sac, &[]);
    let table = report_markdown(&[&rlpd, &sac], &tmp.path().join("report"));
    assert!(
        table.contains(
            "| RLPD (batch_size=64, critics=4, random_steps=300, updates_per_step=0.5) | door |"
        ),
        "{table}"
    );
    assert!(
        table.contains("| SAC (batch_size=64, updates_per_step=0.5) | door |"),
        "{table}"
    );
    assert!(table.contains("| RLPD (paper) | door | -0.06"), "{table}");
    // A Gaussian's entropy has no floor: the collapse column stays empty.
    assert!(
        table.lines().any(|l| l
            .starts_with("| SAC (batch_size=64, updates_per_step=0.5) | door |")
            && l.ends_with("| — |")),
        "{table}"
    );
    assert!(table.contains("| SAC (paper) | door | -0.39"), "{table}");

    // IQL over primitive actions: its offline stage on the human transitions,
    // then online steps from its Gaussian.
    let iql = tmp.path().join("iql");
    let mut sets = small.to_vec();
    sets.extend([
        "primitive_iql.batch_size=64",
        "primitive_iql.offline_updates=200",
        "primitive_iql.updates_per_step=0.5",
    ]);
    let args = [
        "--algo",
        "iql",
        "--actions",
        "primitive",
        "--actors",
        "1",
        "--steps",
        "400",
        "--pretrained",
        p,
    ];
    let log = train(&args, &sets, Some(&iql));
    assert!(log.contains("human one-step transitions"), "{log}");
    assert!(log.contains("offline updates 200/200"), "{log}");
    assert!(iql.join("checkpoints/offline/policy.safetensors").is_file());
    let lines = metrics(&iql);
    let offline: Vec<&Value> = lines.iter().filter(|r| r["phase"] == "offline").collect();
    assert!(
        offline
            .iter()
            .any(|r| r["value_loss"].as_f64().is_some_and(f64::is_finite)),
        "{lines:?}"
    );
    let last = lines.last().unwrap();
    assert!(last["macro_decisions"].as_u64().unwrap() >= 400, "{last}");
    assert_eq!(last["env_steps"], last["macro_decisions"], "{last}");
    assert_eq!(last["corrupt_transitions"], 0, "{last}");
    eval_two_episodes(&iql, &[]);
    let table = report_markdown(&[&iql], &tmp.path().join("report-iql"));
    assert!(
        table.contains("| IQL (batch_size=64, offline_updates=200, updates_per_step=0.5) | door |"),
        "{table}"
    );
    assert!(table.contains("| IQL (paper) | door | 0.43"), "{table}");
}
