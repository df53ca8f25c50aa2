use std::collections::BTreeMap;

use super::*;

fn demo(t: usize, obs: usize, act: usize) -> Demonstration {
    Demonstration {
        observations: Matrix {
            rows: t,
            cols: obs,
            data: (0..t * obs).map(|i| i as f64 * 0.01).collect(),
        },
        actions: Matrix {
            rows: t,
            cols: act,
            data: vec![0.25; t * act],
        },
        rewards: Some(vec![1.0; t]),
        init_state: Some(BTreeMap::from([
            ("qpos".to_string(), vec![0.0; 30]),
            ("door_body_pos".to_string(), vec![-0.25, 0.3, 0.3]),
        ])),
        origin: DemoOrigin::Human,
    }
}

#[test]
fn policy_rollouts_keep_their_origin_and_unknown_sources_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("door-v0_demos.pickle");
    let origin = DemoOrigin::ExpertPolicy {
        policy: "DAPG door-v0.pickle, mean action".into(),
    };
    let mut rollout = demo(4, 39, 28);
    rollout.origin = origin.clone();
    write_hand_dapg(&path, &[rollout.clone(), rollout]).unwrap();
    let loaded = load_hand_dapg(&path, Task::Door).unwrap();
    assert_eq!(loaded[0].origin, origin);
    assert_eq!(
        DemoOrigin::of_set(&loaded).unwrap().label(),
        "expert (DAPG policy)"
    );

    let mut mixed = loaded.clone();
    mixed[1].origin = DemoOrigin::Human;
    let err = DemoOrigin::of_set(&mixed).unwrap_err();
    assert!(err.contains("demo 1 is human"), "{err}");
    let mixed_path = dir.path().join("mixed.pickle");
    write_hand_dapg(&mixed_path, &mixed).unwrap();
    let source = DemoSource {
        path: mixed_path.clone(),
        format: DemoFormat::HandDapgPickle,
    };
    let err = load_one_origin(&source, Task::Door)
        .unwrap_err()
        .to_string();
    assert!(err.contains(&mixed_path.display().to_string()), "{err}");
    assert!(
        err.contains("demo 1 is human") && err.contains("one kind"),
        "{err}"
    );
    let one_kind = DemoSource {
        path,
        format: DemoFormat::HandDapgPickle,
    };
    assert_eq!(load_one_origin(&one_kind, Task::Door).unwrap().1, origin);

    let episode = pickle::Value::Dict(vec![(
        pickle::Value::Str("source".into()),
        pickle::Value::Str("a robot".into()),
    )]);
    let err = super::hand_dapg::origin_from(&episode).unwrap_err();
    assert_eq!(err.0, "source");
    assert!(err.1.contains("`a robot`"), "{}", err.1);
}

#[test]
fn written_demos_load_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("door-v0_demos.pickle");
    let demos = vec![demo(5, 39, 28), demo(3, 39, 28)];
    write_hand_dapg(&path, &demos).unwrap();
    assert_eq!(load_hand_dapg(&path, Task::Door).unwrap(), demos);
}

#[test]
fn wrong_dimensions_name_file_episode_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pen.pickle");
    write_hand_dapg(&path, &[demo(4, 45, 24), demo(4, 45, 25)]).unwrap();
    let err = load_hand_dapg(&path, Task::Pen).unwrap_err().to_string();
    assert!(
        err.contains("pen.pickle") && err.contains("episode 1") && err.contains("`actions`"),
        "{err}"
    );
    assert!(
        err.contains("25 values per step, pen actions have 24"),
        "{err}"
    );

    let err = load_hand_dapg(&path, Task::Door).unwrap_err().to_string();
    assert!(
        err.contains("episode 0")
            && err.contains("`observations`")
            && err.contains("door observations have 39"),
        "{err}"
    );
}

#[test]
fn non_finite_values_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("door.pickle");
    let mut bad = demo(4, 39, 28);
    bad.actions.data[7] = f64::NAN;
    write_hand_dapg(&path, &[demo(4, 39, 28), bad]).unwrap();
    let err = load_hand_dapg(&path, Task::Door).unwrap_err().to_string();
    assert!(
        err.contains("episode 1") && err.contains("`actions`") && err.contains("non-finite"),
        "{err}"
    );
}

#[test]
fn missing_corrupt_and_foreign_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("absent.pickle");
    assert!(matches!(
        load_hand_dapg(&missing, Task::Door),
        Err(DemoLoadError::Io { .. })
    ));

    let corrupt = dir.path().join("corrupt.pickle");
    std::fs::write(&corrupt, b"\x80\x03]q\x00(}q\x01X\x07\x00\x00\x00act").unwrap();
    let err = load_hand_dapg(&corrupt, Task::Door)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("corrupt.pickle") && err.contains("truncated"),
        "{err}"
    );

    let dict = dir.path().join("dict.pickle");
    let mut bytes = Vec::new();
    pickle::write(&pickle::Value::Dict(vec![]), &mut bytes);
    std::fs::write(&dict, bytes).unwrap();
    let err = load_hand_dapg(&dict, Task::Door).unwrap_err().to_string();
    assert!(err.contains("top level is a dict"), "{err}");
}

/// The real 25 door demonstrations, where `himaq` finds them (HIMAQ_DEMOS, the
/// user's folder, the copy the repository ships).
#[test]
fn the_real_door_demos_load() {
    let source = locate(Task::Door, None).expect("the door demos (the repository ships them)");
    let demos = load(&source, Task::Door).unwrap();
    assert_eq!(demos.len(), 25);
    let lengths: Vec<usize> = demos.iter().map(Demonstration::len).collect();
    assert_eq!(lengths.iter().sum::<usize>(), 6729);
    assert_eq!(
        (
            *lengths.iter().min().unwrap(),
            *lengths.iter().max().unwrap()
        ),
        (223, 300)
    );
    let state = demos[0].init_state.as_ref().unwrap();
    assert_eq!(
        state.keys().collect::<Vec<_>>(),
        ["door_body_pos", "qpos", "qvel"]
    );
    assert_eq!((state["qpos"].len(), state["qvel"].len()), (30, 30));
}
