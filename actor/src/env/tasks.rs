//! The four tasks' observation, reward and reset randomisation, term by term as
//! D4RL's `hand_manipulation_suite/*_v0.py` (ADD_BONUS_REWARDS = True). Dynamics,
//! observations and resets also match gymnasium-robotics 1.4.2, the parity
//! reference; its one reward difference (+0.1 instead of -0.1 on the palm term of
//! door, hammer and relocate) is not copied.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::rotations::{euler_to_quat, quat_to_euler};
use super::state::TaskFields;
use crate::mujoco::{Model, MujocoError, ObjectKind, Simulation};

/// What one step's reward computation yields.
pub struct Outcome {
    pub reward: f64,
    pub goal_achieved: bool,
    /// A true terminal (pen dropped).
    pub terminated: bool,
}

/// Ids of the named objects a task reads, looked up once.
pub enum TaskLogic {
    Door(Door),
    Hammer(Hammer),
    Pen(Pen),
    Relocate(Relocate),
}

pub struct Door {
    hinge_qpos: usize,
    latch_qpos: usize,
    palm_site: usize,
    handle_site: usize,
    door_body: usize,
}

pub struct Hammer {
    palm_site: usize,
    hammer_body: usize,
    tool_site: usize,
    nail_site: usize,
    goal_site: usize,
    board_body: usize,
    nail_sensor: usize,
}

pub struct Pen {
    pen_body: usize,
    target_body: usize,
    goal_site: usize,
    pen_top: usize,
    pen_bottom: usize,
    target_top: usize,
    target_bottom: usize,
    pen_length: f64,
    target_length: f64,
}

pub struct Relocate {
    palm_site: usize,
    object_body: usize,
    target_site: usize,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn scaled(v: [f64; 3], by: f64) -> [f64; 3] {
    [v[0] / by, v[1] / by, v[2] / by]
}

impl TaskLogic {
    pub fn bind(task: himaq_common::Task, sim: &mut Simulation) -> Result<Self, MujocoError> {
        use himaq_common::Task as T;
        let m = sim.model();
        Ok(match task {
            T::Door => TaskLogic::Door(Door {
                hinge_qpos: m.joint_qpos_addr(m.id(ObjectKind::Joint, "door_hinge")?),
                latch_qpos: m.nq() - 1,
                palm_site: m.id(ObjectKind::Site, "S_grasp")?,
                handle_site: m.id(ObjectKind::Site, "S_handle")?,
                door_body: m.id(ObjectKind::Body, "frame")?,
            }),
            T::Hammer => TaskLogic::Hammer(Hammer {
                palm_site: m.id(ObjectKind::Site, "S_grasp")?,
                hammer_body: m.id(ObjectKind::Body, "Object")?,
                tool_site: m.id(ObjectKind::Site, "tool")?,
                nail_site: m.id(ObjectKind::Site, "S_target")?,
                goal_site: m.id(ObjectKind::Site, "nail_goal")?,
                board_body: m.id(ObjectKind::Body, "nail_board")?,
                nail_sensor: m.sensor_addr(m.id(ObjectKind::Sensor, "S_nail")?),
            }),
            T::Pen => {
                let mut pen = Pen {
                    pen_body: m.id(ObjectKind::Body, "Object")?,
                    target_body: m.id(ObjectKind::Body, "target")?,
                    goal_site: m.id(ObjectKind::Site, "eps_ball")?,
                    pen_top: m.id(ObjectKind::Site, "object_top")?,
                    pen_bottom: m.id(ObjectKind::Site, "object_bottom")?,
                    target_top: m.id(ObjectKind::Site, "target_top")?,
                    target_bottom: m.id(ObjectKind::Site, "target_bottom")?,
                    pen_length: 1.0,
                    target_length: 1.0,
                };
                // D4RL measures both lengths once, on the model's initial pose.
                sim.forward();
                pen.pen_length = norm(sub(
                    sim.site_xpos(pen.pen_top),
                    sim.site_xpos(pen.pen_bottom),
                ));
                pen.target_length = norm(sub(
                    sim.site_xpos(pen.target_top),
                    sim.site_xpos(pen.target_bottom),
                ));
                TaskLogic::Pen(pen)
            }
            T::Relocate => TaskLogic::Relocate(Relocate {
                palm_site: m.id(ObjectKind::Site, "S_grasp")?,
                object_body: m.id(ObjectKind::Body, "Object")?,
                target_site: m.id(ObjectKind::Site, "target")?,
            }),
        })
    }

