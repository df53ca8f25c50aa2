//! Implicit Q-learning over primitive actions (Kostrikov et al. 2022): the
//! paper's IQL row, as MAQ's own IQL baseline trains it (`rlglab/maq`
//! `IQL/iql.py`, `ImplicitQLearning.train`, CORL's IQL): `offline_updates` steps
//! on the human data alone, then `updates_per_step` per env step on human and
//! online data together, sampled uniformly over both.
//!
//! Every network reads states normalised by the train split's moments (the
//! actor's input moments, see [`himaq_common::policy`]). Per update, top to
//! bottom:
//! 1. next values  V(s'), before anything moves;
//! 2. value:  expectile regression of V(s) onto min_k Q'_k(s, a) (expectile 0.7),
//!    advantage A = min_k Q'_k(s, a) - V(s);
//! 3. critics: each Q_k(s, a) onto r + gamma (1 - d) V(s'), the loss the mean of
//!    the two MSEs; then Polyak-average the target critics;
//! 4. actor: mean of exp(temperature * A) clamped at `max_weight`, times
//!    -log pi(a|s) of the data's action, the Gaussian's mean tanh(MLP(s)) and
//!    its log standard deviation one learned vector; its learning rate on
//!    PyTorch's cosine schedule over `offline_updates` (iql.py's
//!    `CosineAnnealingLR`, stepped every update, offline and online).
//!
//! Each network has its own Adam, without gradient clipping, as iql.py.

use std::collections::HashMap;

use himaq_common::config::{ContinuousIqlConfig, NetworkInit};
use himaq_common::nets::mlp;
use himaq_common::policy::PolicyNet;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, TchError, Tensor};

use super::networks::CriticEnsemble;
use super::{
    counter, load_named_state, named_state, sample_uniform_over_both, Algorithm, Data, UpdateStats,
};
use crate::optim::{soft_update, Adam};
use crate::replay::Batch;

/// Added to the train split's standard deviation before dividing (iql.py's
/// `compute_mean_std(..., eps=1e-3)`).
pub const STATE_STD_EPSILON: f64 = 1e-3;

pub struct ContinuousIql {
    cfg: ContinuousIqlConfig,
    gamma: f64,
    actor: PolicyNet,
    actor_opt: Adam,
    /// Twin Q(s, a), each an MLP over the normalised state and the action.
    critics: CriticEnsemble,
    critic_opt: Adam,
    target_critics: CriticEnsemble,
    value_vs: nn::VarStore,
    value: nn::Sequential,
    value_opt: Adam,
    updates: u64,
}

impl ContinuousIql {
    /// `actor` comes initialised (IQL's Gaussian, its input moments set); the
    /// critics and value network are made here and initialised as `init` says.
    pub fn new(
        cfg: &ContinuousIqlConfig,
        gamma: f64,
        actor: PolicyNet,
        init: NetworkInit,
        device: Device,
    ) -> Self {
        let (obs_dim, act_dim, hidden) = (actor.obs_dim, actor.act_dim(), actor.hidden);
        assert!(act_dim > 0, "continuous IQL needs a Gaussian policy");
        let layer_norm = cfg.critic_layer_norm;
        let make_critics =
            || CriticEnsemble::new(2, obs_dim + act_dim, hidden, 1, layer_norm, device);
        let critics = make_critics();
        himaq_common::nets::initialise(&critics.vs, init);
        let mut target_critics = make_critics();
        target_critics
            .vs
            .copy(&critics.vs)
            .expect("same critic layout");
        target_critics.vs.freeze();
        let value_vs = nn::VarStore::new(device);
        let value = mlp(value_vs.root() / "v", obs_dim, hidden, 1, layer_norm);
        himaq_common::nets::initialise(&value_vs, init);
        Self {
            actor_opt: Adam::new(&actor.vs, cfg.actor_learning_rate),
            critic_opt: Adam::new(&critics.vs, cfg.critic_learning_rate),
            value_opt: Adam::new(&value_vs, cfg.value_learning_rate),
            cfg: cfg.clone(),
            gamma,
            actor,
            critics,
            target_critics,
            value_vs,
            value,
            updates: 0,
        }
    }

