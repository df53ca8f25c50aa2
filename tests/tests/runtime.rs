//! The actor-learner runtime with real processes, real MuJoCo and real iceoryx2:
//! a budgeted run, `kill -9` of an actor, Ctrl-C, `kill -9` of the learner
//! (twice), `kill -9` of everything, and what each leaves in shared memory. The scenarios run one after another in one
//! test because they look at machine-wide iceoryx2 files.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use himaq_tests::{binary, door_demos, pids_of, pretrain_small, run, StopOnDrop};
use serde_json::Value;

/// iceoryx2 service and node files, less the one global file it keeps.
fn iceoryx2_files() -> Vec<PathBuf> {
    let mut found = Vec::new();
    for dir in ["/tmp/iceoryx2/services", "/tmp/iceoryx2/nodes"] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            found.extend(entries.flatten().map(|e| e.path()));
        }
    }
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        found.extend(entries.flatten().map(|e| e.path()).filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("iox2_") && !name.ends_with(".global_mgmt")
        }));
    }
    found
}

fn train(pretrained: &Path, out: &Path, steps: u64, log: &Path) -> StopOnDrop {
    train_with(pretrained, out, steps, log, &[])
}

/// [`train`] with more `--set KEY=VALUE`s.
fn train_with(pretrained: &Path, out: &Path, steps: u64, log: &Path, sets: &[&str]) -> StopOnDrop {
    let mut command = binary("himaq");
    command
        .args([
            "train",
            "--actors",
            "2",
            "--steps",
            &steps.to_string(),
            "--pretrained",
        ])
        .arg(pretrained)
        .arg("--out")
        .arg(out)
        .args([
            "--set",
            "log.interval_s=0.5",
            "--set",
            "train.warmup_decisions=50",
            "--set",
            "runtime.publish_weights_every=20",
        ])
        .args(["--set", "train.hidden_dim=64", "--set", "sac.batch_size=32"]);
    for set in sets {
        command.args(["--set", set]);
    }
    let child = command
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    StopOnDrop(child)
}

fn last_metrics(run: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).ok()?;
    serde_json::from_str(text.lines().last()?).ok()
}

