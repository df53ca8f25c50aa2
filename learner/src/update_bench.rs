//! `himaq bench learner`: gradient updates per second of each RL algorithm on
//! replay of the real shapes (door: 39-dim states, 64 subaction codes, 28-dim
//! primitive actions), the learner's own code path without actors, so its speed
//! is seen apart from the runtime's. For RLPD and SAC over primitive actions an
//! update is one critic step (updates/s over env steps/s is the UTD ratio a
//! machine affords); for IQL over primitive actions, one step of every network.

use std::time::Instant;

use himaq_common::config::{
    self, ContinuousIqlConfig, ContinuousSacConfig, DiscreteSacConfig, IqlConfig, NetworkInit,
};
use himaq_common::policy::{PolicyHead, PolicyNet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Device;

use crate::algos::continuous_iql::ContinuousIql;
use crate::algos::continuous_sac::ContinuousSac;
use crate::algos::discrete_sac::DiscreteSac;
use crate::algos::iql::Iql;
use crate::algos::{Algorithm, Data};
use crate::replay::{Replay, Row};

/// The variants timed, as the learner builds them with the default config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// MAQ's RLPD: discrete SAC, two critics, half human batches.
    Rlpd,
    /// The same with LayerNorm critics (`sac.critic_layer_norm = true`).
    RlpdLayerNorm,
    /// Discrete SAC on online data only.
    Sac,
    /// IQL's update (offline and online share it).
    Iql,
    /// Reference RLPD over primitive actions (`[primitive_rlpd]`: 10 LayerNorm
    /// critics, batch 256, half human batches).
    PrimitiveRlpd,
    /// SAC over primitive actions (`[primitive_sac]`).
    PrimitiveSac,
    /// IQL over primitive actions (`[primitive_iql]`).
    PrimitiveIql,
}

impl Variant {
    pub const ALL: [Variant; 7] = [
        Variant::Rlpd,
        Variant::RlpdLayerNorm,
        Variant::Sac,
        Variant::Iql,
        Variant::PrimitiveRlpd,
        Variant::PrimitiveSac,
        Variant::PrimitiveIql,
    ];

    /// Whether the variant acts with primitive actions (its replay holds them).
    pub fn over_primitive_actions(self) -> bool {
        matches!(
            self,
            Variant::PrimitiveRlpd | Variant::PrimitiveSac | Variant::PrimitiveIql
        )
    }

    /// Whether the variant's update has the two-thread and fused switches (the
    /// updates over primitive actions run serially with the fused optimizer).
    pub fn has_update_switches(self) -> bool {
        !self.over_primitive_actions()
    }

