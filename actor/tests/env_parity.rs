//! Parity with the Python gymnasium-robotics 1.4.2 Adroit envs (the reference for
//! dynamics and observations) and with D4RL's reward formula: the same initial
//! state and the same 200 actions give the same qpos, qvel, observations,
//! rewards, goal flags and terminals (D4RL's: the reference port never ends
//! pen's episode), to 1e-9. The actions are random ones, and
//! DAPG's expert policy acting, so that each task's goal is reached and compared
//! too (door opened, nail driven, pen aligned, object at the target).

use himaq_actor::assets;
use himaq_actor::env::{AdroitEnv, EpisodeEnd, TaskFields};
use himaq_common::expert_policy::{self, ExpertPolicy};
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

/// Which actions an episode takes.
enum Actions {
    Random,
    Expert,
}

fn parity(task: Task, seed: u64) -> (usize, usize) {
    parity_with(task, seed, Actions::Random)
}

/// The expert's mean actions from the state `seed` resets to, rolled out in our env.
fn expert_actions(task: Task, seed: u64) -> Vec<Vec<f64>> {
    let policy = ExpertPolicy::load(&expert_policy::locate(task, None).unwrap(), task).unwrap();
    let mut env = AdroitEnv::new(task, &assets::locate(None).unwrap()).unwrap();
    env.reset(Some(seed));
    (0..STEPS)
        .map(|_| {
            let action = policy.mean_action(env.observation());
            env.step(&action).unwrap();
            action
        })
        .collect()
}

/// Returns (steps with the goal achieved, steps flagged terminal) in our env.
fn parity_with(task: Task, seed: u64, source: Actions) -> (usize, usize) {
    let mut env = AdroitEnv::new(task, &assets::locate(None).unwrap()).unwrap();
    let actions: Vec<Vec<f64>> = match source {
        Actions::Expert => expert_actions(task, seed),
        Actions::Random => {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            // Past [-1, 1] on purpose: clipping is part of what is compared.
            (0..STEPS)
                .map(|_| {
                    (0..task.act_dim())
                        .map(|_| rng.gen_range(-1.2..1.2))
                        .collect()
                })
                .collect()
        }
    };
    env.reset(Some(seed));
    let state = env.get_state();
    let (mut goals, mut terminals) = (0, 0);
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
        let terminal = step.end == Some(EpisodeEnd::Terminated);
        assert_eq!(
            terminal,
            reference["terminated_d4rl"][t].as_bool().unwrap(),
            "{task} terminal at step {}",
            t + 1
        );
        goals += usize::from(step.goal_achieved);
        terminals += usize::from(terminal);
    }
    eprintln!("{task}: {STEPS} steps, largest relative gap: qpos/qvel {worst_state:.3e}, observations {worst_obs:.3e}; goal on {goals} steps, terminal on {terminals}");
    (goals, terminals)
}

#[test]
fn door_matches_the_reference() {
    parity(Task::Door, 11);
}

#[test]
fn hammer_matches_the_reference() {
    parity(Task::Hammer, 12);
}

/// Random actions drop the pen: D4RL's true terminal is compared where it happens.
#[test]
fn pen_matches_the_reference_and_terminates_when_dropped() {
    let (_, terminals) = parity(Task::Pen, 13);
    assert!(
        terminals > 0,
        "random actions from seed 13 never dropped the pen"
    );
}

#[test]
fn relocate_matches_the_reference() {
    parity(Task::Relocate, 14);
}

/// Each task's goal branch, compared where the expert reaches it.
#[test]
fn every_task_matches_the_reference_along_the_experts_episode() {
    for (task, seed) in [
        (Task::Door, 21),
        (Task::Hammer, 22),
        (Task::Pen, 23),
        (Task::Relocate, 24),
    ] {
        let (goals, _) = parity_with(task, seed, Actions::Expert);
        assert!(
            goals > task.success_min_goal_steps(),
            "{task}: the expert reached the goal on {goals} steps"
        );
    }
}
