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
