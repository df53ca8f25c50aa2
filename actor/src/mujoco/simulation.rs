//! A model with its `mjData`: the unit an env steps.

use std::ptr::NonNull;

use super::{bindings as mj, Model};

/// Owns a model and one data block made for it, so the two can never be mixed up
/// and the data is freed before the model.
pub struct Simulation {
    data: NonNull<mj::mjData>,
    model: Model,
}

// SAFETY: both blocks are plain memory owned by this value.
unsafe impl Send for Simulation {}

impl Simulation {
    pub fn new(model: Model) -> Self {
        // SAFETY: the model is live; mj_makeData allocates data sized for it.
        let data = unsafe { mj::mj_makeData(model.as_ptr()) };
        let data = NonNull::new(data).expect("mj_makeData failed: out of memory");
        Self { data, model }
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    pub fn model_mut(&mut self) -> &mut Model {
        &mut self.model
    }

    pub fn data(&self) -> &mj::mjData {
        // SAFETY: data is live and owned by self.
        unsafe { self.data.as_ref() }
    }

    pub fn data_mut(&mut self) -> &mut mj::mjData {
        // SAFETY: data is live and owned exclusively by self.
        unsafe { self.data.as_mut() }
    }

    /// One physics step.
    pub fn step(&mut self) {
        // SAFETY: data was made for this model; both are live.
        unsafe { mj::mj_step(self.model.as_ptr(), self.data.as_ptr()) }
    }

    /// Recomputes derived quantities (positions, sensors) without advancing time.
    pub fn forward(&mut self) {
        // SAFETY: as in step.
        unsafe { mj::mj_forward(self.model.as_ptr(), self.data.as_ptr()) }
    }

    /// Resets the data to the model's defaults (qpos0, zero velocity, time 0).
    pub fn reset(&mut self) {
        // SAFETY: as in step.
        unsafe { mj::mj_resetData(self.model.as_ptr(), self.data.as_ptr()) }
    }

    pub fn qpos(&self) -> &[f64] {
        // SAFETY: qpos holds nq values for the data's lifetime.
        unsafe { std::slice::from_raw_parts(self.data().qpos, self.model.nq()) }
    }

    pub fn qpos_mut(&mut self) -> &mut [f64] {
        let nq = self.model.nq();
        // SAFETY: as in qpos, with exclusive access through &mut self.
        unsafe { std::slice::from_raw_parts_mut(self.data_mut().qpos, nq) }
    }

    pub fn qvel(&self) -> &[f64] {
        // SAFETY: qvel holds nv values.
        unsafe { std::slice::from_raw_parts(self.data().qvel, self.model.nv()) }
    }

    pub fn qvel_mut(&mut self) -> &mut [f64] {
        let nv = self.model.nv();
        // SAFETY: as in qvel.
        unsafe { std::slice::from_raw_parts_mut(self.data_mut().qvel, nv) }
    }

    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        let nu = self.model.nu();
        // SAFETY: ctrl holds nu values.
        unsafe { std::slice::from_raw_parts_mut(self.data_mut().ctrl, nu) }
    }

    pub fn qacc(&self) -> &[f64] {
        // SAFETY: qacc holds nv values.
        unsafe { std::slice::from_raw_parts(self.data().qacc, self.model.nv()) }
    }

    pub fn ctrl(&self) -> &[f64] {
        // SAFETY: ctrl holds nu values.
        unsafe { std::slice::from_raw_parts(self.data().ctrl, self.model.nu()) }
    }

    /// A site's world position (`site_xpos`).
    pub fn site_xpos(&self, site: usize) -> [f64; 3] {
        // SAFETY: site_xpos holds nsite x 3 values; ids come from Model::id.
        unsafe { read3(self.data().site_xpos.add(3 * site)) }
    }

    /// A body's world position (`xpos`).
    pub fn body_xpos(&self, body: usize) -> [f64; 3] {
        // SAFETY: xpos holds nbody x 3 values.
        unsafe { read3(self.data().xpos.add(3 * body)) }
    }

    /// A body's world orientation (`xquat`, w x y z).
    pub fn body_xquat(&self, body: usize) -> [f64; 4] {
        // SAFETY: xquat holds nbody x 4 values.
        let p = unsafe { self.data().xquat.add(4 * body) };
        unsafe { [*p, *p.add(1), *p.add(2), *p.add(3)] }
    }

    /// One value of `sensordata`.
    pub fn sensor_value(&self, addr: usize) -> f64 {
        assert!(addr < self.model.raw().nsensordata as usize);
        // SAFETY: bounds checked above.
        unsafe { *self.data().sensordata.add(addr) }
    }

    /// How often MuJoCo raised a warning of this kind since the last reset.
    pub fn warning_count(&self, warning: mj::mjtWarning) -> i32 {
        self.data().warning[warning as usize].number
    }

    pub fn time(&self) -> f64 {
        self.data().time
    }
}

/// # Safety
/// `p` must point at three readable doubles.
unsafe fn read3(p: *const f64) -> [f64; 3] {
    unsafe { [*p, *p.add(1), *p.add(2)] }
}

impl Drop for Simulation {
    fn drop(&mut self) {
        // SAFETY: data came from mj_makeData and is freed once, before the model
        // (fields drop after this body runs).
        unsafe { mj::mj_deleteData(self.data.as_ptr()) }
    }
}
