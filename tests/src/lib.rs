//! Helpers for the integration tests: finding the built binaries and running them.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// The folder holding the workspace's binaries for the profile the tests were
/// built with (`target/<profile>/`, the parent of the test's `deps/` folder).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps/<test>")
        .to_path_buf()
}

/// A command for one of the workspace's binaries (`himaq`, `himaq-actor`, ...).
/// The test command builds the binaries before the tests run.
pub fn binary(name: &str) -> Command {
    let path = bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --release --workspace --bins` first (scripts/test.sh does)",
        path.display()
    );
    Command::new(path)
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `cmd`, returning its output with stdout and stderr as text for messages.
pub fn run(cmd: &mut Command) -> (Output, String, String) {
    let output = cmd.output().expect("binary runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    (output, stdout, stderr)
}

/// `himaq eval RUN --episodes 2 --random-episodes 2 --json EXTRA`, which must
/// succeed: its JSON and its log.
pub fn eval_two_episodes(run_dir: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let (output, stdout, stderr) = run(binary("himaq")
        .arg("eval")
        .arg(run_dir)
        .args(["--episodes", "2", "--random-episodes", "2", "--json"])
        .args(extra));
    assert!(output.status.success(), "{stderr}");
    let json = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("not JSON ({err}): {stdout}\n{stderr}"));
    (json, stderr)
}

/// `himaq report RUNS --out OUT`, which must succeed; its report.md.
pub fn report_markdown(runs: &[&Path], out: &Path) -> String {
    let (output, _, stderr) = run(binary("himaq")
        .arg("report")
        .args(runs)
        .arg("--out")
        .arg(out));
    assert!(output.status.success(), "{stderr}");
    std::fs::read_to_string(out.join("report.md")).unwrap()
}

/// A command running `code` (Python source) in the reference interpreter
/// (`HIMAQ_REFERENCE_PYTHON`, else set-up's venv, as `himaq_common::reference`
/// finds it), with warnings off; the caller adds arguments.
pub fn reference_python_code(code: &str) -> Command {
    let python = std::env::var_os("HIMAQ_REFERENCE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("HIMAQ_DEFAULT_REFERENCE_PYTHON")));
    let mut cmd = Command::new(python);
    cmd.args(["-W", "ignore", "-c", code]);
    cmd
}

/// The real door demonstrations: `HIMAQ_DEMOS` when set, else the file the
/// repository ships (`data/demos/door-v0_demos.pickle`). A test that needs them
/// fails, naming the path, when they are missing; it never skips.
pub fn door_demos() -> PathBuf {
    let path = std::env::var_os("HIMAQ_DEMOS")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("data/demos/door-v0_demos.pickle"));
    assert!(
        path.exists(),
        "the real door demonstrations are needed and {} is missing (the repository ships them in data/demos/; HIMAQ_DEMOS may name another file or folder)",
        path.display()
    );
    path
}

/// `himaq pretrain` on door with small networks (32 hidden, 16 latent, float32):
/// enough to check pipelines, not to learn codebooks. Returns its stdout.
pub fn pretrain_small(demos: &Path, out: &Path, levels: u8, seed: u64, epochs: usize) -> String {
    pretrain_small_logged(demos, out, levels, seed, epochs).0
}

/// [`pretrain_small`], also returning its stderr (the log).
pub fn pretrain_small_logged(
    demos: &Path,
    out: &Path,
    levels: u8,
    seed: u64,
    epochs: usize,
) -> (String, String) {
    pretrain_small_task("door", demos, out, levels, seed, epochs)
}

/// [`pretrain_small_logged`] on any task: (stdout, stderr).
pub fn pretrain_small_task(
    task: &str,
    demos: &Path,
    out: &Path,
    levels: u8,
    seed: u64,
    epochs: usize,
) -> (String, String) {
    let (output, stdout, stderr) = run(binary("himaq")
        .args([
            "pretrain",
            "--task",
            task,
            "--levels",
            &levels.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .args(["--epochs", &epochs.to_string(), "--demos"])
        .arg(demos)
        .arg("--out")
        .arg(out)
        .args([
            "--set",
            "codebook.hidden_dim=32",
            "--set",
            "codebook.latent_dim=16",
            "--set",
            "codebook.precision=float32",
        ]));
    assert!(output.status.success(), "{stderr}");
    (stdout, stderr)
}

/// A process stopped when the test ends, also on a failed assertion: SIGINT
/// (a clean stop), then SIGKILL after 20 s, so no run outlives its test.
pub struct StopOnDrop(pub Child);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            // SAFETY: our own child.
            unsafe { libc::kill(self.0.id() as i32, libc::SIGINT) };
            let deadline = Instant::now() + Duration::from_secs(20);
            while self.0.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Waits for `child` to exit; past `timeout` fails, with `context()` (say, the
/// process's log) in the message.
pub fn wait_exit_or(
    child: &mut Child,
    timeout: Duration,
    context: impl Fn() -> String,
) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("waiting on a child") {
            return status;
        }
        assert!(
            start.elapsed() < timeout,
            "process did not exit in {timeout:?}\n{}",
            context()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The pids of processes whose command line matches `pattern` (`pgrep -f`).
pub fn pids_of(pattern: &str) -> Vec<i32> {
    let out = Command::new("pgrep")
        .args(["-f", pattern])
        .output()
        .expect("pgrep runs");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect()
}
