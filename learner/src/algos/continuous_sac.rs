//! SAC over primitive actions (Haarnoja et al. 2018, the learned-temperature
//! version) with a tanh-Gaussian actor: the paper's RLPD and SAC rows. With
//! `human_fraction > 0` this is reference RLPD (Ball et al. 2023,
//! `ikostrikov/rlpd` `SACLearner`): every batch is half online replay, half the
//! human demonstrations' one-step transitions, over an ensemble of LayerNorm
//! critics whose targets take the minimum of a random subset.
//!
//! Per critic step, top to bottom (`updates_per_step` of them per env step):
//! 1. target  y = r + gamma (1 - d) [min_{k in K'} Q'_k(s', a') - alpha log pi(a'|s')],
//!    a' ~ pi(.|s'), K' a random `target_subset` of the target critics (the
//!    entropy term only with `backup_entropy`);
//! 2. critics: mean over members and rows of (Q_k(s, a) - y)^2;
//! 3. Polyak-average the target critics (every critic step, as reference RLPD).
//!
//! Once per env step's worth of critic steps, on the last batch (reference
//! RLPD updates actor and temperature once after its UTD critic steps):
//! 4. actor: mean [alpha log pi(a~|s) - mean_k Q_k(s, a~)], a~ reparameterised;
//! 5. temperature: alpha (H - H_target), H = -mean log pi(a~|s),
//!    H_target = `target_entropy_per_dim` x act_dim.
//!
//! Noise comes from the learner's seeded generator (not libtorch's), so a resumed
//! run draws what an uninterrupted one would.

use std::collections::HashMap;

use himaq_common::config::{ContinuousSacConfig, NetworkInit};
use himaq_common::policy::{standard_normal, PolicyNet};
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, TchError, Tensor};

use super::networks::CriticEnsemble;
use super::{counter, load_named_state, named_state, Algorithm, Data, UpdateStats};
use crate::optim::{soft_update, Adam};
use crate::replay::Batch;

pub struct ContinuousSac {
    cfg: ContinuousSacConfig,
    /// Share of each batch from human data (0 for plain SAC).
    human_fraction: f64,
    gamma: f64,
    actor: PolicyNet,
    actor_opt: Adam,
    /// Q(s, a): each member an MLP over the state and action concatenated.
    critics: CriticEnsemble,
    critic_opt: Adam,
    target_critics: CriticEnsemble,
    /// ln(alpha), in its own store so that it has its own optimizer.
    temperature_vs: tch::nn::VarStore,
    log_temperature: Tensor,
    temperature_opt: Adam,
    target_entropy: f64,
    critic_steps: u64,
    /// Critic steps per actor and temperature step: one env step's worth.
    actor_every: u64,
}

impl ContinuousSac {
    /// `actor` comes initialised (a tanh-Gaussian policy); the critics are made
    /// here and initialised as `init` says, the target critics copied from them.
    pub fn new(
        cfg: &ContinuousSacConfig,
        human_fraction: f64,
        gamma: f64,
        actor: PolicyNet,
        init: NetworkInit,
        device: Device,
    ) -> Self {
        let act_dim = actor.act_dim();
        assert!(act_dim > 0, "continuous SAC needs a tanh-Gaussian policy");
        let make_critics = || {
            CriticEnsemble::new(
                cfg.critics,
                actor.obs_dim + act_dim,
                actor.hidden,
                1,
                cfg.critic_layer_norm,
                device,
            )
        };
        let critics = make_critics();
        himaq_common::nets::initialise(&critics.vs, init);
        let mut target_critics = make_critics();
        target_critics
            .vs
            .copy(&critics.vs)
            .expect("same critic layout");
        target_critics.vs.freeze();
        let temperature_vs = tch::nn::VarStore::new(device);
        let log_temperature = temperature_vs.root().var_copy(
            "log_temperature",
            &Tensor::from(cfg.initial_temperature.ln() as f32),
        );
        Self {
            actor_opt: Adam::new(&actor.vs, cfg.actor_learning_rate),
            critic_opt: Adam::new(&critics.vs, cfg.critic_learning_rate),
            temperature_opt: Adam::new(&temperature_vs, cfg.temperature_learning_rate),
            target_entropy: cfg.target_entropy_per_dim * act_dim as f64,
            actor_every: (cfg.updates_per_step.floor() as u64).max(1),
            cfg: cfg.clone(),
            human_fraction,
            gamma,
            actor,
            critics,
            target_critics,
            temperature_vs,
            log_temperature,
            critic_steps: 0,
        }
    }

    fn temperature(&self) -> f64 {
        self.log_temperature.double_value(&[]).exp()
    }

    /// Rows of each batch from online replay (the rest are human).
    fn online_rows(&self) -> usize {
        self.cfg.batch_size - ((self.cfg.batch_size as f64) * self.human_fraction).round() as usize
    }