    pub fn name(self) -> &'static str {
        match self {
            Variant::Rlpd => "rlpd",
            Variant::RlpdLayerNorm => "rlpd + layer norm",
            Variant::Sac => "sac",
            Variant::Iql => "iql",
            Variant::PrimitiveRlpd => "rlpd (primitive)",
            Variant::PrimitiveSac => "sac (primitive)",
            Variant::PrimitiveIql => "iql (primitive)",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct UpdateBenchRow {
    pub variant: Variant,
    pub batch_size: usize,
    /// Independent networks of an update on two threads at once.
    pub parallel: bool,
    /// Adam and Polyak averaging in one pass per parameter (`crate::fused`;
    /// CPU only: on a GPU libtorch's ops run whatever this says).
    pub fused: bool,
    /// `cpu` or `cuda:N`.
    pub device: String,
    pub updates: u64,
    pub updates_per_s: f64,
}

/// Random transitions of the given shape (the update's cost does not depend on
/// the values).
/// With `act_dim > 0` each transition also holds a random primitive action.
fn random_replay(
    len: usize,
    obs_dim: usize,
    codes: usize,
    act_dim: usize,
    rng: &mut ChaCha8Rng,
) -> Replay {
    let mut replay = Replay::with_actions(len, obs_dim, act_dim);
    for _ in 0..len {
        let state: Vec<f32> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let action: Vec<f32> = (0..act_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let row = Row {
            state: &state,
            code: rng.gen_range(0..codes as i64),
            reward: rng.gen_range(0.0..1.0),
            next_state: &next,
            terminal: rng.gen_bool(0.02),
        };
        replay.push_row_with_action(row, &action);
    }
    replay
}

/// The network sizes of a timed update.
#[derive(Debug, Clone, Copy)]
pub struct UpdateDims {
    pub obs_dim: usize,
    pub codes: usize,
    pub act_dim: usize,
    pub hidden: usize,
}

/// The algorithm `variant` names, as the learner builds it with the default
/// config, and its batch size.
fn build(variant: Variant, setup: UpdateSetup, dims: UpdateDims) -> (Box<dyn Algorithm>, usize) {
    let UpdateDims {
        obs_dim,
        codes,
        act_dim,
        hidden,
    } = dims;
    let device = setup.device;
    let primitive = match variant {
        Variant::PrimitiveRlpd => Some((ContinuousSacConfig::rlpd(), 0.5)),
        Variant::PrimitiveSac => Some((ContinuousSacConfig::sac(), 0.0)),
        _ => None,
    };
    if let Some((cfg, human_fraction)) = primitive {
        let policy = PolicyNet::tanh_gaussian(obs_dim, act_dim, hidden, device);
        let algo = ContinuousSac::new(
            &cfg,
            human_fraction,
            0.99,
            policy,
            NetworkInit::Pytorch,
            device,
        );
        return (Box::new(algo), cfg.batch_size);
    }
    if variant == Variant::PrimitiveIql {
        let cfg = ContinuousIqlConfig::default();
        let head = PolicyHead::primitive(config::Algorithm::Iql, act_dim);
        let policy = PolicyNet::with_head(obs_dim, head, hidden, device);
        let algo = ContinuousIql::new(&cfg, 0.99, policy, NetworkInit::Pytorch, device);
        return (Box::new(algo), cfg.batch_size);
    }
    let policy = PolicyNet::new(obs_dim, codes, hidden, device);
    if variant == Variant::Iql {
        // The prior's one-off fit (at the first update, in the warm-up) is
        // not what this times: one pass is enough to give the KL term.
        let cfg = IqlConfig {
            prior_epochs: 1,
            ..IqlConfig::default()
        };
        let algo = Iql::new(&cfg, 0.99, policy, NetworkInit::Pytorch, device)
            .with_parallel(setup.parallel)
            .with_fused(setup.fused);
        return (Box::new(algo), cfg.batch_size);
    }
    let sac = DiscreteSacConfig {
        critic_layer_norm: variant == Variant::RlpdLayerNorm,
        ..DiscreteSacConfig::default()
    };
    let human_fraction = if variant == Variant::Sac { 0.0 } else { 0.5 };
    let algo = DiscreteSac::new(
        &sac,
        human_fraction,
        0.99,
        policy,
        NetworkInit::Pytorch,
        device,
    )
    .with_parallel(setup.parallel)
    .with_fused(setup.fused);
    (Box::new(algo), sac.batch_size)
}

/// How one timed update runs.
#[derive(Debug, Clone, Copy)]
pub struct UpdateSetup {
    /// The update's independent networks on two threads at once.
    pub parallel: bool,
    /// The optimizer's one-pass loops instead of libtorch's op sequence.
    pub fused: bool,
    /// Where the networks, optimizer state and batches live (replay stays on
    /// the host, as in the learner).
    pub device: Device,
}

/// Updates per second of `variant` over about `seconds` (after a second of
/// warm-up), with the default hyperparameters and `dims`.
pub fn updates_per_second(
    variant: Variant,
    setup: UpdateSetup,
    dims: UpdateDims,
    seconds: f64,
) -> UpdateBenchRow {
    let UpdateSetup {
        parallel,
        fused,
        device,
    } = setup;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    tch::manual_seed(0);
    let act_dim = if variant.over_primitive_actions() {
        dims.act_dim
    } else {
        0
    };
    let online = random_replay(10_000, dims.obs_dim, dims.codes, act_dim, &mut rng);
    let human = random_replay(5_000, dims.obs_dim, dims.codes, act_dim, &mut rng);
    let (mut algo, batch_size) = build(variant, setup, dims);
    let data = Data {
        online: &online,
        human: &human,
    };
    // A second of warm-up: libtorch and BLAS grow their buffers at first.
    let warm_up = Instant::now();
    while warm_up.elapsed().as_secs_f64() < 1.0 {
        algo.update(&data, &mut rng).expect("replay holds a batch");
    }
    synchronize(device);
    let start = Instant::now();
    let mut updates = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        for _ in 0..10 {
            algo.update(&data, &mut rng).expect("replay holds a batch");
        }
        updates += 10;
    }
    // GPU kernels run behind the host: count only the updates that finished.
    synchronize(device);
    UpdateBenchRow {
        variant,
        batch_size,
        parallel,
        fused,
        device: match device {
            Device::Cuda(i) => format!("cuda:{i}"),
            _ => "cpu".to_string(),
        },
        updates,
        updates_per_s: updates as f64 / start.elapsed().as_secs_f64(),
    }
}

fn synchronize(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// One row of the subnormal bench: Adam steps per second over one parameter
/// vector, some of whose gradients are tiny.
#[derive(Debug, Clone, Serialize)]
pub struct SubnormalBenchRow {
    pub params: i64,
    /// Share of gradients at 1e-20, whose squares (1e-40) and so second moments
    /// are subnormal: what a nearly dead unit's weights give.
    pub tiny_gradient_share: f64,
    pub flushed: bool,
    pub steps_per_s: f64,
}

/// Adam steps per second (this crate's Adam, fused where it applies) over
/// `params` parameters with `tiny_gradient_share` of gradients at 1e-20, for
/// about `seconds`, with subnormals kept or flushed to zero on this thread (the
/// mode is restored to IEEE gradual underflow afterwards).
pub fn adam_steps_with_subnormals(
    params: i64,
    tiny_gradient_share: f64,
    flush: bool,
    seconds: f64,
) -> SubnormalBenchRow {
    use tch::{nn::VarStore, Kind, Tensor};
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let w = vs.root().randn_standard("w", &[params]);
    let pick = Tensor::rand([params], (Kind::Float, Device::Cpu));
    let gradient = Tensor::full([params], 1e-3, (Kind::Float, Device::Cpu)).where_self(
        &pick.ge(tiny_gradient_share),
        &Tensor::full([params], 1e-20, (Kind::Float, Device::Cpu)),
    );
    let mut adam = crate::optim::Adam::new(&vs, 3e-4);
    adam.zero_grad();
    (&w * &gradient).sum(Kind::Float).backward(); // d/dw = gradient, kept for every step
    himaq_common::torch_runtime::set_flush_denormals(flush);
    // Warm-up long enough for the tiny gradients' second moments to be subnormal
    // (the first step already makes them 1e-43).
    for _ in 0..20 {
        adam.step();
    }
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        adam.step();
        steps += 1;
    }
    let steps_per_s = steps as f64 / start.elapsed().as_secs_f64();
    himaq_common::torch_runtime::set_flush_denormals(false);
    SubnormalBenchRow {
        params,
        tiny_gradient_share,
        flushed: flush,
        steps_per_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_subnormal_bench_steps() {
        let _guard = crate::torch_rng_lock();
        for flush in [false, true] {
            let row = adam_steps_with_subnormals(10_000, 0.05, flush, 0.05);
            assert!(row.steps_per_s > 0.0, "{row:?}");
        }
    }

    /// Every variant the bench lists runs its update on the real shapes.
    #[test]
    fn every_variant_updates() {
        let _guard = crate::torch_rng_lock();
        for variant in Variant::ALL {
            for (parallel, fused) in [(false, false), (false, true), (true, true)] {
                let setup = UpdateSetup {
                    parallel,
                    fused,
                    device: Device::Cpu,
                };
                let dims = UpdateDims {
                    obs_dim: 39,
                    codes: 64,
                    act_dim: 28,
                    hidden: 32,
                };
                let row = updates_per_second(variant, setup, dims, 0.05);
                assert!(row.updates >= 10 && row.updates_per_s > 0.0, "{row:?}");
            }
        }
    }
}
