//! Parity of the learner's updates with MAQ's: one RLPD, SAC and IQL update in
//! `paper` configuration against the same update written in PyTorch from a
//! reading of MAQ's code (`scripts/reference/update_reference.py`), from the same
//! weights on the same batch: the losses and every updated network (targets
//! included) agree to 1e-5. RLPD and SAC move their target critics every second
//! update (MAQ's `target_update_freq`), so they are checked once as MAQ runs them
//! and once with the targets moving at the first update.
//!
//! Adam's first step is lr g / (|g| + 1e-8). Where a gradient cancels to within
//! a few eps of zero (float32 gives 4e-10 for one entry that float64 gives as
//! 7.5e-10), round-off decides that step's size, on either side; such entries
//! (|g| < 1e-6 in the reference) are held to Adam's largest step, lr, instead,
//! and counted. One update, not several: after it, both sides carry that noise.
//!
//! The PyTorch reference is optional (`scripts/setup.sh --with-torch-reference`,
//! 4.7 GB): without it these tests say so and pass.

use std::collections::HashMap;
use std::path::Path;

use himaq_common::config::{DiscreteSacConfig, IqlConfig, NetworkInit, TrainConfig};
use himaq_common::policy::PolicyNet;
use himaq_learner::algos::discrete_sac::DiscreteSac;
use himaq_learner::algos::iql::Iql;
use himaq_learner::algos::{Algorithm, UpdateStats};
use himaq_learner::replay::{Batch, Replay, Row};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

const OBS: i64 = 39;
const CODES: i64 = 64;
const HIDDEN: i64 = 256;
const TOLERANCE: f64 = 1e-5;
/// Gradients below this are round-off-decided for Adam's step (see above).
const GRADIENT_FLOOR: f64 = 1e-6;

/// A batch of `n` random transitions, a tenth of them terminal.
fn random_batch(n: i64) -> Batch {
    let opts = (Kind::Float, Device::Cpu);
    Batch {
        states: Tensor::randn([n, OBS], opts),
        codes: Tensor::randint(CODES, [n], (Kind::Int64, Device::Cpu)),
        rewards: Tensor::rand([n], opts) * 6.0 - 1.0,
        next_states: Tensor::randn([n, OBS], opts),
        terminals: Tensor::rand([n], opts).lt(0.1).to_kind(Kind::Float),
        // Updates over codes read no primitive action.
        actions: Tensor::zeros([n, 0], opts),
    }
}

fn write_batch(batch: &Batch, path: &Path) {
    Tensor::write_npz(
        &[
            ("states", &batch.states),
            ("codes", &batch.codes),
            ("rewards", &batch.rewards),
            ("next_states", &batch.next_states),
            ("terminals", &batch.terminals),
        ],
        path,
    )
    .unwrap();
}

/// The networks among an algorithm's state tensors (not the optimizer moments).
fn networks(algo: &dyn Algorithm) -> Vec<(String, Tensor)> {
    algo.state_tensors()
        .into_iter()
        .filter(|(name, _)| {
            ["actor.", "critics.", "target_critics.", "value.", "prior."]
                .iter()
                .any(|p| name.starts_with(p))
        })
        .collect()
}

/// Writes the inputs, runs the reference, returns what it wrote.
fn run_reference(
    python: &Path,
    dir: &Path,
    config: serde_json::Value,
    init: &[(String, Tensor)],
    batches: &[Batch],
) -> HashMap<String, Tensor> {
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
    Tensor::write_npz(init, dir.join("init.npz")).unwrap();
    for (i, b) in batches.iter().enumerate() {
        write_batch(b, &dir.join(format!("batch{i}.npz")));
    }
    let out = std::process::Command::new(python)
        .arg(himaq_common::reference::reference_script(
            "update_reference.py",
        ))
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Tensor::read_npz(dir.join("reference.npz"))
        .unwrap()
        .into_iter()
        .collect()
}

