//! Where the Adroit MJCF models are found.

use std::path::{Path, PathBuf};

use himaq_common::Task;

#[derive(Debug, thiserror::Error)]
pub enum AssetsError {
    #[error("the Adroit models folder {path} does not exist (from {origin})")]
    Missing { path: PathBuf, origin: &'static str },
    #[error("the Adroit models folder {path} lacks {file}")]
    Incomplete { path: PathBuf, file: String },
}

/// Finds the models folder: `explicit` (config `data.assets`), else `HIMAQ_ASSETS`,
/// else the folder set-up installed when this binary was built. Checks that the
/// four task models and the shared meshes are there.
pub fn locate(explicit: Option<&Path>) -> Result<PathBuf, AssetsError> {
    let (path, origin) = match (explicit, std::env::var_os("HIMAQ_ASSETS")) {
        (Some(path), _) => (path.to_path_buf(), "config data.assets"),
        (None, Some(path)) => (PathBuf::from(path), "HIMAQ_ASSETS"),
        (None, None) => (
            PathBuf::from(env!("HIMAQ_DEFAULT_ASSETS")),
            "the set-up cache",
        ),
    };
    if !path.is_dir() {
        return Err(AssetsError::Missing { path, origin });
    }
    let required = Task::ALL.iter().map(|task| task.model_file()).chain([
        "adroit_model.xml".to_string(),
        "adroit_assets.xml".to_string(),
        "resources/meshes".to_string(),
    ]);
    for file in required {
        if !path.join(&file).exists() {
            return Err(AssetsError::Incomplete { path, file });
        }
    }
    Ok(path)
}
