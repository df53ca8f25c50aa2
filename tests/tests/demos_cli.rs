//! `himaq demos inspect` and `himaq demos replay` on the real door demonstrations
//! (the copy in data/demos/, or HIMAQ_DEMOS) and on bad input; `himaq demos
//! record` with DAPG's shipped policies on the three other tasks.

use himaq_tests::{binary, door_demos, reference_python_code, run};

/// The door demo file itself (`door_demos()` may name a folder of files by task).
fn door_file() -> std::path::PathBuf {
    let demos = door_demos();
    if demos.is_dir() {
        demos.join("door-v0_demos.pickle")
    } else {
        demos
    }
}
use serde_json::Value;

fn json_of(args: &[&str], demos: &std::path::Path) -> Value {
    let (output, stdout, stderr) = run(binary("himaq")
        .args(args)
        .arg("--demos")
        .arg(demos)
        .arg("--json"));
    assert!(output.status.success(), "{args:?}: {stderr}");
    serde_json::from_str(&stdout).unwrap()
}

#[test]
fn inspect_reports_the_door_demos() {
    let demos = door_demos();
    let report = json_of(&["demos", "inspect", "--task", "door"], &demos);
    assert_eq!(report["episodes"], 25);
    assert_eq!(report["steps"], 6729);
    assert_eq!(
        (report["length_min"].as_u64(), report["length_max"].as_u64()),
        (Some(223), Some(300))
    );
    assert_eq!(report["format"], "hand_dapg pickle");
    let outside = report["actions"]["fraction_outside_unit"].as_f64().unwrap();
    assert!((outside - 0.056).abs() < 0.001, "{outside}");
}

#[test]
fn replay_resimulates_and_rereplays_exactly() {
    let demos = door_demos();
    let out = tempfile::tempdir().unwrap();
    let written = out.path().join("door-resimulated.pickle");
    let (output, stdout, stderr) = run(binary("himaq")
        .args(["demos", "replay", "--task", "door", "--demos"])
        .arg(&demos)
        .arg("--write")
        .arg(&written));
    assert!(output.status.success(), "{stderr}");
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("demo ")).count(),
        25
    );
    assert_eq!(
        stdout.lines().last().unwrap(),
        "6/25 succeed (D4RL rule), 6/25 (final step)"
    );
    assert!(
        stdout.contains("recorded observations: 6/25 (D4RL rule)"),
        "{stdout}"
    );

    // Re-simulating the re-simulated demos reproduces their observations exactly.
    let again = json_of(&["demos", "replay", "--task", "door"], &written);
    assert_eq!(again["succeed_d4rl"], 6);
    for demo in again["demos"].as_array().unwrap() {
        assert_eq!(demo["max_obs_gap"].as_f64(), Some(0.0), "{demo}");
    }
}

#[test]
fn bad_demo_input_is_a_clear_error() {
    let (output, _, stderr) = run(binary("himaq").args([
        "demos",
        "inspect",
        "--task",
        "door",
        "--demos",
        "/nonexistent/door.pickle",
    ]));
    assert!(!output.status.success());
    assert!(
        stderr.contains("/nonexistent/door.pickle does not exist"),
        "{stderr}"
    );

    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("door-v0_demos.pickle");
    std::fs::write(&garbage, b"not a pickle at all").unwrap();
    let (output, _, stderr) = run(binary("himaq")
        .args(["demos", "replay", "--task", "door", "--demos"])
        .arg(&garbage));
    assert!(!output.status.success());
    assert!(
        stderr.contains("door-v0_demos.pickle is not a readable demonstration pickle"),
        "{stderr}"
    );

    // Door's demos given as pen's: the dimensions are checked.
    let (output, _, stderr) = run(binary("himaq")
        .args(["demos", "inspect", "--task", "pen", "--demos"])
        .arg(door_file()));
    assert!(!output.status.success());
    assert!(
        stderr.contains("episode 0") && stderr.contains("pen observations have 45"),
        "{stderr}"
    );
}

/// `himaq demos record --task T --episodes N [EXTRA...] --out FILE`.
fn record(
    task: &str,
    episodes: u32,
    out: &std::path::Path,
    extra: &[&str],
) -> (std::process::Output, String, String) {
    run(binary("himaq")
        .args([
            "demos",
            "record",
            "--task",
            task,
            "--episodes",
            &episodes.to_string(),
        ])
        .args(extra)
        .arg("--out")
        .arg(out))
}

/// `himaq demos replay` of `path`, checked to re-simulate every demo exactly.
fn replays_exactly(task: &str, path: &std::path::Path, what: &str) -> Value {
    let replayed = json_of(&["demos", "replay", "--task", task], path);
    for demo in replayed["demos"].as_array().unwrap() {
        assert_eq!(demo["max_obs_gap"].as_f64(), Some(0.0), "{what}: {demo}");
    }
    replayed
}