fn stat(stats: &UpdateStats, name: &str) -> f64 {
    stats
        .0
        .iter()
        .find(|(n, _)| *n == name)
        .unwrap_or_else(|| panic!("no {name} in {stats:?}"))
        .1
}

fn assert_close(what: &str, ours: f64, theirs: f64) {
    assert!(
        (ours - theirs).abs() <= TOLERANCE * theirs.abs().max(1.0),
        "{what}: ours {ours}, PyTorch's {theirs}"
    );
}

/// Every network tensor within 1e-5 of the reference's, but entries whose
/// gradient is below `GRADIENT_FLOOR` (within `max_step` there).
fn assert_same_networks(
    ours: &[(String, Tensor)],
    theirs: &HashMap<String, Tensor>,
    max_step: f64,
) {
    let (mut compared, mut entries, mut noisy) = (0, 0, 0);
    for (name, t) in ours {
        if name.starts_with("prior.") {
            continue; // frozen, not written back
        }
        let r = theirs
            .get(name)
            .unwrap_or_else(|| panic!("the reference has no {name}"));
        let diff = (t.to_kind(Kind::Double) - r.to_kind(Kind::Double)).abs();
        let round_off = match theirs.get(&format!("grad_abs.{name}")) {
            Some(g) => g.to_kind(Kind::Double).lt(GRADIENT_FLOOR),
            None => diff.zeros_like().to_kind(Kind::Bool),
        };
        let exact = diff.masked_fill(&round_off, 0.0).max().double_value(&[]);
        assert!(exact <= TOLERANCE, "{name} differs by {exact}");
        let loose = diff.max().double_value(&[]);
        assert!(
            loose <= max_step,
            "{name} differs by {loose}, more than a step"
        );
        noisy += (round_off.logical_and(&diff.gt(TOLERANCE)))
            .sum(Kind::Int64)
            .int64_value(&[]);
        entries += diff.numel();
        compared += 1;
    }
    assert!(compared >= 12, "only {compared} tensors compared");
    // A handful at most: a systematic difference would touch many.
    assert!(
        noisy as f64 <= 1e-3 * entries as f64,
        "{noisy} of {entries} entries differ by more than {TOLERANCE} where |g| < {GRADIENT_FLOOR}"
    );
    eprintln!(
        "{compared} tensors, {entries} entries: all within {TOLERANCE} but {noisy} whose |g| < {GRADIENT_FLOOR}, within {max_step}"
    );
}

