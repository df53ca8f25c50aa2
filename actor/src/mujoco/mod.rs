//! A small safe layer over the MuJoCo 4.0.1 C library.
//!
//! [`bindings`] is bindgen's output, checked in (`scripts/gen-mujoco-bindings.sh`
//! regenerates it), so builds need no libclang. Everything else here owns what it
//! allocates and frees it on drop; load errors carry MuJoCo's own message.

#[allow(clippy::all, rustdoc::all)]
pub mod bindings;

mod model;
pub mod render;
mod simulation;

use std::ffi::CStr;
use std::sync::Once;

pub use model::{Model, ObjectKind};
pub use simulation::Simulation;

/// The MuJoCo version these bindings were generated from (`mjVERSION_HEADER`).
pub const HEADER_VERSION: i32 = bindings::mjVERSION_HEADER as i32;

#[derive(Debug, thiserror::Error)]
pub enum MujocoError {
    #[error("libmujoco is version {library}, but HiMAQ was built against the {header} headers")]
    VersionMismatch { library: String, header: String },
    #[error("MuJoCo could not load {path}: {message}")]
    Load { path: String, message: String },
    #[error("model path {0} contains a NUL byte")]
    BadPath(String),
    #[error("{model} has no {kind} named `{name}`")]
    UnknownName {
        model: String,
        kind: &'static str,
        name: String,
    },
}

fn format_version(version: i32) -> String {
    // 4000001 -> 4.0.1 (major * 1_000_000 + minor * 1_000 + patch)
    format!(
        "{}.{}.{}",
        version / 1_000_000,
        version / 1_000 % 1_000,
        version % 1_000
    )
}

/// Checks that the loaded library is the version the bindings describe; returns
/// its version string. Called at start-up by every process that steps MuJoCo.
pub fn check_version() -> Result<String, MujocoError> {
    install_warning_handler();
    // SAFETY: mj_version takes no arguments and only reads a constant.
    let library = unsafe { bindings::mj_version() };
    if library != HEADER_VERSION {
        return Err(MujocoError::VersionMismatch {
            library: format_version(library),
            header: format_version(HEADER_VERSION),
        });
    }
    // SAFETY: mj_versionString returns a static NUL-terminated string.
    let text = unsafe { CStr::from_ptr(bindings::mj_versionString()) };
    Ok(format!("MuJoCo {}", text.to_string_lossy()))
}

/// MuJoCo prints warnings to stdout by default, which would corrupt `--json`
/// output; route them to the log. Instability is detected separately from the
/// per-data warning counters.
fn install_warning_handler() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        unsafe extern "C" fn log_warning(message: *const std::os::raw::c_char) {
            // SAFETY: MuJoCo passes a NUL-terminated message.
            let text = unsafe { CStr::from_ptr(message) }.to_string_lossy();
            tracing::debug!(target: "mujoco", "{text}");
        }
        // SAFETY: the handler is a plain function pointer valid for the whole
        // program; it is set once, before any model is loaded by this crate.
        unsafe { bindings::mju_user_warning = Some(log_warning) };
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_matches_headers() {
        assert_eq!(check_version().unwrap(), "MuJoCo 4.0.1");
        assert_eq!(format_version(4_000_001), "4.0.1");
    }
}

#[cfg(test)]
mod model_tests {
    use super::*;
    use crate::assets;
    use himaq_common::Task;

    #[test]
    fn the_four_adroit_models_load_with_their_dimensions() {
        let dir = assets::locate(None).unwrap();
        for task in Task::ALL {
            let model = Model::from_xml(&dir.join(task.model_file())).unwrap();
            assert_eq!(model.nu(), task.act_dim(), "{task}");
            assert_eq!(model.timestep(), 0.002, "{task}");
        }
    }

    #[test]
    fn load_errors_carry_mujocos_message() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.xml");
        std::fs::write(
            &path,
            "<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>",
        )
        .unwrap();
        let err = Model::from_xml(&path).unwrap_err().to_string();
        assert!(
            err.contains("broken.xml") && err.contains("nonsense"),
            "{err}"
        );
        let missing = Model::from_xml(std::path::Path::new("/nonexistent.xml")).unwrap_err();
        assert!(missing.to_string().contains("/nonexistent.xml"));
    }

    #[test]
    fn unknown_names_fail_clearly() {
        let dir = assets::locate(None).unwrap();
        let model = Model::from_xml(&dir.join(Task::Door.model_file())).unwrap();
        assert!(model.id(ObjectKind::Site, "S_handle").is_ok());
        let err = model
            .id(ObjectKind::Body, "no_such_body")
            .unwrap_err()
            .to_string();
        assert_eq!(err, "adroit_door.xml has no body named `no_such_body`");
    }

    #[test]
    fn simulation_steps_and_resets() {
        let dir = assets::locate(None).unwrap();
        let mut sim = Simulation::new(Model::from_xml(&dir.join(Task::Door.model_file())).unwrap());
        sim.ctrl_mut().fill(0.5);
        for _ in 0..5 {
            sim.step();
        }
        assert!((sim.time() - 0.01).abs() < 1e-12);
        assert!(sim.qvel().iter().any(|v| *v != 0.0));
        sim.reset();
        assert_eq!(sim.time(), 0.0);
        assert!(sim.qvel().iter().all(|v| *v == 0.0));
    }
}