/// Recorded rollouts say they are a policy's, re-simulate exactly from their
/// initial states, and never overwrite a file unasked.
#[test]
fn record_writes_expert_demos_that_replay_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    for task in ["hammer", "pen", "relocate"] {
        let file = tmp.path().join(format!("{task}-v0_demos.pickle"));
        let (output, stdout, stderr) = record(
            task,
            3,
            &file,
            &["--seed", "5", "--noise", "0.05", "--json"],
        );
        assert!(output.status.success(), "{task}: {stderr}");
        let recorded: Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(recorded["kept"], 3, "{recorded}");

        let inspected = json_of(&["demos", "inspect", "--task", task], &file);
        let origin = inspected["origin"].as_str().unwrap();
        assert!(
            origin.starts_with("expert (DAPG policy): DAPG expert policy"),
            "{origin}"
        );
        assert!(origin.contains("N(0, 0.05^2) noise"), "{origin}");

        let replayed = replays_exactly(task, &file, task);
        assert_eq!(replayed["succeed_d4rl"], recorded["succeed_d4rl"], "{task}");
        assert_eq!(
            replayed["succeed_final"], recorded["succeed_final"],
            "{task}"
        );

        let (output, _, stderr) = record(task, 1, &file, &[]);
        assert!(!output.status.success());
        assert!(stderr.contains("pass --force to replace it"), "{stderr}");
    }
    let (output, _, stderr) =
        run(binary("himaq").args(["demos", "record", "--task", "pen", "--noise=-1"]));
    assert!(!output.status.success());
    assert!(
        stderr.contains("--noise must be a finite standard deviation"),
        "{stderr}"
    );
}

/// Writes a hand_dapg-layout pickle (argv[1]) out again in D4RL v1's HDF5 layout
/// (argv[2]/<task>-human-v1.hdf5) and Minari's (argv[2]/D4RL/<task>/human-v2).
/// Every row of a state field repeats the episode's initial state: the readers
/// take each episode's first.
const TO_HDF5_LAYOUTS: &str = r#"
import os, pickle, sys, h5py, numpy as np
demos = pickle.load(open(sys.argv[1], "rb"))
task, out = sys.argv[3], sys.argv[2]
with h5py.File(f"{out}/{task}-human-v1.hdf5", "w") as f:
    ends = np.cumsum([len(d["actions"]) for d in demos]) - 1
    n = ends[-1] + 1
    for key in ("observations", "actions", "rewards"):
        f[key] = np.concatenate([d[key] for d in demos])
    f["terminals"] = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool); timeouts[ends] = True
    f["timeouts"] = timeouts
    for field in demos[0]["init_state_dict"]:
        f[f"infos/{field}"] = np.concatenate(
            [np.tile(d["init_state_dict"][field], (len(d["actions"]), 1)) for d in demos])
root = f"{out}/D4RL/{task}/human-v2/data"
os.makedirs(root)
with h5py.File(f"{root}/main_data.hdf5", "w") as f:
    for e, d in enumerate(demos):
        g, T = f.create_group(f"episode_{e}"), len(d["actions"])
        g["observations"] = np.concatenate([d["observations"], d["observations"][-1:]])
        g["actions"], g["rewards"] = d["actions"], d["rewards"]
        g["terminations"] = np.zeros(T, dtype=bool)
        g["truncations"] = np.eye(1, T, T - 1, dtype=bool)[0]
        for field, value in d["init_state_dict"].items():
            g[f"infos/state/{field}"] = np.tile(value, (T + 1, 1))
"#;

/// A human dataset of any task in D4RL's or Minari's layout works with the same
/// commands as door's pickle: each task's state fields are read, so its episodes
/// re-simulate exactly (small files made from recorded rollouts, per task).
#[test]
fn every_task_reads_from_d4rl_and_minari_layouts() {
    for task in ["door", "hammer", "pen", "relocate"] {
        let tmp = tempfile::tempdir().unwrap();
        let pickle = tmp.path().join("rollouts.pickle");
        let (output, _, stderr) = record(task, 2, &pickle, &[]);
        assert!(output.status.success(), "{task}: {stderr}");
        let converted = reference_python_code(TO_HDF5_LAYOUTS)
            .arg(&pickle)
            .arg(tmp.path())
            .arg(task)
            .output()
            .unwrap();
        assert!(
            converted.status.success(),
            "{}",
            String::from_utf8_lossy(&converted.stderr)
        );
        let d4rl = tmp.path().join(format!("{task}-human-v1.hdf5"));
        let minari = tmp.path().join(format!("D4RL/{task}/human-v2"));
        for (path, format) in [(&d4rl, "D4RL v1 HDF5"), (&minari, "Minari dataset")] {
            let inspected = json_of(&["demos", "inspect", "--task", task], path);
            assert_eq!(inspected["format"], format, "{task}");
            assert_eq!(inspected["episodes"], 2, "{task} {format}");
            replays_exactly(task, path, &format!("{task} {format}"));
        }
        // The folder lookup finds them by task name, as it does door's pickle.
        let found = json_of(&["demos", "inspect", "--task", task], tmp.path());
        assert_eq!(found["format"], "D4RL v1 HDF5", "{task}");
    }
}