/// Polls `done` until it holds; on timeout fails with the run's log and last
/// metrics line, so a failure on CI says what the run was doing.
fn wait_until(what: &str, timeout: Duration, log: &Path, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        if start.elapsed() >= timeout {
            let run = log.with_extension("");
            panic!(
                "timed out waiting for {what}\nlast metrics: {:?}\nlog:\n{}",
                last_metrics(&run),
                read(log)
            );
        }
        if start.elapsed().as_secs().is_multiple_of(10) && start.elapsed().subsec_millis() < 100 {
            eprintln!("still waiting for {what} ({:?})", start.elapsed());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn wait_exit(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    himaq_tests::wait_exit_or(child, timeout, String::new)
}

/// `kill -9` of actor 0 of `run`, then waits for the launcher to start its
/// `generation`.
fn kill_actor_0(run: &Path, log: &Path, generation: u64) {
    let victim = pids_of(&format!(
        "himaq-actor --run-dir {}.*--actor-id 0",
        run.display()
    ));
    assert_eq!(victim.len(), 1, "{victim:?}");
    // SAFETY: a pid of our own child's child.
    unsafe { libc::kill(victim[0], libc::SIGKILL) };
    let started = format!("generation={generation}");
    wait_until("the restart", Duration::from_secs(60), log, || {
        read(log).contains(&started)
    });
}

fn read(path: &Path) -> String {
    let mut text = String::new();
    std::fs::File::open(path)
        .unwrap()
        .read_to_string(&mut text)
        .unwrap();
    text
}

/// Files that appeared since `before` (stale files of older, killed runs may be
/// cleaned meanwhile; they are not this test's).
fn new_files(before: &[PathBuf]) -> Vec<PathBuf> {
    iceoryx2_files()
        .into_iter()
        .filter(|f| !before.contains(f))
        .collect()
}

fn check_clean_stream(metrics: &Value) {
    assert_eq!(metrics["corrupt_transitions"], 0, "{metrics}");
    assert_eq!(metrics["order_violations"], 0, "{metrics}");
    for actor in ["0", "1"] {
        assert!(
            metrics["transitions_per_actor"][actor]
                .as_u64()
                .unwrap_or(0)
                > 0,
            "actor {actor} sent nothing: {metrics}"
        );
    }
}

#[test]
fn runtime_scenarios() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 1);
    let files_before = iceoryx2_files();

    // 1. A budgeted run: intact, ordered transitions from both actors; actors act
    //    with published weights; the learner checkpoints; nothing is left behind.
    let run1 = tmp.path().join("run1");
    let log1 = tmp.path().join("run1.log");
    let mut child = train(&pretrained, &run1, 400, &log1);
    let status = wait_exit(&mut child.0, Duration::from_secs(240));
    assert!(status.success(), "{}", read(&log1));
    let metrics = last_metrics(&run1).expect("metrics");
    check_clean_stream(&metrics);
    for actor in ["0", "1"] {
        assert!(
            metrics["policy_version_per_actor"][actor].as_u64().unwrap() >= 2,
            "actor {actor} never swapped weights in: {metrics}"
        );
    }
    let state: Value =
        serde_json::from_str(&read(&run1.join("checkpoints/resume/state.json"))).unwrap();
    assert!(state["counters"]["macro_decisions"].as_u64().unwrap() >= 400);
    assert!(run1.join("checkpoints/policy.safetensors").is_file());
    assert_eq!(
        new_files(&files_before),
        Vec::<PathBuf>::new(),
        "a clean run left iceoryx2 files"
    );

    // 2. kill -9 of one actor mid-run: it is restarted, the learner keeps training
    //    and drops the unfinished episode; then Ctrl-C stops everything with 0.
    let run2 = tmp.path().join("run2");
    let log2 = tmp.path().join("run2.log");
    let mut child = train(&pretrained, &run2, 1_000_000, &log2);
    wait_until("the first metrics", Duration::from_secs(120), &log2, || {
        last_metrics(&run2).is_some_and(|m| m["macro_decisions"].as_u64() > Some(60))
    });
    // Control: pause holds the actors, resume lets them go on, evaluate runs
    // deterministic episodes that are not learnt from.
    let control = |verb: &[&str]| {
        let (output, stdout, stderr) = run(binary("himaq").arg("control").arg(&run2).args(verb));
        // Applied, not only sent: each actor confirms in its heartbeats.
        assert!(
            output.status.success() && stdout.contains("applied by 2 of 2 actor(s)"),
            "{verb:?}: {stdout}{stderr}"
        );
    };
    control(&["pause"]);
    std::thread::sleep(Duration::from_millis(1500));
    let paused_at = last_metrics(&run2).unwrap()["macro_decisions"]
        .as_u64()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(
        last_metrics(&run2).unwrap()["macro_decisions"]
            .as_u64()
            .unwrap(),
        paused_at,
        "paused actors went on"
    );
    control(&["resume"]);
    control(&["evaluate", "--episodes", "1"]);
    wait_until(
        "the evaluation episodes",
        Duration::from_secs(120),
        &log2,
        || {
            last_metrics(&run2).is_some_and(|m| {
                m["evaluation_episodes"].as_u64() >= Some(2)
                    && m["macro_decisions"].as_u64().unwrap() > paused_at
            })
        },
    );
    // A kill that lands between two episodes leaves none unfinished, so then the
    // actor is killed again (each kill is one more restart to survive).
    for generation in 1.. {
        let before = last_metrics(&run2).unwrap();
        kill_actor_0(&run2, &log2, generation);
        // Going on: both the other actor and the restarted one send transitions
        // (the restarted one's first shows the learner its predecessor's end).
        // Up to a subscriber buffer of the killed one's (the learner's buffer of
        // 128, `himaq_common::transport::TRANSITION_BUFFER`) may still be
        // counted after the kill.
        let sent_by_0 = |m: &Value| m["transitions_per_actor"]["0"].as_u64().unwrap_or(0);
        let backlog = 128;
        wait_until("training to go on", Duration::from_secs(120), &log2, || {
            last_metrics(&run2).is_some_and(|m| {
                m["macro_decisions"].as_u64() > before["macro_decisions"].as_u64().map(|d| d + 60)
                    && sent_by_0(&m) > sent_by_0(&before) + backlog + 20
            })
        });
        if last_metrics(&run2).unwrap()["dropped_episodes"].as_u64() >= Some(1) {
            break;
        }
        eprintln!("kill {generation} fell between two episodes: killing again");
        assert!(
            generation < 3,
            "no unfinished episode dropped after {generation} kills\n{}",
            read(&log2)
        );
    }
    // SAFETY: our child.
    unsafe { libc::kill(child.0.id() as i32, libc::SIGINT) };
    let status = wait_exit(&mut child.0, Duration::from_secs(90));
    assert!(status.success(), "Ctrl-C exit: {status}\n{}", read(&log2));
    check_clean_stream(&last_metrics(&run2).unwrap());
    assert!(
        run2.join("checkpoints/resume/state.json").is_file(),
        "no checkpoint after Ctrl-C"
    );
    assert_eq!(
        new_files(&files_before),
        Vec::<PathBuf>::new(),
        "Ctrl-C left iceoryx2 files"
    );

    // 3. kill -9 of the learner, twice: each time it is restarted from its last
    //    checkpoint while the actors go on; the run reaches its budget with
    //    counters and replay as the checkpoints left them, nothing counted twice.
    let run5 = tmp.path().join("run5");
    let log5 = tmp.path().join("run5.log");
    let budget = 2_400;
    let mut child = train_with(
        &pretrained,
        &run5,
        budget,
        &log5,
        &["train.checkpoint_every_decisions=400"],
    );
    for kill in 1..=2 {
        let checkpoints = read(&log5).matches("checkpoint written").count();
        wait_until("a checkpoint", Duration::from_secs(120), &log5, || {
            read(&log5).matches("checkpoint written").count() > checkpoints
        });
        let learner = pids_of(&format!("himaq-learner --run-dir {}", run5.display()));
        assert_eq!(learner.len(), 1, "{learner:?}");
        // SAFETY: a pid of our own child's child.
        unsafe { libc::kill(learner[0], libc::SIGKILL) };
        wait_until(
            "the learner's restart",
            Duration::from_secs(60),
            &log5,
            || read(&log5).matches("resume=true").count() == kill,
        );
    }
    let status = wait_exit(&mut child.0, Duration::from_secs(240));
    let log = read(&log5);
    assert!(status.success(), "{log}");
    assert_eq!(
        log.matches("the learner crashed (signal: 9").count(),
        2,
        "{log}"
    );
    // Each new learner resumed with the replay its checkpoint held: every
    // decision made until then, once.
    for line in log.lines().filter(|l| l.contains("resumed at")) {
        let numbers: Vec<u64> = line
            .split(|c: char| !c.is_ascii_digit())
            .filter_map(|w| w.parse().ok())
            .collect();
        let (decisions, in_replay) = (numbers[numbers.len() - 4], numbers[numbers.len() - 1]);
        assert_eq!(decisions, in_replay, "{line}");
    }
    let metrics = last_metrics(&run5).unwrap();
    check_clean_stream(&metrics);
    assert!(
        metrics["macro_decisions"].as_u64().unwrap() >= budget,
        "{metrics}"
    );
    let state: Value =
        serde_json::from_str(&read(&run5.join("checkpoints/resume/state.json"))).unwrap();
    assert!(state["counters"]["macro_decisions"].as_u64().unwrap() >= budget);
    assert_eq!(
        new_files(&files_before),
        Vec::<PathBuf>::new(),
        "the killed learners left iceoryx2 files"
    );

    // 4. kill -9 of every process, then a new run starts and ends cleanly.
    let run3 = tmp.path().join("run3");
    let log3 = tmp.path().join("run3.log");
    let mut child = train(&pretrained, &run3, 1_000_000, &log3);
    wait_until("run 3 to train", Duration::from_secs(120), &log3, || {
        last_metrics(&run3).is_some_and(|m| m["macro_decisions"].as_u64() > Some(30))
    });
    for pid in pids_of(&format!("--run-dir {}", run3.display())) {
        // SAFETY: pids of our own run's processes.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    let _ = child.0.kill();
    let _ = child.0.wait();
    wait_until(
        "the killed run to be gone",
        Duration::from_secs(10),
        &log3,
        || pids_of(&format!("--run-dir {}", run3.display())).is_empty(),
    );
    let run4 = tmp.path().join("run4");
    let log4 = tmp.path().join("run4.log");
    let mut child = train(&pretrained, &run4, 200, &log4);
    let status = wait_exit(&mut child.0, Duration::from_secs(240));
    assert!(status.success(), "{}", read(&log4));
    check_clean_stream(&last_metrics(&run4).unwrap());
    assert_eq!(
        new_files(&files_before),
        Vec::<PathBuf>::new(),
        "stale files of the killed run remain"
    );
}
