//! Behaviour cloning: the imitation reference of the papers' tables.
//!
//!   a = pi_theta(s) = MLP(s)            (obs -> hidden -> hidden -> actions, ReLU)
//!   L(theta) = E_{(s_t, a_t) ~ D_train} mean_j (pi_theta(s_t)_j - a_t,j)^2
//!
//! trained with Adam over shuffled minibatches of the train split's primitive
//! (observation, action) pairs, the same split the codebooks were trained on.
//! No codebook and no environment: it acts one primitive step per decision,
//! a_t = clip(pi_theta(s_t), -1, 1), and is evaluated like every other agent
//! (`himaq eval`, the final seed range, the same distances to the test split).

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, TchError, Tensor};

use himaq_common::config::{BcConfig, NetworkInit};
use himaq_common::demos::Demonstration;

/// The cloned policy. Its variables are named as `himaq_common::nets::mlp`
/// names them under `policy`, so its file reads like the other policies'.
pub struct BcPolicy {
    pub vs: nn::VarStore,
    net: nn::Sequential,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl BcPolicy {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: usize, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let net = himaq_common::nets::mlp(vs.root() / "policy", obs_dim, hidden, act_dim, false);
        Self {
            vs,
            net,
            obs_dim,
            act_dim,
        }
    }

    /// Writes the policy's variables (from host memory, whatever the device).
    pub fn save(&self, path: &std::path::Path) -> Result<(), TchError> {
        let variables = crate::checkpoint::on_host(self.vs.variables().into_iter().collect());
        Tensor::write_safetensors(&variables, path)
    }

    /// A policy written by [`BcPolicy::save`].
    pub fn load(
        path: &std::path::Path,
        obs_dim: usize,
        act_dim: usize,
        hidden: usize,
    ) -> Result<Self, TchError> {
        let mut policy = Self::new(obs_dim, act_dim, hidden, Device::Cpu);
        policy.vs.load(path)?;
        Ok(policy)
    }

    /// The deterministic action for one observation, clipped to the actuators'
    /// range [-1, 1].
    pub fn act(&self, observation: &[f64]) -> Vec<f64> {
        let input = Tensor::from_slice(observation)
            .to_kind(Kind::Float)
            .view([1, self.obs_dim as i64])
            .to(self.vs.device());
        let out = tch::no_grad(|| self.net.forward(&input).clamp(-1.0, 1.0));
        Vec::<f64>::try_from(out.to_kind(Kind::Double).to(Device::Cpu).view([-1]))
            .expect("an action vector")
    }

    fn loss(&self, states: &Tensor, actions: &Tensor) -> Tensor {
        (self.net.forward(states) - actions)
            .square()
            .mean(Kind::Float)
    }
}

/// One epoch's losses (mean squared error per action dimension).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct EpochStats {
    pub epoch: usize,
    pub train_loss: f64,
    /// On the test split's pairs, which the policy never trains on.
    pub test_loss: f64,
}

/// The (observation, action) pairs of `demos` as two f32 tensors on `device`.
fn pairs(demos: &[&Demonstration], device: Device) -> (Tensor, Tensor) {
    let (mut states, mut actions) = (Vec::new(), Vec::new());
    let (mut rows, mut obs_dim, mut act_dim) = (0i64, 0i64, 0i64);
    for d in demos {
        states.extend(d.observations.data.iter().map(|&v| v as f32));
        actions.extend(d.actions.data.iter().map(|&v| v as f32));
        rows += d.actions.rows as i64;
        obs_dim = d.observations.cols as i64;
        act_dim = d.actions.cols as i64;
    }
    (
        Tensor::from_slice(&states).view([rows, obs_dim]).to(device),
        Tensor::from_slice(&actions)
            .view([rows, act_dim])
            .to(device),
    )
}

