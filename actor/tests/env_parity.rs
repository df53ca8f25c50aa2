//! Parity with the Python gymnasium-robotics 1.4.2 Adroit envs (the reference for
//! dynamics and observations) and with D4RL's reward formula: the same initial
//! state and the same 200 random actions give the same qpos, qvel, observations,
//! rewards and goal flags, to 1e-9.

use himaq_actor::assets;
use himaq_actor::env::{AdroitEnv, TaskFields};
use himaq_common::reference;
use himaq_common::Task;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

const STEPS: usize = 200;
const TOLERANCE: f64 = 1e-9;

fn fields_json(fields: &TaskFields) -> Value {
    match fields {
        TaskFields::Door { door_body_pos } => json!({ "door_body_pos": door_body_pos }),
        TaskFields::Hammer { board_pos } => json!({ "board_pos": board_pos }),
        TaskFields::Pen { desired_orien } => json!({ "desired_orien": desired_orien }),
        TaskFields::Relocate {
            obj_pos,
            target_pos,
        } => json!({ "obj_pos": obj_pos, "target_pos": target_pos }),
    }
}

fn python_rollout(request: &Value) -> Value {
    reference::run_script("adroit_rollout.py", &request.to_string())
        .expect("reference rollout (scripts/setup.sh installs it)")
}

fn close(what: &str, step: usize, ours: &[f64], theirs: &Value) -> f64 {
    let theirs: Vec<f64> = theirs
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(ours.len(), theirs.len(), "{what} length at step {step}");
    let mut worst = 0.0f64;
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        let gap = (a - b).abs() / b.abs().max(1.0);
        assert!(
            gap <= TOLERANCE,
            "{what}[{i}] at step {step}: ours {a}, reference {b}"
        );
        worst = worst.max(gap);
    }
    worst
}

fn parity(task: Task, seed: u64) {
    let mut env = AdroitEnv::new(task, &assets::locate(None).unwrap()).unwrap();
    env.reset(Some(seed));
    let state = env.get_state();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Past [-1, 1] on purpose: clipping is part of what is compared.
    let actions: Vec<Vec<f64>> = (0..STEPS)
        .map(|_| {
            (0..task.act_dim())
                .map(|_| rng.gen_range(-1.2..1.2))
                .collect()
        })
        .collect();
    let request = json!({
        "task": task.name(), "qpos": state.qpos, "qvel": state.qvel,
        "fields": fields_json(&state.fields), "actions": actions,
    });
    let reference = python_rollout(&request);

    let mut worst_obs = close("obs", 0, env.observation(), &reference["obs"][0]);
    let mut worst_state = 0.0f64;
    for (t, action) in actions.iter().enumerate() {
        let step = env.step(action).unwrap();
        let sim = env.simulation();
        worst_state = worst_state.max(close("qpos", t + 1, sim.qpos(), &reference["qpos"][t + 1]));
        worst_state = worst_state.max(close("qvel", t + 1, sim.qvel(), &reference["qvel"][t + 1]));
        worst_obs = worst_obs.max(close(
            "obs",
            t + 1,
            env.observation(),
            &reference["obs"][t + 1],
        ));
        let d4rl = reference["reward_d4rl"][t].as_f64().unwrap();
        assert!(
            (step.reward - d4rl).abs() <= TOLERANCE * d4rl.abs().max(1.0),
            "{task} reward at step {}: ours {}, D4RL {d4rl}",
            t + 1,
            step.reward
        );
        assert_eq!(
            step.goal_achieved,
            reference["goal"][t].as_bool().unwrap(),
            "{task} goal at step {}",
            t + 1
        );
    }
    eprintln!("{task}: {STEPS} steps, largest relative gap: qpos/qvel {worst_state:.3e}, observations {worst_obs:.3e}");
}

#[test]
fn door_matches_the_reference() {
    parity(Task::Door, 11);
}

#[test]
fn hammer_matches_the_reference() {
    parity(Task::Hammer, 12);
}

#[test]
fn pen_matches_the_reference() {
    parity(Task::Pen, 13);
}

#[test]
fn relocate_matches_the_reference() {
    parity(Task::Relocate, 14);
}