    /// Draws the task's reset randomisation into the model.
    pub fn randomize(&self, model: &mut Model, rng: &mut ChaCha8Rng) {
        match self {
            TaskLogic::Door(d) => {
                let pos = model.body_pos_mut(d.door_body);
                pos[0] = rng.gen_range(-0.3..-0.2);
                pos[1] = rng.gen_range(0.25..0.35);
                pos[2] = rng.gen_range(0.252..0.35);
            }
            TaskLogic::Hammer(h) => model.body_pos_mut(h.board_body)[2] = rng.gen_range(0.1..0.25),
            TaskLogic::Pen(p) => {
                let euler = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.0];
                model
                    .body_quat_mut(p.target_body)
                    .copy_from_slice(&euler_to_quat(euler));
            }
            TaskLogic::Relocate(r) => {
                let obj = model.body_pos_mut(r.object_body);
                obj[0] = rng.gen_range(-0.15..0.15);
                obj[1] = rng.gen_range(-0.15..0.3);
                let target = model.site_pos_mut(r.target_site);
                target[0] = rng.gen_range(-0.2..0.2);
                target[1] = rng.gen_range(-0.2..0.2);
                target[2] = rng.gen_range(0.15..0.35);
            }
        }
    }

    pub fn fields(&self, model: &Model) -> TaskFields {
        match self {
            TaskLogic::Door(d) => TaskFields::Door {
                door_body_pos: model.body_pos(d.door_body),
            },
            TaskLogic::Hammer(h) => TaskFields::Hammer {
                board_pos: model.body_pos(h.board_body),
            },
            TaskLogic::Pen(p) => TaskFields::Pen {
                desired_orien: model.body_quat(p.target_body),
            },
            TaskLogic::Relocate(r) => TaskFields::Relocate {
                obj_pos: model.body_pos(r.object_body),
                target_pos: model.site_pos(r.target_site),
            },
        }
    }

    /// Writes task fields into the model; the caller checked they are this task's.
    pub fn apply_fields(&self, model: &mut Model, fields: &TaskFields) {
        match (self, fields) {
            (TaskLogic::Door(d), TaskFields::Door { door_body_pos }) => model
                .body_pos_mut(d.door_body)
                .copy_from_slice(door_body_pos),
            (TaskLogic::Hammer(h), TaskFields::Hammer { board_pos }) => {
                model.body_pos_mut(h.board_body).copy_from_slice(board_pos)
            }
            (TaskLogic::Pen(p), TaskFields::Pen { desired_orien }) => model
                .body_quat_mut(p.target_body)
                .copy_from_slice(desired_orien),
            (
                TaskLogic::Relocate(r),
                TaskFields::Relocate {
                    obj_pos,
                    target_pos,
                },
            ) => {
                model.body_pos_mut(r.object_body).copy_from_slice(obj_pos);
                model
                    .site_pos_mut(r.target_site)
                    .copy_from_slice(target_pos);
            }
            _ => unreachable!("task fields checked by the env"),
        }
    }

    /// Fills `obs` (cleared first) with the task's observation.
    pub fn observe(&self, sim: &Simulation, obs: &mut Vec<f64>) {
        obs.clear();
        let qpos = sim.qpos();
        match self {
            TaskLogic::Door(d) => {
                let hinge = qpos[d.hinge_qpos];
                let (palm, handle) = (sim.site_xpos(d.palm_site), sim.site_xpos(d.handle_site));
                obs.extend_from_slice(&qpos[1..qpos.len() - 2]);
                obs.extend([qpos[d.latch_qpos], hinge]);
                obs.extend(palm);
                obs.extend(handle);
                obs.extend(sub(palm, handle));
                obs.push(if hinge > 1.0 { 1.0 } else { -1.0 });
            }
            TaskLogic::Hammer(h) => {
                let qvel = sim.qvel();
                obs.extend_from_slice(&qpos[..qpos.len() - 6]);
                obs.extend(qvel[qvel.len() - 6..].iter().map(|v| v.clamp(-1.0, 1.0)));
                obs.extend(sim.site_xpos(h.palm_site));
                obs.extend(sim.body_xpos(h.hammer_body));
                obs.extend(quat_to_euler(sim.body_xquat(h.hammer_body)));
                obs.extend(sim.site_xpos(h.nail_site));
                obs.push(sim.sensor_value(h.nail_sensor).clamp(-1.0, 1.0));
            }
            TaskLogic::Pen(p) => {
                let qvel = sim.qvel();
                let pen_pos = sim.body_xpos(p.pen_body);
                let (pen_orien, target_orien) = p.orientations(sim);
                obs.extend_from_slice(&qpos[..qpos.len() - 6]);
                obs.extend(pen_pos);
                obs.extend_from_slice(&qvel[qvel.len() - 6..]);
                obs.extend(pen_orien);
                obs.extend(target_orien);
                obs.extend(sub(pen_pos, sim.site_xpos(p.goal_site)));
                obs.extend(sub(pen_orien, target_orien));
            }
            TaskLogic::Relocate(r) => {
                let (obj, palm, target) = (
                    sim.body_xpos(r.object_body),
                    sim.site_xpos(r.palm_site),
                    sim.site_xpos(r.target_site),
                );
                obs.extend_from_slice(&qpos[..qpos.len() - 6]);
                obs.extend(sub(palm, obj));
                obs.extend(sub(palm, target));
                obs.extend(sub(obj, target));
            }
        }
    }

