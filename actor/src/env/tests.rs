use super::*;
use crate::assets;

fn env(task: Task) -> AdroitEnv {
    AdroitEnv::new(task, &assets::locate(None).unwrap()).unwrap()
}

#[test]
fn observation_sizes_and_time_limits() {
    for task in Task::ALL {
        let mut env = env(task);
        assert_eq!(env.reset(Some(1)).len(), task.obs_dim(), "{task}");
        let zero = vec![0.0; task.act_dim()];
        let mut steps = 0;
        loop {
            let step = env.step(&zero).unwrap();
            steps += 1;
            assert!(step.reward.is_finite());
            if let Some(end) = step.end {
                // Pen may be dropped before its limit; the others only time out.
                if task != Task::Pen {
                    assert_eq!(end, EpisodeEnd::TimeLimit, "{task}");
                    assert_eq!(steps, task.max_episode_steps(), "{task}");
                }
                break;
            }
            assert!(steps <= task.max_episode_steps());
        }
    }
}

#[test]
fn same_seed_same_episode() {
    for task in Task::ALL {
        let (mut a, mut b) = (env(task), env(task));
        let first = a.reset(Some(42)).to_vec();
        assert_eq!(first, b.reset(Some(42)).to_vec(), "{task}");
        assert_ne!(
            first,
            a.reset(Some(43)).to_vec(),
            "{task}: seed changes nothing"
        );
        a.reset(Some(42));
        let action: Vec<f64> = (0..task.act_dim())
            .map(|i| ((i as f64) * 0.37).sin())
            .collect();
        for _ in 0..20 {
            assert_eq!(a.step(&action).unwrap(), b.step(&action).unwrap());
        }
        assert_eq!(a.observation(), b.observation());
    }
}

#[test]
fn door_randomisation_stays_in_range() {
    let mut env = env(Task::Door);
    for seed in 0..50 {
        env.reset(Some(seed));
        let TaskFields::Door { door_body_pos: p } = env.get_state().fields else {
            unreachable!()
        };
        assert!(
            (-0.3..-0.2).contains(&p[0])
                && (0.25..0.35).contains(&p[1])
                && (0.252..0.35).contains(&p[2]),
            "{p:?}"
        );
    }
}

#[test]
fn get_then_set_state_continues_bit_for_bit() {
    for task in Task::ALL {
        let mut env = env(task);
        env.reset(Some(5));
        let action: Vec<f64> = (0..task.act_dim())
            .map(|i| ((i as f64) * 1.3).cos() * 0.8)
            .collect();
        for _ in 0..10 {
            env.step(&action).unwrap();
        }
        let saved = env.get_state();
        let mut expected = Vec::new();
        for _ in 0..10 {
            expected.push((env.step(&action).unwrap(), env.observation().to_vec()));
        }
        let mut other = self::env(task);
        other.reset(Some(99));
        other.set_state(&saved).unwrap();
        for (step, obs) in expected {
            assert_eq!(other.step(&action).unwrap(), step, "{task}");
            assert_eq!(other.observation(), obs.as_slice(), "{task}");
        }
    }
}

#[test]
fn bad_actions_and_states_are_refused_clearly() {
    let mut env = env(Task::Door);
    let err = env.step(&[0.0; 27]).unwrap_err();
    assert_eq!(err.to_string(), "door: an action has 28 entries, got 27");

    let mut action = [0.0; 28];
    action[3] = f64::NAN;
    let step = env.step(&action).unwrap();
    assert_eq!(
        step.end,
        Some(EpisodeEnd::Unstable(Instability::NonFiniteAction {
            index: 3
        }))
    );
    assert!(env.observation().iter().all(|v| v.is_finite()));

    let mut state = env.get_state();
    state.qvel[0] = f64::INFINITY;
    assert!(matches!(
        env.set_state(&state),
        Err(EnvError::NonFiniteState { field: "qvel", .. })
    ));
    state.qvel.pop();
    assert!(matches!(
        env.set_state(&state),
        Err(EnvError::StateDim { field: "qvel", .. })
    ));
    let pen_state = self::env(Task::Pen).get_state();
    assert!(matches!(
        env.set_state(&pen_state),
        Err(EnvError::WrongTask { .. })
    ));
}

#[test]
fn an_exploding_simulation_ends_the_episode() {
    let mut env = env(Task::Door);
    let mut state = env.get_state();
    state.qvel.iter_mut().for_each(|v| *v = 1e30);
    state.continuation = None;
    env.set_state(&state).unwrap();
    let step = env.step(&[0.0; 28]).unwrap();
    assert!(
        matches!(step.end, Some(EpisodeEnd::Unstable(_))),
        "{step:?}"
    );
}

#[test]
fn actions_are_clipped_then_scaled() {
    let mut env = env(Task::Relocate);
    let mut a = env.get_state();
    a.continuation = None;
    let mut big = vec![5.0; 30];
    big[0] = -7.0;
    env.step(&big).unwrap();
    let ctrl_big = env.simulation().ctrl().to_vec();
    env.set_state(&a).unwrap();
    let mut unit = vec![1.0; 30];
    unit[0] = -1.0;
    env.step(&unit).unwrap();
    assert_eq!(env.simulation().ctrl(), ctrl_big.as_slice());
    let (low, high) = env.simulation().model().ctrl_range(0);
    assert_eq!(ctrl_big[0], (low + high) / 2.0 - 0.5 * (high - low));
}
