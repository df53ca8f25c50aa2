//! `himaq demos inspect` and `himaq demos replay` on the real door demonstrations
//! (the copy in data/demos/, or HIMAQ_DEMOS) and on bad input.

use himaq_tests::{binary, door_demos, run};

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