fn discrete_sac_parity(human_fraction: f64, target_update_every: u64) {
    let Some(python) = himaq_common::reference::torch_python_if_installed() else {
        return;
    };
    tch::set_num_threads(1);
    let cfg = TrainConfig::default(); // the paper protocol
    let sac = DiscreteSacConfig {
        target_update_every,
        ..cfg.sac.clone()
    };
    tch::manual_seed(1);
    let policy = PolicyNet::new(OBS as usize, CODES as usize, HIDDEN as usize, Device::Cpu);
    himaq_common::nets::initialise(&policy.vs, NetworkInit::Pytorch);
    let mut algo = DiscreteSac::new(
        &sac,
        human_fraction,
        cfg.train.gamma,
        policy,
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    let init = networks(&algo);
    let batches = [random_batch(sac.batch_size as i64)];
    let dir = tempfile::tempdir().unwrap();
    let config = serde_json::json!({
        "algo": "rlpd", "obs_dim": OBS, "codes": CODES, "hidden": HIDDEN,
        "actor_lr": sac.actor_learning_rate, "critic_lr": sac.critic_learning_rate,
        "alpha": sac.temperature, "gamma": cfg.train.gamma, "tau": sac.tau,
        "target_update_every": sac.target_update_every,
    });
    let reference = run_reference(&python, dir.path(), config, &init, &batches);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (i, b) in batches.iter().enumerate() {
        let stats = algo.update_on(b, &mut rng);
        let theirs = |key: &str| reference[&format!("loss{i}.{key}")].double_value(&[]);
        assert_close(
            &format!("update {i} critic loss"),
            stat(&stats, "critic_loss"),
            theirs("critic"),
        );
        assert_close(
            &format!("update {i} actor loss"),
            stat(&stats, "actor_loss"),
            theirs("actor"),
        );
    }
    let max_step = sac.critic_learning_rate.max(sac.actor_learning_rate);
    assert_same_networks(&networks(&algo), &reference, max_step);
}

#[test]
fn rlpd_update_matches_maqs_in_pytorch() {
    let cfg = TrainConfig::default();
    assert_eq!(cfg.sac.target_update_every, 2);
    discrete_sac_parity(cfg.rlpd.human_fraction, 2);
    discrete_sac_parity(cfg.rlpd.human_fraction, 1);
}

#[test]
fn sac_update_matches_maqs_in_pytorch() {
    discrete_sac_parity(0.0, 2);
    discrete_sac_parity(0.0, 1);
}

#[test]
fn iql_update_matches_maqs_in_pytorch() {
    let Some(python) = himaq_common::reference::torch_python_if_installed() else {
        return;
    };
    let cfg = TrainConfig::default();
    let iql_cfg: IqlConfig = IqlConfig {
        prior_epochs: 1,
        ..cfg.iql.clone()
    };
    tch::manual_seed(2);
    let policy = PolicyNet::new(OBS as usize, CODES as usize, HIDDEN as usize, Device::Cpu);
    himaq_common::nets::initialise(&policy.vs, NetworkInit::Pytorch);
    let mut algo = Iql::new(
        &iql_cfg,
        cfg.train.gamma,
        policy,
        NetworkInit::Pytorch,
        Device::Cpu,
    );
    // The behaviour prior, fitted once on human windows, then frozen.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let human = random_batch(256);
    let mut windows = Replay::new(256, OBS as usize);
    let states = Vec::<f32>::try_from(human.states.flatten(0, -1)).unwrap();
    let codes = Vec::<i64>::try_from(&human.codes).unwrap();
    for (i, &code) in codes.iter().enumerate() {
        let state = &states[i * OBS as usize..(i + 1) * OBS as usize];
        windows.push_row(Row {
            state,
            code,
            reward: 0.0,
            next_state: state,
            terminal: false,
        });
    }
    assert!(algo.fit_prior(&windows, &mut rng).is_some());
    let init = networks(&algo);
    let batches = [random_batch(iql_cfg.batch_size as i64)];
    let dir = tempfile::tempdir().unwrap();
    let config = serde_json::json!({
        "algo": "iql", "obs_dim": OBS, "codes": CODES, "hidden": HIDDEN,
        "lr": iql_cfg.learning_rate, "gamma": cfg.train.gamma, "tau": iql_cfg.tau,
        "expectile": iql_cfg.expectile, "temperature": iql_cfg.temperature,
        "max_weight": iql_cfg.max_weight, "gradient_clip": iql_cfg.gradient_clip,
        "kl_coefficient": iql_cfg.prior_kl_coefficient,
    });
    let reference = run_reference(&python, dir.path(), config, &init, &batches);
    for (i, b) in batches.iter().enumerate() {
        let stats = algo.update_on(b);
        // MAQ's loss: V + (Q1 + Q2) / 2 + AWR + coefficient x KL.
        let total = stat(&stats, "value_loss")
            + stat(&stats, "critic_loss") / 2.0
            + stat(&stats, "policy_loss")
            + iql_cfg.prior_kl_coefficient * stat(&stats, "prior_kl");
        let theirs = reference[&format!("loss{i}.total")].double_value(&[]);
        assert_close(&format!("update {i} total loss"), total, theirs);
    }
    assert_same_networks(&networks(&algo), &reference, iql_cfg.learning_rate);
}
