//! Discrete SAC over subaction codes (Christodoulou 2019; Zhou et al. 2024), as MAQ
//! and HiMAQ run it. With `human_fraction > 0` this is their "RLPD": every batch
//! is half online replay, half relabelled human windows (symmetric sampling).
//!
//! Per update, top to bottom:
//! 1. target  y = r + gamma (1 - d) sum_a' pi(a'|s') [min_k Q'_k(s', a') - alpha log pi(a'|s')]
//!    (the minimum over a random `target_subset` of the target critics);
//! 2. critics: sum_k mean (Q_k(s, a) - y)^2;
//! 3. actor:   mean sum_a pi(a|s) [alpha log pi(a|s) - Q(s, a)], Q the critics'
//!    minimum (two critics, MAQ) or mean (an ensemble, reference RLPD);
//! 4. temperature (optional): towards entropy `target_entropy_ratio * ln |codes|`;
//! 5. every `target_update_every` updates, Polyak-average the target critics.
//!
//! With `parallel` (the default) independent networks of these steps run on two
//! threads at once (the actor and half the critics here, the target critics and
//! the other half there; then each half's backward pass, Adam's halves, the
//! updated critics' halves, the actor's step beside Polyak's): bit for bit the
//! same numbers, see [`crate::parallel`].

use std::collections::HashMap;

use himaq_common::config::{DiscreteSacConfig, NetworkInit};
use himaq_common::policy::PolicyNet;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, TchError, Tensor};

use super::networks::{forward_members, CriticEnsemble};
use super::{counter, load_named_state, named_state, Algorithm, Data, UpdateStats};
use crate::optim::{soft_update, Adam};
use crate::parallel::join;
use crate::replay::Batch;

pub struct DiscreteSac {
    cfg: DiscreteSacConfig,
    /// Share of each batch from human data (0 for plain SAC).
    human_fraction: f64,
    gamma: f64,
    actor: PolicyNet,
    actor_opt: Adam,
    critics: CriticEnsemble,
    critic_opt: Adam,
    target_critics: CriticEnsemble,
    /// ln(alpha), in its own store so that it has its own optimizer.
    temperature_vs: tch::nn::VarStore,
    log_temperature: Tensor,
    temperature_opt: Adam,
    target_entropy: f64,
    updates: u64,
    /// Independent networks on two threads at once (same results).
    parallel: bool,
    /// Adam and Polyak averaging in one pass per parameter (`crate::fused`).
    fused: bool,
}

