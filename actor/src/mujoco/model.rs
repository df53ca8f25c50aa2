//! An owned `mjModel`.

use std::ffi::{CStr, CString};
use std::path::Path;
use std::ptr::NonNull;

use super::{bindings as mj, install_warning_handler, MujocoError};

/// A compiled MuJoCo model, freed on drop.
pub struct Model {
    raw: NonNull<mj::mjModel>,
    name: String,
}

// SAFETY: an mjModel is plain memory owned by this value; MuJoCo keeps no
// thread-local state tied to it.
unsafe impl Send for Model {}

/// The kinds of named objects the envs look up.
#[derive(Debug, Clone, Copy)]
pub enum ObjectKind {
    Body,
    Joint,
    Site,
    Actuator,
    Sensor,
    Geom,
}

impl ObjectKind {
    fn raw(self) -> mj::mjtObj {
        match self {
            ObjectKind::Body => mj::mjtObj::mjOBJ_BODY,
            ObjectKind::Joint => mj::mjtObj::mjOBJ_JOINT,
            ObjectKind::Site => mj::mjtObj::mjOBJ_SITE,
            ObjectKind::Actuator => mj::mjtObj::mjOBJ_ACTUATOR,
            ObjectKind::Sensor => mj::mjtObj::mjOBJ_SENSOR,
            ObjectKind::Geom => mj::mjtObj::mjOBJ_GEOM,
        }
    }

    fn name(self) -> &'static str {
        match self {
            ObjectKind::Body => "body",
            ObjectKind::Joint => "joint",
            ObjectKind::Site => "site",
            ObjectKind::Actuator => "actuator",
            ObjectKind::Sensor => "sensor",
            ObjectKind::Geom => "geom",
        }
    }
}

impl Model {
    /// Loads and compiles an MJCF file.
    pub fn from_xml(path: &Path) -> Result<Self, MujocoError> {
        install_warning_handler();
        let display = path.display().to_string();
        let c_path =
            CString::new(display.clone()).map_err(|_| MujocoError::BadPath(display.clone()))?;
        let mut error = [0 as std::os::raw::c_char; 1024];
        // SAFETY: c_path is NUL-terminated, error is a writable buffer of the size given.
        let raw = unsafe {
            mj::mj_loadXML(
                c_path.as_ptr(),
                std::ptr::null(),
                error.as_mut_ptr(),
                error.len() as i32,
            )
        };
        let raw = NonNull::new(raw).ok_or_else(|| MujocoError::Load {
            path: display.clone(),
            // SAFETY: MuJoCo NUL-terminates the error message within the buffer.
            message: unsafe { CStr::from_ptr(error.as_ptr()) }
                .to_string_lossy()
                .into_owned(),
        })?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or(display);
        Ok(Self { raw, name })
    }

    pub fn raw(&self) -> &mj::mjModel {
        // SAFETY: raw is a live model owned by self.
        unsafe { self.raw.as_ref() }
    }

    /// Mutable access to the model's fields (envs override gains and move bodies).
    pub fn raw_mut(&mut self) -> &mut mj::mjModel {
        // SAFETY: raw is a live model owned exclusively by self.
        unsafe { self.raw.as_mut() }
    }

    pub(super) fn as_ptr(&self) -> *const mj::mjModel {
        self.raw.as_ptr()
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn nq(&self) -> usize {
        self.raw().nq as usize
    }

    pub fn nv(&self) -> usize {
        self.raw().nv as usize
    }

    pub fn nu(&self) -> usize {
        self.raw().nu as usize
    }

    /// The simulation timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }

    /// The id of a named object, or an error naming the model, kind and name.
    pub fn id(&self, kind: ObjectKind, name: &str) -> Result<usize, MujocoError> {
        let unknown = || MujocoError::UnknownName {
            model: self.name.clone(),
            kind: kind.name(),
            name: name.to_string(),
        };
        let c_name = CString::new(name).map_err(|_| unknown())?;
        // SAFETY: the model is live and c_name NUL-terminated.
        let id = unsafe { mj::mj_name2id(self.as_ptr(), kind.raw() as i32, c_name.as_ptr()) };
        usize::try_from(id).map_err(|_| unknown())
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("name", &self.name)
            .field("nq", &self.nq())
            .field("nu", &self.nu())
            .finish()
    }
}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: raw came from mj_loadXML and is freed exactly once.
        unsafe { mj::mj_deleteModel(self.raw.as_ptr()) }
    }
}
