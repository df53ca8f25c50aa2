//! The Python reference implementations that parity tests and benchmarks compare
//! against (installed by set-up into its venv). Never used by training.

use std::path::{Path, PathBuf};

/// The Python interpreter holding the reference implementations (gymnasium-robotics,
/// fastdtw, POT) that parity tests and benchmarks compare against:
/// `HIMAQ_REFERENCE_PYTHON`, else the set-up cache's venv. Never used by training.
pub fn reference_python() -> PathBuf {
    std::env::var_os("HIMAQ_REFERENCE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("HIMAQ_DEFAULT_REFERENCE_PYTHON")))
}

/// A script of `scripts/reference/`, by file name.
pub fn reference_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scripts/reference")
        .join(name)
}

/// The Python interpreter of the optional PyTorch reference venv (4.7 GB, installed
/// only by `scripts/setup.sh --with-torch-reference`), for `himaq bench codebook`:
/// `HIMAQ_TORCH_PYTHON`, else `venv-torch` beside the reference venv.
pub fn torch_python() -> PathBuf {
    std::env::var_os("HIMAQ_TORCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let venv_python = PathBuf::from(env!("HIMAQ_DEFAULT_REFERENCE_PYTHON"));
            let cache = venv_python
                .ancestors()
                .nth(3)
                .map(Path::to_path_buf)
                .unwrap_or_default();
            cache.join("venv-torch/bin/python")
        })
}

/// [`torch_python`] when it can import torch; else None, said on stderr (for
/// parity tests that skip, saying why, where the optional venv is absent).
pub fn torch_python_if_installed() -> Option<PathBuf> {
    let python = torch_python();
    let works = std::process::Command::new(&python)
        .args(["-c", "import torch"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !works {
        eprintln!(
            "skipping: no PyTorch reference at {} (scripts/setup.sh --with-torch-reference installs it)",
            python.display()
        );
    }
    works.then_some(python)
}

/// Runs a reference script with `input` on stdin; returns its stdout as JSON.
pub fn run_script(name: &str, input: &str) -> Result<serde_json::Value, String> {
    run_script_in(&reference_python(), name, input)
}

/// [`run_script`] in another interpreter (e.g. [`torch_python`]).
pub fn run_script_in(python: &Path, name: &str, input: &str) -> Result<serde_json::Value, String> {
    use std::io::Write;
    let mut child = std::process::Command::new(python)
        .arg(reference_script(name))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| {
            format!(
                "cannot start {}: {e} (scripts/setup.sh installs it)",
                python.display()
            )
        })?;
    child
        .stdin
        .take()
        .expect("piped")
        .write_all(input.as_bytes())
        .map_err(|e| e.to_string())?;
    let out = child.wait_with_output().map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!(
            "{name} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("{name} printed no JSON: {e}"))
}

/// A command running `code` (Python source) in the reference interpreter, with
/// warnings off; the caller adds arguments.
pub fn python_code(code: &str) -> std::process::Command {
    let mut cmd = std::process::Command::new(reference_python());
    cmd.args(["-W", "ignore", "-c", code]);
    cmd
}