impl DiscreteSac {
    /// `actor` comes initialised; the critics are made here and initialised as
    /// `init` says, the target critics copied from them.
    pub fn new(
        cfg: &DiscreteSacConfig,
        human_fraction: f64,
        gamma: f64,
        actor: PolicyNet,
        init: NetworkInit,
        device: Device,
    ) -> Self {
        let (obs_dim, codes) = (actor.obs_dim, actor.codes());
        let hidden = actor.hidden;
        let make_critics = || {
            CriticEnsemble::new(
                cfg.critics,
                obs_dim,
                hidden,
                codes,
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
            &Tensor::from(cfg.temperature.max(1e-12).ln() as f32),
        );
        Self {
            actor_opt: Adam::new(&actor.vs, cfg.actor_learning_rate),
            critic_opt: Adam::new(&critics.vs, cfg.critic_learning_rate),
            temperature_opt: Adam::new(&temperature_vs, cfg.temperature_learning_rate),
            target_entropy: cfg.target_entropy_ratio * (codes as f64).ln(),
            cfg: cfg.clone(),
            human_fraction,
            gamma,
            actor,
            critics,
            target_critics,
            temperature_vs,
            log_temperature,
            updates: 0,
            parallel: true,
            fused: true,
        }
    }

    /// Whether independent networks of an update run on two threads at once.
    pub fn with_parallel(mut self, parallel: bool) -> Self {
        self.parallel = parallel;
        self
    }

    /// Whether the optimizers and Polyak averaging use the fused pass (the
    /// default) or libtorch's op sequence.
    pub fn with_fused(mut self, fused: bool) -> Self {
        self.fused = fused;
        for opt in [
            &mut self.actor_opt,
            &mut self.critic_opt,
            &mut self.temperature_opt,
        ] {
            opt.set_fused(fused);
        }
        self
    }

    fn temperature(&self) -> f64 {
        if self.cfg.learn_temperature {
            self.log_temperature.double_value(&[]).exp()
        } else {
            self.cfg.temperature
        }
    }

    /// Rows of each batch from online replay (the rest are human).
    fn online_rows(&self) -> usize {
        self.cfg.batch_size - ((self.cfg.batch_size as f64) * self.human_fraction).round() as usize
    }

    fn sample(&self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<Batch> {
        let device = self.actor.vs.device();
        let batch = self.cfg.batch_size;
        let online = self.online_rows();
        let human = batch - online;
        // MAQ starts updating once online replay holds a whole batch.
        if data.online.len() < batch || (human > 0 && data.human.is_empty()) {
            return None;
        }
        let online_rows = data.online.sample_indices(online, rng);
        let human_rows = data.human.sample_indices(human, rng);
        Some(Batch::gather(
            &[(data.online, &online_rows), (data.human, &human_rows)],
            device,
        ))
    }

    /// One update on a given batch (online rows first, then human rows), in the
    /// order of the file's header.
    pub fn update_on(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let alpha = self.temperature();
        let forward = self.forward(b, rng);
        let target = self.soft_target(b, &forward, alpha);
        let critics = self.critic_step(b, forward.q_members, &target);
        let (actor_loss, entropy) = self.actor_step(b, &forward.log_probs, alpha);
        if self.cfg.learn_temperature {
            let loss = &self.log_temperature * (entropy - self.target_entropy);
            self.temperature_opt.backward_step(&loss);
        }
        let mut stats = vec![
            ("critic_loss", critics.loss),
            ("actor_loss", actor_loss),
            (
                "q_mean",
                critics.q_taken.mean(Kind::Float).double_value(&[]),
            ),
            ("target_mean", target.mean(Kind::Float).double_value(&[])),
            ("entropy", entropy),
            ("temperature", alpha),
        ];
        stats.extend(self.human_half_stats(b, &forward.log_probs, &critics.q_all));
        UpdateStats(stats)
    }

    /// The forward passes nothing of this update changes, in two halves: here
    /// the actor (at s' for the target, at s for its own loss) and the first
    /// critics; there the target critics and the other critics.
    fn forward(&mut self, b: &Batch, rng: &mut ChaCha8Rng) -> Forward {
        let (front, back) = self.critics.halves_mut();
        let (actor, targets) = (&self.actor, &mut self.target_critics);
        let subset = self.cfg.target_subset;
        let (states_there, next_states_there) =
            (b.states.shallow_clone(), b.next_states.shallow_clone());
        let ((next_log_probs, log_probs, mut q_members), (next_q, q_back)) = join(
            self.parallel,
            || {
                let next_log_probs =
                    tch::no_grad(|| actor.logits(&b.next_states).log_softmax(1, Kind::Float));
                let log_probs = actor.logits(&b.states).log_softmax(1, Kind::Float);
                (next_log_probs, log_probs, forward_members(front, &b.states))
            },
            move || {
                let next_q =
                    tch::no_grad(|| target_minimum(targets, &next_states_there, subset, rng));
                (next_q, forward_members(back, &states_there))
            },
        );
        q_members.extend(q_back);
        Forward {
            next_log_probs,
            log_probs,
            next_q,
            q_members,
        }
    }

    /// 1. The soft Bellman target through the policy's expectation at s'.
    fn soft_target(&self, b: &Batch, f: &Forward, alpha: f64) -> Tensor {
        tch::no_grad(|| {
            let next_probs = f.next_log_probs.exp();
            let next_value = (next_probs * (&f.next_q - &f.next_log_probs * alpha))
                .sum_dim_intlist(1, false, Kind::Float);
            &b.rewards + (&b.terminals * -1.0 + 1.0) * next_value * self.gamma
        })
    }

    /// 2. Critics regress onto the target, each member's loss back-propagated on
    ///    the thread that computed its forward pass.
    fn critic_step(&mut self, b: &Batch, q_members: Vec<Tensor>, target: &Tensor) -> CriticStep {
        let codes = b.codes.unsqueeze(1);
        let q_taken: Vec<Tensor> = q_members
            .iter()
            .map(|q| q.gather(1, &codes, false).squeeze_dim(1))
            .collect();
        let losses: Vec<Tensor> = q_taken
            .iter()
            .map(|q| (q - target).square().mean(Kind::Float))
            .collect();
        let half = self.critics.front_len();
        let losses_there: Vec<Tensor> = losses[half..].iter().map(|l| l.shallow_clone()).collect();
        self.critic_opt.zero_grad();
        join(
            self.parallel,
            || losses[..half].iter().for_each(|l| l.backward()),
            move || losses_there.iter().for_each(|l| l.backward()),
        );
        self.critic_opt.step_on(self.parallel);
        CriticStep {
            loss: losses.iter().map(|l| l.double_value(&[])).sum(),
            q_all: Tensor::stack(&q_members, 0).detach(),
            q_taken: Tensor::stack(&q_taken, 0).detach(),
        }
    }

    /// 3. The actor: the expected soft advantage under its own distribution,
    ///    against the updated critics; its step beside (5, every
    ///    `target_update_every` updates) the target critics' Polyak step, since
    ///    neither reads what the other writes. Returns its loss and entropy.
    fn actor_step(&mut self, b: &Batch, log_probs: &Tensor, alpha: f64) -> (f64, f64) {
        let parallel = self.parallel;
        let (front, back) = self.critics.halves_mut();
        let states_there = b.states.shallow_clone();
        let (mut q_now, q_back) = join(
            parallel,
            || tch::no_grad(|| forward_members(front, &b.states)),
            move || tch::no_grad(|| forward_members(back, &states_there)),
        );
        q_now.extend(q_back);
        let q_pi = tch::no_grad(|| {
            let q = Tensor::stack(&q_now, 0);
            if q_now.len() <= 2 {
                q.amin(0, false)
            } else {
                q.mean_dim(0, false, Kind::Float)
            }
        });
        let probs = log_probs.exp();
        let actor_loss = (&probs * (log_probs * alpha - q_pi))
            .sum_dim_intlist(1, false, Kind::Float)
            .mean(Kind::Float);
        self.updates += 1;
        let polyak_due = self.updates.is_multiple_of(self.cfg.target_update_every);
        let (actor_opt, tau, fused) = (&mut self.actor_opt, self.cfg.tau, self.fused);
        let (online, targets) = (&self.critics.vs, &mut self.target_critics.vs);
        join(
            parallel,
            || actor_opt.backward_step(&actor_loss),
            move || {
                if polyak_due {
                    soft_update(targets, online, tau, fused);
                }
            },
        );
        let entropy = tch::no_grad(|| {
            -(&probs * log_probs)
                .sum_dim_intlist(1, false, Kind::Float)
                .mean(Kind::Float)
        });
        (actor_loss.double_value(&[]), entropy.double_value(&[]))
    }

    /// On the human rows: how often the policy's argmax is the human's code, and
    /// the critics' advantage of the human's code over the average code. Both
    /// rise as the networks learn what the human data shows: a learning signal a
    /// person (and the CI test) can read off the metrics.
    fn human_half_stats(
        &self,
        b: &Batch,
        log_probs: &Tensor,
        q_all: &Tensor,
    ) -> Vec<(&'static str, f64)> {
        let online = self.online_rows() as i64;
        let human_rows = b.states.size()[0] - online;
        if human_rows <= 0 {
            return Vec::new();
        }
        tch::no_grad(|| {
            let codes = b.codes.narrow(0, online, human_rows);
            let agree = log_probs
                .narrow(0, online, human_rows)
                .argmax(1, false)
                .eq_tensor(&codes)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[]);
            let q = q_all.amin(0, false).narrow(0, online, human_rows);
            let taken = q.gather(1, &codes.unsqueeze(1), false).squeeze_dim(1);
            let gap = (taken - q.mean_dim(1, false, Kind::Float))
                .mean(Kind::Float)
                .double_value(&[]);
            vec![("human_agreement", agree), ("human_advantage", gap)]
        })
    }
}

/// What the update's first forward passes give the later steps.
struct Forward {
    next_log_probs: Tensor,
    log_probs: Tensor,
    /// min over the target subset at s' (B x codes).
    next_q: Tensor,
    /// Each critic's Q at s (B x codes), with gradient.
    q_members: Vec<Tensor>,
}

/// What the critics' step leaves for the metrics.
struct CriticStep {
    /// The members' MSE losses, summed.
    loss: f64,
    /// Every member's Q at s (critics x B x codes).
    q_all: Tensor,
    /// Every member's Q of the batch's codes (critics x B).
    q_taken: Tensor,
}

/// min over a random subset of the target critics: (B x codes).
fn target_minimum(
    targets: &CriticEnsemble,
    next_states: &Tensor,
    subset: usize,
    rng: &mut ChaCha8Rng,
) -> Tensor {
    let all = targets.forward(next_states);
    let n = targets.len();
    let chosen = if subset < n {
        let picked: Vec<i64> = sample(rng, n, subset)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        all.index_select(0, &Tensor::from_slice(&picked).to(all.device()))
    } else {
        all
    };
    chosen.amin(0, false)
}

impl Algorithm for DiscreteSac {
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        let b = self.sample(data, rng)?;
        Some(self.update_on(&b, rng))
    }

    fn updates_per_decision(&self) -> f64 {
        self.cfg.updates_per_decision
    }

    fn policy(&self) -> &PolicyNet {
        &self.actor
    }

    fn q_of(&self, b: &Batch) -> Tensor {
        tch::no_grad(|| {
            self.critics
                .forward(&b.states)
                .gather(
                    2,
                    &b.codes
                        .view([1, -1, 1])
                        .expand([self.critics.len() as i64, -1, 1], false),
                    false,
                )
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
        out.push(("sac.updates".into(), Tensor::from(self.updates as i64)));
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
        self.updates = counter(saved, "sac.updates")? as u64;
        Ok(())
    }
}
