//! The learner on a GPU against the same learner on the CPU: one RLPD update
//! from the same weights on the same batch agrees to 1e-5 on every network and
//! optimizer moment, and a checkpoint written by either device continues on the
//! other (written to a file, read back, one more update on each agreeing).
//!
//! These need a CUDA device and the CUDA route of libtorch (`scripts/setup.sh
//! --cuda`); elsewhere each test says why it did not run and passes.

use std::collections::HashMap;

use himaq_common::config::{NetworkInit, TrainConfig};
use himaq_common::policy::PolicyNet;
use himaq_common::torch_runtime::TORCH_ROUTE;
use himaq_learner::algos::discrete_sac::DiscreteSac;
use himaq_learner::algos::Algorithm;
use himaq_learner::replay::Batch;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

const OBS: i64 = 39;
const CODES: i64 = 64;
const HIDDEN: i64 = 256;
const TOLERANCE: f64 = 1e-5;

fn cuda_or_say_why() -> Option<Device> {
    if tch::Cuda::is_available() {
        return Some(Device::Cuda(0));
    }
    eprintln!(
        "skipped: libtorch sees no CUDA device (this build links the {TORCH_ROUTE} route; scripts/setup.sh --cuda on a machine with a GPU runs these)"
    );
    None
}

/// RLPD as the paper preset has it, its networks drawn from `seed` on the CPU
/// and then placed on `device`.
fn rlpd(seed: i64, device: Device) -> DiscreteSac {
    let cfg = TrainConfig::default();
    let build = |device| {
        tch::manual_seed(seed);
        let policy = PolicyNet::new(OBS as usize, CODES as usize, HIDDEN as usize, device);
        DiscreteSac::new(
            &cfg.sac,
            0.5,
            cfg.train.gamma,
            policy,
            NetworkInit::Pytorch,
            device,
        )
    };
    let on_cpu = build(Device::Cpu);
    if device == Device::Cpu {
        return on_cpu;
    }
    let mut placed = build(device);
    placed
        .load_state(&as_map(on_cpu.state_tensors()))
        .expect("same shapes");
    placed
}

fn as_map(tensors: Vec<(String, Tensor)>) -> HashMap<String, Tensor> {
    tensors.into_iter().collect()
}

fn random_batch(n: i64, device: Device) -> Batch {
    tch::manual_seed(7);
    let opts = (Kind::Float, Device::Cpu);
    let batch = Batch {
        states: Tensor::randn([n, OBS], opts),
        codes: Tensor::randint(CODES, [n], (Kind::Int64, Device::Cpu)),
        rewards: Tensor::rand([n], opts) * 6.0 - 1.0,
        next_states: Tensor::randn([n, OBS], opts),
        terminals: Tensor::rand([n], opts).lt(0.1).to_kind(Kind::Float),
        // Updates over codes read no primitive action.
        actions: Tensor::zeros([n, 0], opts),
    };
    Batch {
        states: batch.states.to(device),
        codes: batch.codes.to(device),
        rewards: batch.rewards.to(device),
        next_states: batch.next_states.to(device),
        terminals: batch.terminals.to(device),
        actions: batch.actions.to(device),
    }
}

/// Every state tensor (networks, targets, Adam moments, counters) within
/// `TOLERANCE` of the other's, relative to 1 or the value's size.
fn assert_same_state(cpu: &dyn Algorithm, gpu: &dyn Algorithm) {
    let theirs = as_map(gpu.state_tensors());
    let mut compared = 0;
    for (name, ours) in cpu.state_tensors() {
        let other = theirs[&name].to_device(Device::Cpu).to_kind(Kind::Double);
        let ours = ours.to_kind(Kind::Double);
        let scale = ours.abs().max().double_value(&[]).max(1.0);
        let diff = (&ours - &other).abs().max().double_value(&[]);
        assert!(
            diff <= TOLERANCE * scale,
            "{name}: CPU and CUDA differ by {diff}"
        );
        compared += 1;
    }
    assert!(compared >= 12, "only {compared} tensors compared");
}

#[test]
fn one_rlpd_update_agrees_on_cpu_and_cuda() {
    let Some(card) = cuda_or_say_why() else {
        return;
    };
    let mut cpu = rlpd(1, Device::Cpu);
    let mut gpu = rlpd(1, card);
    assert_same_state(&cpu, &gpu);
    let batch_size = TrainConfig::default().sac.batch_size as i64;
    cpu.update_on(
        &random_batch(batch_size, Device::Cpu),
        &mut ChaCha8Rng::seed_from_u64(0),
    );
    gpu.update_on(
        &random_batch(batch_size, card),
        &mut ChaCha8Rng::seed_from_u64(0),
    );
    assert_same_state(&cpu, &gpu);
}

/// Trains on `from` for a few updates, writes the checkpoint's learner file,
/// loads it on `to`, and checks one more update agrees with `from`'s own.
fn continues_on_the_other_device(from: Device, to: Device) {
    let batch_size = TrainConfig::default().sac.batch_size as i64;
    let mut trained = rlpd(3, from);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..3 {
        trained.update_on(&random_batch(batch_size, from), &mut rng);
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("learner.safetensors");
    let on_host: Vec<(String, Tensor)> = trained
        .state_tensors()
        .into_iter()
        .map(|(name, t)| (name, t.to_device(Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&on_host, &file).unwrap();
    let mut resumed = rlpd(99, to);
    resumed
        .load_state(&as_map(Tensor::read_safetensors(&file).unwrap()))
        .unwrap();
    trained.update_on(
        &random_batch(batch_size, from),
        &mut ChaCha8Rng::seed_from_u64(2),
    );
    resumed.update_on(
        &random_batch(batch_size, to),
        &mut ChaCha8Rng::seed_from_u64(2),
    );
    assert_same_state(&trained, &resumed);
}

#[test]
fn a_checkpoint_from_the_cpu_continues_on_cuda() {
    if let Some(card) = cuda_or_say_why() {
        continues_on_the_other_device(Device::Cpu, card);
    }
}

#[test]
fn a_checkpoint_from_cuda_continues_on_the_cpu() {
    if let Some(card) = cuda_or_say_why() {
        continues_on_the_other_device(card, Device::Cpu);
    }
}

/// Runs everywhere: the same round trip on the CPU alone, so the test's own
/// logic is checked on machines without a GPU.
#[test]
fn a_checkpoint_continues_on_the_same_device() {
    continues_on_the_other_device(Device::Cpu, Device::Cpu);
}