/// Trains a policy on `train`'s pairs for `cfg.epochs`, reporting each epoch
/// (with the loss on `test`) to `on_epoch`. `seed` fixes the initialisation
/// and the minibatch order.
pub fn train(
    cfg: &BcConfig,
    init: NetworkInit,
    train: &[&Demonstration],
    test: &[&Demonstration],
    device: Device,
    seed: u64,
    mut on_epoch: impl FnMut(&EpochStats),
) -> Result<BcPolicy, TchError> {
    let (states, actions) = pairs(train, device);
    let (test_states, test_actions) = pairs(test, device);
    let (rows, obs_dim) = (states.size()[0], states.size()[1] as usize);
    let act_dim = actions.size()[1] as usize;
    tch::manual_seed(seed as i64);
    let policy = BcPolicy::new(obs_dim, act_dim, cfg.hidden_dim, device);
    himaq_common::nets::initialise(&policy.vs, init);
    let mut opt = nn::Adam::default().build(&policy.vs, cfg.learning_rate)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<i64> = (0..rows).collect();
    for epoch in 1..=cfg.epochs {
        order.shuffle(&mut rng);
        let (mut total, mut batches) = (0.0, 0);
        for chunk in order.chunks(cfg.batch_size) {
            let index = Tensor::from_slice(chunk).to(device);
            let loss = policy.loss(
                &states.index_select(0, &index),
                &actions.index_select(0, &index),
            );
            opt.backward_step(&loss);
            total += loss.double_value(&[]);
            batches += 1;
        }
        let test_loss = if test_states.size()[0] > 0 {
            tch::no_grad(|| policy.loss(&test_states, &test_actions)).double_value(&[])
        } else {
            f64::NAN
        };
        on_epoch(&EpochStats {
            epoch,
            train_loss: total / batches.max(1) as f64,
            test_loss,
        });
    }
    Ok(policy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use himaq_common::demos::{DemoOrigin, Matrix};

    /// Actions that are a fixed linear map of the observations.
    fn linear_demo(steps: usize, offset: f64) -> Demonstration {
        let obs: Vec<f64> = (0..steps * 3)
            .map(|i| ((i as f64 + offset) * 0.37).sin())
            .collect();
        let act: Vec<f64> = obs
            .chunks(3)
            .flat_map(|o| [0.5 * o[0] - 0.2 * o[2], 0.3 * o[1]])
            .collect();
        Demonstration {
            observations: Matrix {
                rows: steps,
                cols: 3,
                data: obs,
            },
            actions: Matrix {
                rows: steps,
                cols: 2,
                data: act,
            },
            rewards: None,
            init_state: None,
            origin: DemoOrigin::Human,
        }
    }

    #[test]
    fn cloning_fits_the_demonstrated_actions_and_generalises_to_held_out_ones() {
        let _guard = crate::torch_rng_lock();
        let (a, b, held_out) = (
            linear_demo(200, 0.0),
            linear_demo(200, 7.0),
            linear_demo(100, 3.0),
        );
        let cfg = BcConfig {
            hidden_dim: 32,
            epochs: 60,
            batch_size: 64,
            ..BcConfig::default()
        };
        let mut epochs = Vec::new();
        let policy = train(
            &cfg,
            NetworkInit::Pytorch,
            &[&a, &b],
            &[&held_out],
            Device::Cpu,
            1,
            |e| epochs.push(*e),
        )
        .unwrap();
        assert_eq!(epochs.len(), 60);
        let (first, last) = (epochs[0], epochs[59]);
        assert!(
            last.train_loss < 0.1 * first.train_loss,
            "{first:?} -> {last:?}"
        );
        assert!(last.test_loss < 1e-3, "{last:?}");
        let action = policy.act(held_out.observations.row(5));
        let expected = held_out.actions.row(5);
        assert!((action[0] - expected[0]).abs() < 0.05 && (action[1] - expected[1]).abs() < 0.05);
        assert!(policy
            .act(&[100.0, -100.0, 0.0])
            .iter()
            .all(|v| v.abs() <= 1.0));
    }

    #[test]
    fn a_saved_policy_acts_the_same_when_loaded() {
        let _guard = crate::torch_rng_lock();
        let policy = BcPolicy::new(3, 2, 16, Device::Cpu);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("policy.safetensors");
        policy.save(&path).unwrap();
        let loaded = BcPolicy::load(&path, 3, 2, 16).unwrap();
        assert_eq!(policy.act(&[0.1, 0.2, 0.3]), loaded.act(&[0.1, 0.2, 0.3]));
        assert!(
            BcPolicy::load(&path, 4, 2, 16).is_err(),
            "a policy of other sizes is refused"
        );
    }
}
