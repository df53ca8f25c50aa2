//! The pluggable update step the learner loop calls. The RL algorithms implement
//! it; [`BehaviourUpdate`] is the simplest one that exercises the loop.

use himaq_common::policy::PolicyNet;
use rand_chacha::ChaCha8Rng;
use tch::nn::OptimizerConfig;
use tch::{Kind, Tensor};

use crate::replay::Replay;

/// Losses and figures one update reports (for metrics).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct UpdateStats {
    pub loss: f64,
}

pub trait Update {
    /// One gradient step from replay; None when replay is too small yet.
    fn update(&mut self, replay: &Replay, rng: &mut ChaCha8Rng) -> Option<UpdateStats>;
    /// The policy the actors should act with.
    fn policy(&self) -> &PolicyNet;
}

/// Reward-weighted behaviour cloning of the codes in replay: a stand-in update
/// for the runtime, not an RL algorithm. It learns to prefer codes whose macro
/// reward beat the batch mean, so a working loop shows a learning signal.
pub struct BehaviourUpdate {
    policy: PolicyNet,
    opt: tch::nn::Optimizer,
    batch_size: usize,
}

impl BehaviourUpdate {
    pub fn new(policy: PolicyNet, learning_rate: f64, batch_size: usize) -> Self {
        let opt = tch::nn::Adam::default()
            .build(&policy.vs, learning_rate)
            .expect("Adam");
        Self {
            policy,
            opt,
            batch_size,
        }
    }
}

impl Update for BehaviourUpdate {
    fn update(&mut self, replay: &Replay, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        if replay.len() < self.batch_size {
            return None;
        }
        let idx = replay.sample_indices(self.batch_size, rng);
        let d = replay.obs_dim();
        let states: Vec<f32> = idx
            .iter()
            .flat_map(|&i| replay.states[i * d..(i + 1) * d].iter().copied())
            .collect();
        let codes: Vec<i64> = idx.iter().map(|&i| replay.codes[i]).collect();
        let rewards: Vec<f32> = idx.iter().map(|&i| replay.rewards[i]).collect();
        let device = self.policy.vs.device();
        let x = Tensor::from_slice(&states)
            .view([self.batch_size as i64, d as i64])
            .to(device);
        let codes = Tensor::from_slice(&codes).to(device);
        let r = Tensor::from_slice(&rewards).to(device);
        let advantage = (&r - r.mean(Kind::Float)) / (r.std(true) + 1e-6);
        let weights = advantage.clamp(0.0, 3.0);
        let log_probs = self
            .policy
            .logits(&x)
            .log_softmax(1, Kind::Float)
            .gather(1, &codes.unsqueeze(1), false)
            .squeeze_dim(1);
        let loss = -(log_probs * weights).mean(Kind::Float);
        self.opt.backward_step(&loss);
        Some(UpdateStats {
            loss: loss.double_value(&[]),
        })
    }

    fn policy(&self) -> &PolicyNet {
        &self.policy
    }
}
