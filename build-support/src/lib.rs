//! Helpers for the build scripts of the crates that link libtorch or MuJoCo.
//!
//! `scripts/setup.sh` installs the native libraries into a cache outside the
//! repository and links it as `.himaq-deps`; `.cargo/config.toml` turns that link
//! into the `LIBTORCH`, `HIMAQ_MUJOCO_DIR`, `HIMAQ_ASSETS_DIR` and `HIMAQ_VENV_DIR` variables seen
//! here. Neither torch-sys nor a plain `-l` records where a library lives, so
//! every binary and test gets an rpath to the resolved (canonical) folders: they
//! then run with no variable set, from any working directory.

use std::path::{Path, PathBuf};

/// Which libtorch set-up installed: its `ROUTE` file says (`scripts/setup.sh
/// --cpu | --cuda`); a cache made before the CUDA route has none and is CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorchRoute {
    Cpu,
    Cuda,
}

impl TorchRoute {
    pub fn name(self) -> &'static str {
        match self {
            TorchRoute::Cpu => "cpu",
            TorchRoute::Cuda => "cuda",
        }
    }
}

/// Where set-up installs things, as the build sees it.
pub struct NativeDeps {
    pub libtorch_lib: PathBuf,
    pub torch_route: TorchRoute,
    pub mujoco_dir: PathBuf,
    pub assets_dir: PathBuf,
    /// The Python venv with the reference implementations (tests and benches only).
    pub venv_dir: PathBuf,
}

impl NativeDeps {
    /// Reads the locations from the environment; panics (the build's only way to
    /// report) with the set-up command to run when one is missing.
    pub fn from_env() -> Self {
        let libtorch = required_dir("LIBTORCH");
        Self {
            libtorch_lib: libtorch.join("lib"),
            // Through set-up's link, not the canonical folder: a switch of
            // route changes the file seen there.
            torch_route: read_torch_route(Path::new(
                &std::env::var_os("LIBTORCH").expect("checked by required_dir"),
            )),
            mujoco_dir: required_dir("HIMAQ_MUJOCO_DIR"),
            assets_dir: required_dir("HIMAQ_ASSETS_DIR"),
            venv_dir: required_dir("HIMAQ_VENV_DIR"),
        }
    }

    /// Embeds rpaths to libtorch and MuJoCo into this package's binaries, tests,
    /// examples and benches, and sets `HIMAQ_TORCH_ROUTE` (`cpu` or `cuda`) for
    /// the crate. On the CUDA route libtorch_cuda is linked even though no
    /// symbol of it is used: its static initialisers register CUDA with
    /// libtorch, and the default `--as-needed` would drop it (torch-sys links it
    /// plainly).
    pub fn emit_rpaths(&self) {
        for dir in [&self.libtorch_lib, &self.mujoco_dir.join("lib")] {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
        }
        if self.torch_route == TorchRoute::Cuda {
            println!(
                "cargo:rustc-link-arg=-Wl,--push-state,--no-as-needed,-ltorch_cuda,--pop-state"
            );
        }
        println!(
            "cargo:rustc-env=HIMAQ_TORCH_ROUTE={}",
            self.torch_route.name()
        );
    }

    /// Links libmujoco (only the crate holding the FFI calls this; the link
    /// propagates to everything that depends on it).
    pub fn link_mujoco(&self) {
        println!(
            "cargo:rustc-link-search=native={}",
            self.mujoco_dir.join("lib").display()
        );
        println!("cargo:rustc-link-lib=dylib=mujoco");
    }
}

fn required_dir(var: &str) -> PathBuf {
    println!("cargo:rerun-if-env-changed={var}");
    let value = std::env::var_os(var).unwrap_or_else(|| {
        panic!("{var} is not set: run scripts/setup.sh, which installs the native libraries and links them for .cargo/config.toml")
    });
    canonical(Path::new(&value), var)
}

/// Reads `<libtorch>/ROUTE` and asks to be rerun when it changes: set-up
/// touches it when it switches the route, so binaries are relinked against
/// the new one.
fn read_torch_route(libtorch: &Path) -> TorchRoute {
    let file = libtorch.join("ROUTE");
    println!("cargo:rerun-if-changed={}", file.display());
    match std::fs::read_to_string(&file) {
        Ok(text) if text.trim() == "cuda" => TorchRoute::Cuda,
        Ok(text) if text.trim() == "cpu" => TorchRoute::Cpu,
        Ok(text) => panic!(
            "{} says '{}', not cpu or cuda: run scripts/setup.sh --cpu or --cuda",
            file.display(),
            text.trim()
        ),
        Err(_) => TorchRoute::Cpu,
    }
}

fn canonical(path: &Path, var: &str) -> PathBuf {
    path.canonicalize().unwrap_or_else(|err| {
        panic!(
            "{var}={} does not exist ({err}): run scripts/setup.sh",
            path.display()
        )
    })
}

/// Sets `HIMAQ_GIT_REVISION` for the crate being built: the checkout's commit,
/// with `-dirty` when tracked files differ from it, or `unknown` outside a git
/// checkout. Run folders record it, so that archived results name the code
/// that produced them.
pub fn emit_git_revision() {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let revision = match git(&["rev-parse", "--short=12", "HEAD"]) {
        Some(commit) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{commit}-dirty")
            } else {
                commit
            }
        }
        None => "unknown".to_string(),
    };
    println!("cargo:rustc-env=HIMAQ_GIT_REVISION={revision}");
    if let Some(dir) = git(&["rev-parse", "--git-dir"]) {
        println!("cargo:rerun-if-changed={dir}/HEAD");
        println!("cargo:rerun-if-changed={dir}/index");
    }
}
