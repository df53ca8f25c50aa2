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

    pub fn time(&self) -> f64 {
        self.data().time
    }
}

impl Drop for Simulation {
    fn drop(&mut self) {
        // SAFETY: data came from mj_makeData and is freed once, before the model
        // (fields drop after this body runs).
        unsafe { mj::mj_deleteData(self.data.as_ptr()) }
    }
}
