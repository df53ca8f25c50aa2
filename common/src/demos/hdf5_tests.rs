//! The HDF5 readers on small files written by h5py in the D4RL and Minari layouts.

use std::path::Path;

use super::*;
use crate::reference;

fn python(script: &str, dir: &Path) {
    let out = reference::python_code(script).arg(dir).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

const D4RL_HAMMER: &str = r#"
import sys, h5py, numpy as np
lengths = [5, 4]
n = sum(lengths)
with h5py.File(sys.argv[1] + "/hammer-human-v1.hdf5", "w") as f:
    f["observations"] = np.arange(n * 46, dtype=np.float32).reshape(n, 46) / 10
    f["actions"] = np.linspace(-1.5, 1.5, n * 26).reshape(n, 26)
    f["rewards"] = np.arange(n, dtype=np.float64)
    f["terminals"] = np.zeros(n, dtype=bool)
    t = np.zeros(n, dtype=bool); t[4] = True; t[8] = True
    f["timeouts"] = t
    f["infos/qpos"] = np.arange(n * 33, dtype=np.float64).reshape(n, 33)
    f["infos/qvel"] = np.zeros((n, 33))
    f["infos/board_pos"] = np.tile([0.0, -0.2, 0.15], (n, 1))
    f["infos/target_pos"] = np.zeros((n, 3))
"#;

const MINARI_RELOCATE: &str = r#"
import sys, os, h5py, numpy as np
root = sys.argv[1] + "/D4RL/relocate/human-v2/data"
os.makedirs(root)
with h5py.File(root + "/main_data.hdf5", "w") as f:
    for e, T in enumerate([3, 6]):
        g = f.create_group(f"episode_{e}")
        g["observations"] = np.full((T + 1, 39), float(e))
        g["actions"] = np.full((T, 30), 0.5)
        g["rewards"] = np.ones(T)
        g["terminations"] = np.zeros(T, dtype=bool)
        g["truncations"] = np.eye(1, T, T - 1, dtype=bool)[0]
        s = g.create_group("infos/state")
        s["qpos"] = np.full((T + 1, 36), 0.1 * e)
        s["qvel"] = np.zeros((T + 1, 36))
        s["obj_pos"] = np.tile([0.1, 0.2, 0.035], (T + 1, 1))
        s["target_pos"] = np.tile([0.0, 0.1, 0.25], (T + 1, 1))
"#;

#[test]
fn d4rl_files_split_into_episodes_at_timeouts() {
    let dir = tempfile::tempdir().unwrap();
    python(D4RL_HAMMER, dir.path());
    let source = locate(Task::Hammer, Some(dir.path())).unwrap();
    assert_eq!(source.format, DemoFormat::D4rlHdf5);
    let demos = load(&source, Task::Hammer).unwrap();
    assert_eq!(
        demos.iter().map(Demonstration::len).collect::<Vec<_>>(),
        vec![5, 4]
    );
    // float32 on disk, widened exactly.
    assert_eq!(
        demos[1].observations.row(0)[0],
        ((5 * 46) as f32 / 10.0) as f64
    );
    assert_eq!(
        demos[1].rewards.as_ref().unwrap(),
        &vec![5.0, 6.0, 7.0, 8.0]
    );
    let state = demos[1].init_state.as_ref().unwrap();
    assert_eq!(state["qpos"][0], (5 * 33) as f64);
    assert_eq!(state["board_pos"], vec![0.0, -0.2, 0.15]);
}

#[test]
fn minari_folders_drop_the_final_observation() {
    let dir = tempfile::tempdir().unwrap();
    python(MINARI_RELOCATE, dir.path());
    let source = locate(Task::Relocate, Some(dir.path())).unwrap();
    assert_eq!(source.format, DemoFormat::Minari);
    let demos = load(&source, Task::Relocate).unwrap();
    assert_eq!(
        demos.iter().map(Demonstration::len).collect::<Vec<_>>(),
        vec![3, 6]
    );
    assert_eq!(demos[1].observations.rows, 6);
    let state = demos[1].init_state.as_ref().unwrap();
    assert_eq!(state["qpos"], vec![0.1; 36]);
    assert_eq!(state["target_pos"], vec![0.0, 0.1, 0.25]);
}

#[test]
fn hdf5_errors_name_file_episode_and_field() {
    let dir = tempfile::tempdir().unwrap();
    python(D4RL_HAMMER, dir.path());
    let file = dir.path().join("hammer-human-v1.hdf5");
    let err = load_d4rl(&file, Task::Pen).unwrap_err().to_string();
    assert!(
        err.contains("hammer-human-v1.hdf5")
            && err.contains("episode 0")
            && err.contains("pen observations have 45"),
        "{err}"
    );

    python("import sys, h5py, numpy as np\nwith h5py.File(sys.argv[1] + '/x.hdf5', 'w') as f: f['actions'] = np.zeros((3, 26))", dir.path());
    let err = load_d4rl(&dir.path().join("x.hdf5"), Task::Hammer)
        .unwrap_err()
        .to_string();
    assert!(err.contains("lacks the dataset `observations`"), "{err}");

    let fake = dir.path().join("fake.hdf5");
    std::fs::write(&fake, b"plain text").unwrap();
    let err = load_d4rl(&fake, Task::Hammer).unwrap_err().to_string();
    assert!(
        err.contains("fake.hdf5") && err.contains("not a readable HDF5 file"),
        "{err}"
    );
}

/// The loaders' validation on HDF5 files of any layout they could meet: each
/// dataset present or not, of any row count and width, as floats, integers or
/// booleans. Every file loads into demonstrations that passed validation, or
/// is refused with an error, never a panic. (A fuzzer would spend its time in
/// libhdf5's own parser, whose malformed-file handling is not this project's;
/// this targets what the loaders do with what libhdf5 returns.)
/// PROPTEST_CASES sets the number of cases (`scripts/fuzz.sh` runs many).
mod any_layout {
    use proptest::prelude::*;

    use super::*;

    #[derive(Debug, Clone, Copy)]
    enum Kind {
        F64,
        U8,
        Bool,
    }

    /// One dataset: its name, shape and kind (values follow from the shape).
    #[derive(Debug, Clone)]
    struct Spec {
        name: &'static str,
        shape: Vec<usize>,
        kind: Kind,
    }

    /// For each of `names`, a dataset or none; a shape of rank 1 to 3 whose
    /// sizes are the ones that matter (none, one row, door's widths).
    fn specs(names: &'static [&'static str]) -> impl Strategy<Value = Vec<Spec>> {
        let one = (
            prop_oneof![
                3 => prop::collection::vec(prop::sample::select(vec![0usize, 1, 2, 3, 28, 30, 39]), 2),
                1 => prop::collection::vec(prop::sample::select(vec![0usize, 1, 2, 3, 28, 30, 39]), 1..=3),
            ],
            prop::sample::select(vec![Kind::F64, Kind::U8, Kind::Bool]),
        );
        prop::collection::vec(prop::option::weighted(0.8, one), names.len()).prop_map(
            move |chosen| {
                names
                    .iter()
                    .zip(chosen)
                    .filter_map(|(name, c)| c.map(|(shape, kind)| Spec { name, shape, kind }))
                    .collect()
            },
        )
    }

    const D4RL: &[&str] = &[
        "observations",
        "actions",
        "rewards",
        "terminals",
        "timeouts",
        "infos/qpos",
        "infos/qvel",
        "infos/door_body_pos",
    ];
    const MINARI: &[&str] = &[
        "episode_0/observations",
        "episode_0/actions",
        "episode_0/rewards",
        "episode_0/infos/state/qpos",
        "episode_0/infos/state/qvel",
        "episode_0/infos/state/door_body_pos",
        "episode_1/observations",
        "episode_1/actions",
        "episode_x/observations",
    ];

    fn write(path: &Path, specs: &[Spec]) {
        let file = hdf5::File::create(path).unwrap();
        for s in specs {
            let (groups, name) = s.name.rsplit_once('/').unwrap_or(("", s.name));
            let mut group: hdf5::Group = (*file).clone();
            for part in groups.split('/').filter(|p| !p.is_empty()) {
                group = group
                    .group(part)
                    .or_else(|_| group.create_group(part))
                    .unwrap();
            }
            if group.link_exists(name) {
                continue;
            }
            let n: usize = s.shape.iter().product();
            let made = match s.kind {
                Kind::F64 => group
                    .new_dataset::<f64>()
                    .shape(s.shape.clone())
                    .create(name)
                    .and_then(|d| d.write_raw(&(0..n).map(|i| i as f64 * 0.1).collect::<Vec<_>>())),
                Kind::U8 => group
                    .new_dataset::<u8>()
                    .shape(s.shape.clone())
                    .create(name)
                    .and_then(|d| d.write_raw(&(0..n).map(|i| (i % 3) as u8).collect::<Vec<_>>())),
                Kind::Bool => group
                    .new_dataset::<bool>()
                    .shape(s.shape.clone())
                    .create(name)
                    .and_then(|d| d.write_raw(&(0..n).map(|i| i % 4 == 3).collect::<Vec<_>>())),
            };
            made.unwrap();
        }
    }

    /// What the property below found: observations (or a state field) with
    /// fewer rows than the actions were cut past their end.
    #[test]
    fn per_step_datasets_shorter_than_the_actions_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("door-human-v1.hdf5");
        let f64s = |name, shape: Vec<usize>| Spec {
            name,
            shape,
            kind: Kind::F64,
        };
        write(
            &path,
            &[
                f64s("observations", vec![1, 39]),
                f64s("actions", vec![2, 28]),
            ],
        );
        let err = load_d4rl(&path, Task::Door).unwrap_err().to_string();
        assert!(
            err.contains("`observations` has 1 steps, `actions` has 2"),
            "{err}"
        );
        let path = dir.path().join("door-human-v1-b.hdf5");
        write(
            &path,
            &[
                f64s("observations", vec![2, 39]),
                f64s("actions", vec![2, 28]),
                f64s("infos/qpos", vec![0, 30]),
            ],
        );
        let err = load_d4rl(&path, Task::Door).unwrap_err().to_string();
        assert!(err.contains("`infos/qpos` has 0 steps"), "{err}");
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: crate::testing::property_cases(48),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn d4rl_files_of_any_layout_load_or_are_refused(specs in specs(D4RL)) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("door-human-v1.hdf5");
            write(&path, &specs);
            let _ = load_d4rl(&path, Task::Door);
        }

        #[test]
        fn minari_files_of_any_layout_load_or_are_refused(specs in specs(MINARI)) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("main_data.hdf5");
            write(&path, &specs);
            let _ = load_minari(&path, Task::Door);
        }
    }
}
