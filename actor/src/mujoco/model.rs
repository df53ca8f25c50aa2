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
    Camera,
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
            ObjectKind::Camera => mj::mjtObj::mjOBJ_CAMERA,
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
            ObjectKind::Camera => "camera",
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

    /// `actuator_ctrlrange[i]` as (low, high).
    pub fn ctrl_range(&self, actuator: usize) -> (f64, f64) {
        let range = self.rows(self.raw().actuator_ctrlrange, self.nu(), 2);
        (range[2 * actuator], range[2 * actuator + 1])
    }

    /// Sets the first three gain and bias parameters of an actuator (how the
    /// Adroit envs turn position servos into the sensitivity DAPG used).
    pub fn set_gain_bias(&mut self, actuator: usize, gain: [f64; 3], bias: [f64; 3]) {
        let (nu, ngain, nbias) = (self.nu(), mj::mjNGAIN as usize, mj::mjNBIAS as usize);
        let raw = self.raw();
        let (gainprm, biasprm) = (raw.actuator_gainprm, raw.actuator_biasprm);
        self.rows_mut(gainprm, nu, ngain)[actuator * ngain..][..3].copy_from_slice(&gain);
        self.rows_mut(biasprm, nu, nbias)[actuator * nbias..][..3].copy_from_slice(&bias);
    }

    /// `body_pos[id]`, the body's position in its parent frame.
    pub fn body_pos_mut(&mut self, body: usize) -> &mut [f64] {
        let (ptr, n) = (self.raw().body_pos, self.raw().nbody as usize);
        &mut self.rows_mut(ptr, n, 3)[3 * body..][..3]
    }

    pub fn body_pos(&self, body: usize) -> [f64; 3] {
        let rows = self.rows(self.raw().body_pos, self.raw().nbody as usize, 3);
        [rows[3 * body], rows[3 * body + 1], rows[3 * body + 2]]
    }

    /// `body_quat[id]` (w, x, y, z).
    pub fn body_quat_mut(&mut self, body: usize) -> &mut [f64] {
        let (ptr, n) = (self.raw().body_quat, self.raw().nbody as usize);
        &mut self.rows_mut(ptr, n, 4)[4 * body..][..4]
    }

    pub fn body_quat(&self, body: usize) -> [f64; 4] {
        let rows = self.rows(self.raw().body_quat, self.raw().nbody as usize, 4);
        [
            rows[4 * body],
            rows[4 * body + 1],
            rows[4 * body + 2],
            rows[4 * body + 3],
        ]
    }

    /// `site_pos[id]`, the site's position in its body's frame.
    pub fn site_pos_mut(&mut self, site: usize) -> &mut [f64] {
        let (ptr, n) = (self.raw().site_pos, self.raw().nsite as usize);
        &mut self.rows_mut(ptr, n, 3)[3 * site..][..3]
    }

    pub fn site_pos(&self, site: usize) -> [f64; 3] {
        let rows = self.rows(self.raw().site_pos, self.raw().nsite as usize, 3);
        [rows[3 * site], rows[3 * site + 1], rows[3 * site + 2]]
    }

    /// Index of a joint's first coordinate in qpos.
    pub fn joint_qpos_addr(&self, joint: usize) -> usize {
        // SAFETY: jnt_qposadr holds njnt entries and joint ids come from id().
        unsafe { *self.raw().jnt_qposadr.add(joint) as usize }
    }

    /// Index of a sensor's first value in sensordata.
    pub fn sensor_addr(&self, sensor: usize) -> usize {
        // SAFETY: sensor_adr holds nsensor entries and sensor ids come from id().
        unsafe { *self.raw().sensor_adr.add(sensor) as usize }
    }

    /// A model array of `rows` x `cols` doubles as one slice.
    fn rows(&self, ptr: *const f64, rows: usize, cols: usize) -> &[f64] {
        // SAFETY: MuJoCo allocates each such array with rows * cols entries for
        // the model's lifetime.
        unsafe { std::slice::from_raw_parts(ptr, rows * cols) }
    }

    fn rows_mut(&mut self, ptr: *mut f64, rows: usize, cols: usize) -> &mut [f64] {
        // SAFETY: as in rows; &mut self gives exclusive access.
        unsafe { std::slice::from_raw_parts_mut(ptr, rows * cols) }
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