    /// Uniform over the human data and the online replay together (iql.py keeps
    /// both in one buffer).
    fn sample(&self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<Batch> {
        let device = self.actor.vs.device();
        sample_uniform_over_both(data, self.cfg.batch_size, rng, device)
    }

    fn actor_learning_rate(&self, step: u64) -> f64 {
        let base = self.cfg.actor_learning_rate;
        match self.cfg.cosine_actor_schedule {
            true => cosine_learning_rate(base, step, self.cfg.offline_updates),
            false => base,
        }
    }

    /// One IQL update on a batch, in the order of the file's header.
    pub fn update_on(&mut self, b: &Batch) -> UpdateStats {
        let states = self.actor.normalised(&b.states);
        let next_states = self.actor.normalised(&b.next_states);
        let state_actions = Tensor::cat(&[&states, &b.actions], 1);
        // 1. V(s') before the value step.
        let next_v = tch::no_grad(|| self.value.forward(&next_states).squeeze_dim(1));
        // 2. Value: expectile regression onto the target critics' minimum.
        let target_q = tch::no_grad(|| {
            self.target_critics
                .forward(&state_actions)
                .squeeze_dim(2)
                .amin(0, false)
        });
        let advantage = &target_q - self.value.forward(&states).squeeze_dim(1);
        let expectile_weight = (advantage.lt(0.0).to_kind(Kind::Float) - self.cfg.expectile).abs();
        let value_loss = (expectile_weight * advantage.square()).mean(Kind::Float);
        self.value_opt.backward_step(&value_loss);
        // 3. Critics onto r + gamma (1 - d) V(s').
        let target = &b.rewards + (&b.terminals * -1.0 + 1.0) * next_v * self.gamma;
        let q = self.critics.forward(&state_actions).squeeze_dim(2);
        let critic_loss = (&q - target.unsqueeze(0)).square().mean(Kind::Float);
        self.critic_opt.backward_step(&critic_loss);
        soft_update(
            &mut self.target_critics.vs,
            &self.critics.vs,
            self.cfg.tau,
            true,
        );
        // 4. Actor: advantage-weighted log-likelihood of the data's actions.
        let weights = tch::no_grad(|| {
            (advantage.detach() * self.cfg.temperature)
                .exp()
                .clamp_max(self.cfg.max_weight)
        });
        let log_probs = self.actor.log_prob_of(&b.states, &b.actions);
        let actor_loss = (&weights * -&log_probs).mean(Kind::Float);
        self.actor_opt.learning_rate = self.actor_learning_rate(self.updates);
        self.actor_opt.backward_step(&actor_loss);
        self.updates += 1;
        let clamped = weights
            .ge(self.cfg.max_weight)
            .to_kind(Kind::Float)
            .mean(Kind::Float);
        UpdateStats(vec![
            ("value_loss", value_loss.double_value(&[])),
            ("critic_loss", critic_loss.double_value(&[])),
            ("policy_loss", actor_loss.double_value(&[])),
            ("q_mean", q.mean(Kind::Float).double_value(&[])),
            (
                "advantage_weight_mean",
                weights.mean(Kind::Float).double_value(&[]),
            ),
            ("advantage_weight_clamped", clamped.double_value(&[])),
            (
                "log_likelihood",
                log_probs.mean(Kind::Float).double_value(&[]),
            ),
            ("actor_learning_rate", self.actor_opt.learning_rate),
        ])
    }
}

impl Algorithm for ContinuousIql {
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        let b = self.sample(data, rng)?;
        Some(self.update_on(&b))
    }

    fn offline_updates(&self) -> u64 {
        self.cfg.offline_updates
    }

    fn updates_per_decision(&self) -> f64 {
        self.cfg.updates_per_step
    }

    fn policy(&self) -> &PolicyNet {
        &self.actor
    }

    fn q_of(&self, b: &Batch) -> Tensor {
        tch::no_grad(|| {
            let states = self.actor.normalised(&b.states);
            self.critics
                .forward(&Tensor::cat(&[&states, &b.actions], 1))
                .squeeze_dim(2)
                .mean_dim(0, false, Kind::Float)
        })
    }

    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = named_state(
            &[
                ("actor", &self.actor.vs),
                ("critics", &self.critics.vs),
                ("target_critics", &self.target_critics.vs),
                ("value", &self.value_vs),
            ],
            &[
                ("actor_opt", &self.actor_opt),
                ("critic_opt", &self.critic_opt),
                ("value_opt", &self.value_opt),
            ],
        );
        out.push((
            "continuous_iql.updates".into(),
            Tensor::from(self.updates as i64),
        ));
        out
    }

    fn load_state(&mut self, saved: &HashMap<String, Tensor>) -> Result<(), TchError> {
        load_named_state(
            saved,
            &mut [
                ("actor", &mut self.actor.vs),
                ("critics", &mut self.critics.vs),
                ("target_critics", &mut self.target_critics.vs),
                ("value", &mut self.value_vs),
            ],
            &mut [
                ("actor_opt", &mut self.actor_opt),
                ("critic_opt", &mut self.critic_opt),
                ("value_opt", &mut self.value_opt),
            ],
        )?;
        self.updates = counter(saved, "continuous_iql.updates")? as u64;
        Ok(())
    }
}

/// The learning rate at the `step`-th update (0-based) of PyTorch's
/// `CosineAnnealingLR` with `T_max = period` and `eta_min` 0, in closed form:
/// periodic past `period`, as the scheduler goes on past it. A period of 0 is
/// no schedule.
pub fn cosine_learning_rate(base: f64, step: u64, period: u64) -> f64 {
    if period == 0 {
        return base;
    }
    let phase = std::f64::consts::PI * step as f64 / period as f64;
    base * (1.0 + phase.cos()) / 2.0
}

/// The moments IQL's networks normalise states with: per dimension, the mean
/// and the (population) standard deviation plus [`STATE_STD_EPSILON`] of
/// `states` (rows of `obs_dim`, the offline data's s_t, as iql.py's dataset
/// `observations`), or 0 and 1 when `normalize` is off.
pub fn state_moments(states: &[f32], obs_dim: usize, normalize: bool) -> (Vec<f32>, Vec<f32>) {
    let rows = states.len() / obs_dim.max(1);
    if !normalize || rows == 0 {
        return (vec![0.0; obs_dim], vec![1.0; obs_dim]);
    }
    let n = rows as f64;
    let mut mean = vec![0.0f64; obs_dim];
    for row in states.chunks_exact(obs_dim) {
        for (m, &x) in mean.iter_mut().zip(row) {
            *m += f64::from(x) / n;
        }
    }
    let mut var = vec![0.0f64; obs_dim];
    for row in states.chunks_exact(obs_dim) {
        for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
            *v += (f64::from(x) - m).powi(2) / n;
        }
    }
    (
        mean.iter().map(|&m| m as f32).collect(),
        var.iter()
            .map(|&v| (v.sqrt() + STATE_STD_EPSILON) as f32)
            .collect(),
    )
}
