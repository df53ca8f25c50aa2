//! The Adroit dexterous-manipulation envs on MuJoCo, with D4RL's semantics.
//!
//! ```
//! use himaq_actor::{assets, env::AdroitEnv};
//! use himaq_common::Task;
//!
//! let mut env = AdroitEnv::new(Task::Door, &assets::locate(None).unwrap()).unwrap();
//! env.reset(Some(7));
//! let step = env.step(&[0.0; 28]).unwrap();
//! assert_eq!(env.observation().len(), 39);
//! assert!(step.end.is_none());
//! ```

mod rotations;
mod state;
mod tasks;

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use himaq_common::Task;

use crate::mujoco::bindings::mjtWarning;
use crate::mujoco::{Model, MujocoError, ObjectKind, Simulation};
pub use rotations::{euler_to_quat, quat_to_euler};
pub use state::{Continuation, EnvState, TaskFields};
use tasks::TaskLogic;

/// Where an episode starts.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// `AdroitEnv::reset(Some(seed))`, as evaluation episodes start.
    Seed(u64),
    /// A state (`AdroitEnv::reset_to`), as a re-simulated demo starts.
    State(&'a EnvState),
}

/// `mj_step` calls per env step (timestep 0.002 s, so an env step is 10 ms).
pub const FRAME_SKIP: usize = 5;

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Mujoco(#[from] MujocoError),
    #[error("{task}: the model has {found} actuators, the task needs {expected}")]
    ModelMismatch {
        task: Task,
        expected: usize,
        found: usize,
    },
    #[error("{task}: an action has {expected} entries, got {found}")]
    ActionDim {
        task: Task,
        expected: usize,
        found: usize,
    },
    #[error("{task}: a state for {other} cannot be set")]
    WrongTask { task: Task, other: Task },
    #[error("{task}: state `{field}` has {found} entries, the model needs {expected}")]
    StateDim {
        task: Task,
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{task}: state `{field}` holds a non-finite value")]
    NonFiniteState { task: Task, field: &'static str },
}

/// Why an episode ended.
#[derive(Debug, Clone, PartialEq)]
pub enum EpisodeEnd {
    /// A true terminal: the pen was dropped.
    Terminated,
    /// The time limit (200 steps; pen 100). Not a terminal for bootstrapping.
    TimeLimit,
    /// The simulation could not go on; the step's values are not to be learnt from.
    Unstable(Instability),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Instability {
    #[error("action entry {index} is not finite")]
    NonFiniteAction { index: usize },
    #[error("MuJoCo reported {0} and reset the simulation")]
    MujocoWarning(&'static str),
    #[error("the state became non-finite ({0})")]
    NonFiniteState(&'static str),
}

/// What one env step returned.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub reward: f64,
    pub goal_achieved: bool,
    pub end: Option<EpisodeEnd>,
}

/// Warnings after which MuJoCo has reset or clamped the state itself.
const INSTABILITY_WARNINGS: [(mjtWarning, &str); 3] = [
    (
        mjtWarning::mjWARN_BADQACC,
        "a non-finite acceleration (mjWARN_BADQACC)",
    ),
    (
        mjtWarning::mjWARN_BADQVEL,
        "a non-finite velocity (mjWARN_BADQVEL)",
    ),
    (
        mjtWarning::mjWARN_BADQPOS,
        "a non-finite position (mjWARN_BADQPOS)",
    ),
];

/// One Adroit env.
pub struct AdroitEnv {
    task: Task,
    sim: Simulation,
    logic: TaskLogic,
    act_mid: Vec<f64>,
    act_half_range: Vec<f64>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    rng: ChaCha8Rng,
    steps: usize,
    goal_steps: usize,
    last_goal: bool,
    obs: Vec<f64>,
}

impl AdroitEnv {
    /// Loads the task's model from the Adroit models folder and applies DAPG's
    /// actuator override. The env starts reset with seed 0.
    pub fn new(task: Task, assets_dir: &Path) -> Result<Self, EnvError> {
        crate::mujoco::check_version()?;
        let mut model = Model::from_xml(&assets_dir.join(task.model_file()))?;
        if model.nu() != task.act_dim() {
            return Err(EnvError::ModelMismatch {
                task,
                expected: task.act_dim(),
                found: model.nu(),
            });
        }
        override_actuators(&mut model)?;
        let (act_mid, act_half_range) = (0..model.nu())
            .map(|i| {
                let (low, high) = model.ctrl_range(i);
                ((low + high) / 2.0, 0.5 * (high - low))
            })
            .unzip();
        let mut sim = Simulation::new(model);
        let logic = TaskLogic::bind(task, &mut sim)?;
        let init_qpos = sim.qpos().to_vec();
        let init_qvel = vec![0.0; sim.model().nv()];
        let mut env = Self {
            task,
            sim,
            logic,
            act_mid,
            act_half_range,
            init_qpos,
            init_qvel,
            rng: ChaCha8Rng::seed_from_u64(0),
            steps: 0,
            goal_steps: 0,
            last_goal: false,
            obs: Vec::with_capacity(task.obs_dim()),
        };
        env.reset(Some(0));
        Ok(env)
    }

    pub fn task(&self) -> Task {
        self.task
    }

    /// Starts an episode: the data is reset, the task's randomisation drawn (from
    /// `seed` when given, else from the env's running generator), and the hand
    /// placed at its initial pose. Same seed, same episode.
    pub fn reset(&mut self, seed: Option<u64>) -> &[f64] {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.sim.reset();
        self.logic.randomize(self.sim.model_mut(), &mut self.rng);
        self.sim.qpos_mut().copy_from_slice(&self.init_qpos);
        self.sim.qvel_mut().copy_from_slice(&self.init_qvel);
        self.begin_episode()
    }

    /// Starts an episode from `start`: a reset seed or a given state.
    pub fn begin(&mut self, start: Start<'_>) -> Result<&[f64], EnvError> {
        match start {
            Start::Seed(seed) => Ok(self.reset(Some(seed))),
            Start::State(state) => self.reset_to(state),
        }
    }

    /// Starts an episode from a given state, as D4RL replays a demonstration from
    /// its `init_state_dict`: reset, then the state's fields, qpos and qvel.
    pub fn reset_to(&mut self, state: &EnvState) -> Result<&[f64], EnvError> {
        self.check_state(state)?;
        self.sim.reset();
        self.write_state(state);
        Ok(self.begin_episode())
    }

    fn begin_episode(&mut self) -> &[f64] {
        self.sim.forward();
        self.steps = 0;
        self.goal_steps = 0;
        self.last_goal = false;
        self.logic.observe(&self.sim, &mut self.obs);
        &self.obs
    }

    /// The full state, from which [`AdroitEnv::set_state`] continues bit for bit.
    pub fn get_state(&self) -> EnvState {
        EnvState {
            qpos: self.sim.qpos().to_vec(),
            qvel: self.sim.qvel().to_vec(),
            fields: self.logic.fields(self.sim.model()),
            continuation: Some(Continuation {
                // SAFETY: qacc_warmstart holds nv values.
                qacc_warmstart: unsafe {
                    std::slice::from_raw_parts(
                        self.sim.data().qacc_warmstart,
                        self.sim.model().nv(),
                    )
                }
                .to_vec(),
                time: self.sim.time(),
                steps: self.steps,
                goal_steps: self.goal_steps,
            }),
        }
    }

    /// Sets the state without resetting (gymnasium's `set_env_state`): fields,
    /// qpos, qvel, then `mj_forward`. With a continuation, also the warm start,
    /// time and step counters.
    pub fn set_state(&mut self, state: &EnvState) -> Result<&[f64], EnvError> {
        self.check_state(state)?;
        self.write_state(state);
        self.sim.forward();
        if let Some(c) = &state.continuation {
            self.steps = c.steps;
            self.goal_steps = c.goal_steps;
        }
        self.logic.observe(&self.sim, &mut self.obs);
        Ok(&self.obs)
    }

    fn check_state(&self, state: &EnvState) -> Result<(), EnvError> {
        let task = self.task;
        if state.fields.task() != task {
            return Err(EnvError::WrongTask {
                task,
                other: state.fields.task(),
            });
        }
        let (nq, nv) = (self.sim.model().nq(), self.sim.model().nv());
        for (field, values, expected) in [("qpos", &state.qpos, nq), ("qvel", &state.qvel, nv)] {
            if values.len() != expected {
                return Err(EnvError::StateDim {
                    task,
                    field,
                    expected,
                    found: values.len(),
                });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(EnvError::NonFiniteState { task, field });
            }
        }
        let fields_finite = match &state.fields {
            TaskFields::Door { door_body_pos: v } | TaskFields::Hammer { board_pos: v } => {
                v.iter().all(|x| x.is_finite())
            }
            TaskFields::Pen { desired_orien } => desired_orien.iter().all(|x| x.is_finite()),
            TaskFields::Relocate {
                obj_pos,
                target_pos,
            } => obj_pos.iter().chain(target_pos).all(|x| x.is_finite()),
        };
        if !fields_finite {
            return Err(EnvError::NonFiniteState {
                task,
                field: "task fields",
            });
        }
        if let Some(c) = &state.continuation {
            if c.qacc_warmstart.len() != nv {
                return Err(EnvError::StateDim {
                    task,
                    field: "qacc_warmstart",
                    expected: nv,
                    found: c.qacc_warmstart.len(),
                });
            }
        }
        Ok(())
    }

    fn write_state(&mut self, state: &EnvState) {
        self.logic.apply_fields(self.sim.model_mut(), &state.fields);
        self.sim.qpos_mut().copy_from_slice(&state.qpos);
        self.sim.qvel_mut().copy_from_slice(&state.qvel);
        if let Some(c) = &state.continuation {
            let nv = self.sim.model().nv();
            let data = self.sim.data_mut();
            data.time = c.time;
            // SAFETY: qacc_warmstart holds nv values; the length was checked.
            unsafe { std::slice::from_raw_parts_mut(data.qacc_warmstart, nv) }
                .copy_from_slice(&c.qacc_warmstart);
        }
    }

    /// One env step: the action is clipped to [-1, 1], mapped onto each actuator's
    /// control range, and held for [`FRAME_SKIP`] physics steps.
    ///
    /// A non-finite action or a simulation that goes unstable ends the episode
    /// with [`EpisodeEnd::Unstable`] instead of spreading NaN.
    pub fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let nu = self.act_mid.len();
        if action.len() != nu {
            return Err(EnvError::ActionDim {
                task: self.task,
                expected: nu,
                found: action.len(),
            });
        }
        if let Some(index) = action.iter().position(|a| !a.is_finite()) {
            return Ok(self.unstable(Instability::NonFiniteAction { index }));
        }
        scale_action(
            &self.act_mid,
            &self.act_half_range,
            action,
            self.sim.ctrl_mut(),
        );
        let warnings_before = self.instability_warnings();
        for _ in 0..FRAME_SKIP {
            self.sim.step();
        }
        if let Some(instability) = self.detect_instability(warnings_before) {
            return Ok(self.unstable(instability));
        }
        self.steps += 1;
        self.logic.observe(&self.sim, &mut self.obs);
        let outcome = self.logic.outcome(&self.sim);
        self.goal_steps += usize::from(outcome.goal_achieved);
        self.last_goal = outcome.goal_achieved;
        let end = if outcome.terminated {
            Some(EpisodeEnd::Terminated)
        } else if self.steps >= self.task.max_episode_steps() {
            Some(EpisodeEnd::TimeLimit)
        } else {
            None
        };
        Ok(Step {
            reward: outcome.reward,
            goal_achieved: outcome.goal_achieved,
            end,
        })
    }

    fn unstable(&mut self, instability: Instability) -> Step {
        tracing::warn!(task = %self.task, step = self.steps, "episode ended: {instability}");
        Step {
            reward: 0.0,
            goal_achieved: false,
            end: Some(EpisodeEnd::Unstable(instability)),
        }
    }

    fn instability_warnings(&self) -> [i32; 3] {
        INSTABILITY_WARNINGS.map(|(kind, _)| self.sim.warning_count(kind))
    }

    fn detect_instability(&self, before: [i32; 3]) -> Option<Instability> {
        let after = self.instability_warnings();
        if let Some(i) = (0..3).find(|&i| after[i] > before[i]) {
            return Some(Instability::MujocoWarning(INSTABILITY_WARNINGS[i].1));
        }
        for (name, values) in [
            ("qpos", self.sim.qpos()),
            ("qvel", self.sim.qvel()),
            ("qacc", self.sim.qacc()),
        ] {
            if values.iter().any(|v| !v.is_finite()) {
                return Some(Instability::NonFiniteState(name));
            }
        }
        None
    }

    /// The observation after the last reset or step.
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }

    /// Env steps in the current episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Steps with the goal achieved in the current episode.
    pub fn goal_steps(&self) -> usize {
        self.goal_steps
    }

    /// `goal_achieved` at the last step (MAQ's final-step success rule).
    pub fn last_goal_achieved(&self) -> bool {
        self.last_goal
    }

    /// D4RL's episode success: goal achieved on more than 25 steps (pen: 20).
    pub fn success_d4rl(&self) -> bool {
        self.goal_steps > self.task.success_min_goal_steps()
    }

    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// Direct access to the simulation, for tools and benchmarks that bypass the
    /// env's step (what they do there is not an episode).
    pub fn simulation_mut(&mut self) -> &mut Simulation {
        &mut self.sim
    }

    /// The actuator controls an action maps to (clipped, then scaled).
    pub fn controls_for(&self, action: &[f64]) -> Vec<f64> {
        let mut ctrl = vec![0.0; self.act_mid.len()];
        scale_action(&self.act_mid, &self.act_half_range, action, &mut ctrl);
        ctrl
    }
}

/// `ctrl = mid + clip(a, -1, 1) * half_range`, per actuator.
fn scale_action(mid: &[f64], half_range: &[f64], action: &[f64], ctrl: &mut [f64]) {
    for (i, c) in ctrl.iter_mut().enumerate() {
        *c = mid[i] + action[i].clamp(-1.0, 1.0) * half_range[i];
    }
}

/// DAPG's actuator sensitivity: the wrist/arm servos (A_WRJ1..A_WRJ0) get gain 10
/// and bias -10, the finger servos (A_FFJ3..A_THJ0) gain 1 and bias -1.
fn override_actuators(model: &mut Model) -> Result<(), MujocoError> {
    let groups = [("A_WRJ1", "A_WRJ0", 10.0), ("A_FFJ3", "A_THJ0", 1.0)];
    for (first, last, gain) in groups {
        let (first, last) = (
            model.id(ObjectKind::Actuator, first)?,
            model.id(ObjectKind::Actuator, last)?,
        );
        for actuator in first..=last {
            model.set_gain_bias(actuator, [gain, 0.0, 0.0], [0.0, -gain, 0.0]);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
