use super::*;
use crate::reference;
use rand::{Rng, SeedableRng};

fn shipped(task: Task) -> PathBuf {
    locate(task, None).expect("data/policies holds DAPG's four policies")
}

#[test]
fn the_four_shipped_policies_load_with_their_tasks_dimensions() {
    for task in Task::ALL {
        let policy = ExpertPolicy::load(&shipped(task), task).unwrap();
        assert_eq!(
            (policy.obs_dim(), policy.act_dim()),
            (task.obs_dim(), task.act_dim())
        );
        assert_eq!(policy.activation(), Activation::Tanh, "{task}");
        assert!(!policy.hidden_sizes().is_empty(), "{task}");
        let action = policy.mean_action(&vec![0.0; task.obs_dim()]);
        assert!(action.iter().all(|a| a.is_finite()), "{task}");
    }
}

#[test]
fn a_policy_for_another_task_is_refused_naming_both() {
    let err = ExpertPolicy::load(&shipped(Task::Pen), Task::Door)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("45-dim observations") && err.contains("door has 39"),
        "{err}"
    );
}

#[test]
fn demonstration_reading_still_refuses_torch_globals() {
    let bytes = std::fs::read(shipped(Task::Door)).unwrap();
    let err = pickle::parse(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("refusing global `mjrl.policies.gaussian_mlp.MLP`"),
        "{err}"
    );
}

#[test]
fn other_globals_and_functions_are_refused_by_name() {
    // pickle.dumps of os.system("ls"), protocol 3
    let system = b"\x80\x03cos\nsystem\nq\x00X\x02\x00\x00\x00lsq\x01\x85q\x02Rq\x03.";
    let err = pickle::parse_torch_module(system).unwrap_err().to_string();
    assert!(err.contains("refusing global `os.system`"), "{err}");
    // getattr(torch._C._VariableFunctions, "exec")
    let getattr =
        b"\x80\x02cbuiltins\ngetattr\nctorch._C\n_VariableFunctions\nX\x04\x00\x00\x00exec\x86R.";
    let err = pickle::parse_torch_module(getattr).unwrap_err().to_string();
    assert!(err.contains("refusing torch function `exec`"), "{err}");
    // getattr on anything else, e.g. getattr(os, ...) cannot even name `os`;
    // getattr(collections.OrderedDict, "fromkeys") names an allowed global.
    let other =
        b"\x80\x02cbuiltins\ngetattr\nccollections\nOrderedDict\nX\x08\x00\x00\x00fromkeys\x86R.";
    let err = pickle::parse_torch_module(other).unwrap_err().to_string();
    assert!(err.contains("only on torch._C._VariableFunctions"), "{err}");
}

#[test]
fn corrupt_storages_and_truncated_files_are_errors() {
    let bytes = std::fs::read(shipped(Task::Door)).unwrap();
    let magic = [0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46];
    let at = bytes.windows(magic.len()).position(|w| w == magic).unwrap();
    let mut bad_magic = bytes.clone();
    bad_magic[at + 2] ^= 0xff;
    let err = pickle::parse_torch_module(&bad_magic)
        .unwrap_err()
        .to_string();
    assert!(err.contains("legacy magic number"), "{err}");

    let err = pickle::parse_torch_module(&bytes[..bytes.len() / 2])
        .unwrap_err()
        .to_string();
    assert!(err.contains("truncated"), "{err}");

    // A storage claiming more elements than it holds: the first storage's size
    // in its persistent id is BININT2 1248 (32 x 39 weights of door's first layer).
    let size = [b'M', 0xe0, 0x04, b'N', b't'];
    let at = bytes.windows(size.len()).position(|w| w == size).unwrap();
    let mut bad_size = bytes.clone();
    bad_size[at + 1] = 0xe1;
    let err = pickle::parse_torch_module(&bad_size)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("holds 1248 elements, its id says 1249"),
        "{err}"
    );
}

/// Our mean action against PyTorch's, on the same pickle and random observations.
#[test]
fn mean_actions_equal_pytorchs_on_random_observations() {
    let Some(python) = reference::torch_python_if_installed() else {
        return;
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for task in Task::ALL {
        let path = shipped(task);
        let policy = ExpertPolicy::load(&path, task).unwrap();
        let observations: Vec<Vec<f64>> = (0..64)
            .map(|_| {
                (0..task.obs_dim())
                    .map(|_| rng.gen_range(-2.0..2.0))
                    .collect()
            })
            .collect();
        let request = serde_json::json!({ "policy": path, "observations": observations });
        let reply =
            reference::run_script_in(&python, "dapg_policy_reference.py", &request.to_string())
                .unwrap();
        let table =
            |key: &str| -> Vec<Vec<f64>> { serde_json::from_value(reply[key].clone()).unwrap() };
        let (exact, float32) = (table("mean_float64"), table("mean_float32"));
        let (mut gap64, mut gap32) = (0.0f64, 0.0f64);
        for (i, obs) in observations.iter().enumerate() {
            let ours = policy.mean_action(obs);
            for (j, a) in ours.iter().enumerate() {
                gap64 = gap64.max((a - exact[i][j]).abs());
                gap32 = gap32.max((a - float32[i][j]).abs() / (1.0 + a.abs()));
            }
        }
        let hidden: Vec<usize> = serde_json::from_value(reply["hidden_sizes"].clone()).unwrap();
        assert_eq!(policy.hidden_sizes(), hidden, "{task}");
        let log_std: Vec<f64> = serde_json::from_value(reply["log_std"].clone()).unwrap();
        assert_eq!(policy.log_std, log_std, "{task}");
        eprintln!(
            "{task}: max |ours - torch float64| {gap64:.2e}, relative to torch float32 {gap32:.2e}"
        );
        assert!(gap64 < 1e-6, "{task}: {gap64}");
        // PyTorch's own float32 forward differs from exact arithmetic by its
        // rounding (below 1e-6 relative on these observations).
        assert!(gap32 < 1e-5, "{task}: {gap32}");
    }
}