    fn sample(&self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<Batch> {
        let batch = self.cfg.batch_size;
        let online = self.online_rows();
        let human = batch - online;
        if data.online.len() < online.max(1) || (human > 0 && data.human.is_empty()) {
            return None;
        }
        let online_rows = data.online.sample_indices(online, rng);
        let human_rows = data.human.sample_indices(human, rng);
        Some(Batch::gather(
            &[(data.online, &online_rows), (data.human, &human_rows)],
            self.actor.vs.device(),
        ))
    }

    /// One critic step on a given batch, then (when due) the actor and the
    /// temperature, in the order of the file's header. The actor's figures are
    /// in the stats of the updates that stepped it.
    pub fn update_on(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let alpha = self.temperature();
        let target = self.soft_target(b, alpha, rng);
        let (critic_loss, q_mean) = self.critic_step(b, &target);
        self.critic_steps += 1;
        soft_update(
            &mut self.target_critics.vs,
            &self.critics.vs,
            self.cfg.tau,
            true,
        );
        let mut stats = vec![
            ("critic_loss", critic_loss),
            ("q_mean", q_mean),
            ("target_mean", target.mean(Kind::Float).double_value(&[])),
            ("temperature", alpha),
        ];
        if self.critic_steps.is_multiple_of(self.actor_every) {
            let (actor_loss, entropy) = self.actor_step(b, alpha, rng);
            let loss = self.log_temperature.exp() * (entropy - self.target_entropy);
            self.temperature_opt.backward_step(&loss);
            stats.extend([("actor_loss", actor_loss), ("entropy", entropy)]);
        }
        UpdateStats(stats)
    }

    /// 1. The soft Bellman target through one sampled next action.
    fn soft_target(&self, b: &Batch, alpha: f64, rng: &mut ChaCha8Rng) -> Tensor {
        let rows = b.states.size()[0] as usize;
        let noise = standard_normal(rng, rows, self.actor.act_dim(), b.states.device());
        let picked = target_members(self.target_critics.len(), self.cfg.target_subset, rng);
        tch::no_grad(|| {
            let (next_actions, next_log_probs) =
                self.actor.sample_with_log_prob(&b.next_states, &noise);
            let chosen = self
                .target_critics
                .forward_some(&Tensor::cat(&[&b.next_states, &next_actions], 1), &picked)
                .squeeze_dim(2);
            let mut next_value = chosen.amin(0, false);
            if self.cfg.backup_entropy {
                next_value = next_value - next_log_probs * alpha;
            }
            &b.rewards + (&b.terminals * -1.0 + 1.0) * next_value * self.gamma
        })
    }

    /// 2. Every critic regresses onto the target. Returns the loss and the
    ///    critics' mean Q of the batch's actions.
    fn critic_step(&mut self, b: &Batch, target: &Tensor) -> (f64, f64) {
        let q = self
            .critics
            .forward(&Tensor::cat(&[&b.states, &b.actions], 1))
            .squeeze_dim(2);
        let loss = (&q - target.unsqueeze(0)).square().mean(Kind::Float);
        self.critic_opt.backward_step(&loss);
        (
            loss.double_value(&[]),
            q.mean(Kind::Float).double_value(&[]),
        )
    }

    /// 4. The actor against the ensemble's mean Q of its own reparameterised
    ///    actions. Returns its loss and the policy's entropy estimate.
    fn actor_step(&mut self, b: &Batch, alpha: f64, rng: &mut ChaCha8Rng) -> (f64, f64) {
        let rows = b.states.size()[0] as usize;
        let noise = standard_normal(rng, rows, self.actor.act_dim(), b.states.device());
        let (actions, log_probs) = self.actor.sample_with_log_prob(&b.states, &noise);
        let q = self
            .critics
            .forward(&Tensor::cat(&[&b.states, &actions], 1))
            .squeeze_dim(2)
            .mean_dim(0, false, Kind::Float);
        let loss = (&log_probs * alpha - q).mean(Kind::Float);
        // The critics' gradients from this loss are cleared by their next step.
        self.actor_opt.backward_step(&loss);
        let entropy = -log_probs.mean(Kind::Float).double_value(&[]);
        (loss.double_value(&[]), entropy)
    }
}

/// Indices of the target critics whose minimum makes a target: a random subset
/// (reference RLPD's `subsample_ensemble`), or all when the subset is all.
fn target_members(critics: usize, subset: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if subset >= critics {
        return (0..critics).collect();
    }
    sample(rng, critics, subset).into_vec()
}

impl Algorithm for ContinuousSac {
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        let b = self.sample(data, rng)?;
        Some(self.update_on(&b, rng))
    }

    fn updates_per_decision(&self) -> f64 {
        self.cfg.updates_per_step
    }

    fn policy(&self) -> &PolicyNet {
        &self.actor
    }

    fn q_of(&self, b: &Batch) -> Tensor {
        tch::no_grad(|| {
            self.critics
                .forward(&Tensor::cat(&[&b.states, &b.actions], 1))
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
                ("temperature", &self.temperature_vs),
            ],
            &[
                ("actor_opt", &self.actor_opt),
                ("critic_opt", &self.critic_opt),
                ("temperature_opt", &self.temperature_opt),
            ],
        );
        out.push((
            "continuous_sac.critic_steps".into(),
            Tensor::from(self.critic_steps as i64),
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
                ("temperature", &mut self.temperature_vs),
            ],
            &mut [
                ("actor_opt", &mut self.actor_opt),
                ("critic_opt", &mut self.critic_opt),
                ("temperature_opt", &mut self.temperature_opt),
            ],
        )?;
        self.critic_steps = counter(saved, "continuous_sac.critic_steps")? as u64;
        Ok(())
    }
}
