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