    /// D4RL's dense reward and per-step `goal_achieved` after a step.
    pub fn outcome(&self, sim: &Simulation) -> Outcome {
        match self {
            TaskLogic::Door(d) => {
                let hinge = sim.qpos()[d.hinge_qpos];
                let palm_to_handle = norm(sub(
                    sim.site_xpos(d.palm_site),
                    sim.site_xpos(d.handle_site),
                ));
                let qvel_sq: f64 = sim.qvel().iter().map(|v| v * v).sum();
                let mut reward = -0.1 * palm_to_handle;
                reward += -0.1 * (hinge - 1.57) * (hinge - 1.57);
                reward += -1e-5 * qvel_sq;
                if hinge > 0.2 {
                    reward += 2.0;
                }
                if hinge > 1.0 {
                    reward += 8.0;
                }
                if hinge > 1.35 {
                    reward += 10.0;
                }
                Outcome {
                    reward,
                    goal_achieved: hinge >= 1.35,
                    terminated: false,
                }
            }
            TaskLogic::Hammer(h) => {
                let hammer = sim.body_xpos(h.hammer_body);
                let palm = sim.site_xpos(h.palm_site);
                let tool = sim.site_xpos(h.tool_site);
                let nail = sim.site_xpos(h.nail_site);
                let goal = sim.site_xpos(h.goal_site);
                let qvel_norm = sim.qvel().iter().map(|v| v * v).sum::<f64>().sqrt();
                let nail_to_goal = norm(sub(nail, goal));
                let mut reward = -0.1 * norm(sub(palm, hammer));
                reward -= norm(sub(tool, nail));
                reward -= 10.0 * nail_to_goal;
                reward -= 1e-2 * qvel_norm;
                if hammer[2] > 0.04 && tool[2] > 0.04 {
                    reward += 2.0;
                }
                if nail_to_goal < 0.020 {
                    reward += 25.0;
                }
                if nail_to_goal < 0.010 {
                    reward += 75.0;
                }
                Outcome {
                    reward,
                    goal_achieved: nail_to_goal < 0.010,
                    terminated: false,
                }
            }
            TaskLogic::Pen(p) => {
                let pen_pos = sim.body_xpos(p.pen_body);
                let distance = norm(sub(pen_pos, sim.site_xpos(p.goal_site)));
                let (pen_orien, target_orien) = p.orientations(sim);
                let similarity = dot(pen_orien, target_orien);
                let mut reward = -distance + similarity;
                if distance < 0.075 && similarity > 0.9 {
                    reward += 10.0;
                }
                if distance < 0.075 && similarity > 0.95 {
                    reward += 50.0;
                }
                let dropped = pen_pos[2] < 0.075;
                if dropped {
                    reward -= 5.0;
                }
                Outcome {
                    reward,
                    goal_achieved: distance < 0.075 && similarity > 0.95,
                    terminated: dropped,
                }
            }
            TaskLogic::Relocate(r) => {
                let obj = sim.body_xpos(r.object_body);
                let palm = sim.site_xpos(r.palm_site);
                let target = sim.site_xpos(r.target_site);
                let obj_to_target = norm(sub(obj, target));
                let mut reward = -0.1 * norm(sub(palm, obj));
                if obj[2] > 0.04 {
                    reward += 1.0;
                    reward += -0.5 * norm(sub(palm, target));
                    reward += -0.5 * obj_to_target;
                }
                if obj_to_target < 0.1 {
                    reward += 10.0;
                }
                if obj_to_target < 0.05 {
                    reward += 20.0;
                }
                Outcome {
                    reward,
                    goal_achieved: obj_to_target < 0.1,
                    terminated: false,
                }
            }
        }
    }
}

impl Pen {
    fn orientations(&self, sim: &Simulation) -> ([f64; 3], [f64; 3]) {
        (
            scaled(
                sub(sim.site_xpos(self.pen_top), sim.site_xpos(self.pen_bottom)),
                self.pen_length,
            ),
            scaled(
                sub(
                    sim.site_xpos(self.target_top),
                    sim.site_xpos(self.target_bottom),
                ),
                self.target_length,
            ),
        )
    }
}
