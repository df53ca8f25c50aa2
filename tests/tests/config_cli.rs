//! `himaq config show`: resolution, overrides and errors through the real binary.

use himaq_tests::{binary, repo_root, run};

#[test]
fn show_prints_defaults_as_toml() {
    let (output, stdout, stderr) =
        run(binary("himaq").args(["config", "show", "--kind", "pretrain"]));
    assert!(output.status.success(), "{stderr}");
    let table: toml_like::Table = toml_like::parse(&stdout);
    assert_eq!(table.get("codebook.k").map(String::as_str), Some("16"));
    assert_eq!(table.get("codebook.alpha").map(String::as_str), Some("4"));
    assert_eq!(table.get("run.task").map(String::as_str), Some("\"door\""));
}

#[test]
fn file_then_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("sac.toml");
    std::fs::write(
        &file,
        "[codebook]\nhorizon = 8\nk = 8\nalpha = 2\n[train]\nalgo = \"sac\"\n",
    )
    .unwrap();
    let (output, stdout, stderr) = run(binary("himaq")
        .args(["config", "show", "--config"])
        .arg(&file)
        .args(["--set", "run.seed=100"]));
    assert!(output.status.success(), "{stderr}");
    let table = toml_like::parse(&stdout);
    assert_eq!(table.get("codebook.horizon").map(String::as_str), Some("8"));
    assert_eq!(table.get("train.algo").map(String::as_str), Some("\"sac\""));
    assert_eq!(table.get("run.seed").map(String::as_str), Some("100"));
}

#[test]
fn bad_values_exit_non_zero_naming_the_key() {
    for (set, expect) in [
        ("codebook.alpha=0", "codebook.alpha"),
        ("runtime.actors=-1", "runtime.actors"),
        ("train.gamma=1.5", "train.gamma"),
        ("log.filter=[[[", "log.filter"),
        ("codebok.k=3", "codebok"),
    ] {
        let (output, _, stderr) = run(binary("himaq").args(["config", "show", "--set", set]));
        assert!(!output.status.success(), "{set} was accepted");
        assert!(stderr.contains(expect), "{set}: {stderr}");
    }
}

#[test]
fn shipped_config_files_resolve() {
    for kind in ["pretrain", "train"] {
        let file = repo_root().join(format!("configs/{kind}.toml"));
        let (output, _, stderr) = run(binary("himaq")
            .args(["config", "show", "--kind", kind, "--config"])
            .arg(&file));
        assert!(output.status.success(), "{kind}: {stderr}");
    }
}

/// A flat reading of `[section]` / `key = value` lines, enough to check printed TOML.
mod toml_like {
    pub type Table = std::collections::HashMap<String, String>;

    pub fn parse(text: &str) -> Table {
        let mut section = String::new();
        let mut table = Table::new();
        for line in text.lines().map(str::trim) {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
            } else if let Some((key, value)) = line.split_once(" = ") {
                table.insert(format!("{section}.{key}"), value.to_string());
            }
        }
        table
    }
}

/// The processes `himaq train` starts fail on one line naming the process and the
/// cause, not Rust's multi-line `Debug` form that repeats every cause.
#[test]
fn a_process_without_its_run_folder_fails_on_one_line() {
    let missing = tempfile::tempdir().unwrap().path().join("no-such-run");
    let run_dir = missing.to_str().unwrap();
    for (bin, args, process) in [
        (
            "himaq-learner",
            vec!["--run-dir", run_dir, "--run-id", "r"],
            "learner",
        ),
        (
            "himaq-actor",
            vec!["--run-dir", run_dir, "--run-id", "r", "--actor-id", "3"],
            "actor 3",
        ),
        (
            "himaq-bridge",
            vec!["learner", "--run-dir", run_dir, "--run-id", "r"],
            "bridge (learner side)",
        ),
    ] {
        let (output, _, stderr) = run(binary(bin).args(&args));
        assert_eq!(output.status.code(), Some(1), "{bin}: {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{bin}: {stderr}");
        assert!(
            lines[0].starts_with(&format!("error: {process} stopped: ")),
            "{bin}: {stderr}"
        );
        assert!(lines[0].contains("config.toml"), "{bin}: {stderr}");
        assert!(!stderr.contains("Caused by"), "{bin}: {stderr}");
    }
}
