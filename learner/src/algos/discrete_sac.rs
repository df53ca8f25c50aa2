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

use std::collections::HashMap;

use himaq_common::config::DiscreteSacConfig;
use himaq_common::policy::PolicyNet;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, TchError, Tensor};

use super::networks::CriticEnsemble;
use super::{counter, load_variables, named_variables, Algorithm, Data, UpdateStats};
use crate::optim::{soft_update, Adam};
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
}

impl DiscreteSac {
    pub fn new(
        cfg: &DiscreteSacConfig,
        human_fraction: f64,
        gamma: f64,
        actor: PolicyNet,
        device: Device,
    ) -> Self {
        let (obs_dim, codes) = (actor.obs_dim, actor.codes);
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
        }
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
        let online_part = data.online.sample(online, rng, device);
        Some(if human == 0 {
            online_part
        } else {
            Batch::concat(online_part, data.human.sample(human, rng, device))
        })
    }

    /// min over a random subset of the target critics: (B x codes).
    fn target_minimum(&self, next_states: &Tensor, rng: &mut ChaCha8Rng) -> Tensor {
        let all = self.target_critics.forward(next_states);
        let n = self.target_critics.len();
        let chosen = if self.cfg.target_subset < n {
            let picked: Vec<i64> = sample(rng, n, self.cfg.target_subset)
                .into_iter()
                .map(|i| i as i64)
                .collect();
            all.index_select(0, &Tensor::from_slice(&picked).to(all.device()))
        } else {
            all
        };
        chosen.amin(0, false)
    }
}

impl Algorithm for DiscreteSac {
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        let b = self.sample(data, rng)?;
        let alpha = self.temperature();

        // 1. Soft Bellman target through the policy's expectation at s'.
        let target: Tensor = tch::no_grad(|| {
            let next_logits = self.actor.logits(&b.next_states);
            let next_log_probs = next_logits.log_softmax(1, Kind::Float);
            let next_probs = next_log_probs.exp();
            let next_q = self.target_minimum(&b.next_states, rng);
            let next_value = (next_probs * (next_q - next_log_probs * alpha)).sum_dim_intlist(
                1,
                false,
                Kind::Float,
            );
            &b.rewards + (&b.terminals * -1.0 + 1.0) * next_value * self.gamma
        });

        // 2. Critics regress onto it.
        let q_all = self.critics.forward(&b.states);
        let index = b
            .codes
            .view([1, -1, 1])
            .expand([q_all.size()[0], -1, 1], false);
        let q_taken = q_all.gather(2, &index, false).squeeze_dim(2);
        let critic_loss = (&q_taken - target.unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sum(Kind::Float);
        self.critic_opt.backward_step(&critic_loss);

        // 3. Actor: the expected soft advantage under its own distribution.
        let q_pi = tch::no_grad(|| {
            let q = self.critics.forward(&b.states);
            if self.critics.len() <= 2 {
                q.amin(0, false)
            } else {
                q.mean_dim(0, false, Kind::Float)
            }
        });
        let log_probs = self.actor.logits(&b.states).log_softmax(1, Kind::Float);
        let probs = log_probs.exp();
        let actor_loss = (&probs * (&log_probs * alpha - q_pi))
            .sum_dim_intlist(1, false, Kind::Float)
            .mean(Kind::Float);
        self.actor_opt.backward_step(&actor_loss);
        let entropy = tch::no_grad(|| {
            -(&probs * &log_probs)
                .sum_dim_intlist(1, false, Kind::Float)
                .mean(Kind::Float)
        })
        .double_value(&[]);

        // 4. Temperature towards the target entropy.
        if self.cfg.learn_temperature {
            let loss = &self.log_temperature * (entropy - self.target_entropy);
            self.temperature_opt.backward_step(&loss);
        }

        // 5. Target critics.
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.target_update_every) {
            soft_update(&mut self.target_critics.vs, &self.critics.vs, self.cfg.tau);
        }
        // How often the policy's argmax is the human's code on the human half: a
        // learning signal a person (and the CI test) can read off the metrics.
        let human_rows = b.states.size()[0] - self.online_rows() as i64;
        let mut extra = Vec::new();
        if human_rows > 0 {
            let agree = tch::no_grad(|| {
                log_probs
                    .narrow(0, self.online_rows() as i64, human_rows)
                    .argmax(1, false)
                    .eq_tensor(&b.codes.narrow(0, self.online_rows() as i64, human_rows))
                    .to_kind(Kind::Float)
                    .mean(Kind::Float)
                    .double_value(&[])
            });
            extra.push(("human_agreement", agree));
            // The critics' advantage of the human's code over the average code at
            // human states: rises above 0 as they learn what the human data shows.
            let gap = tch::no_grad(|| {
                let q =
                    q_all
                        .detach()
                        .amin(0, false)
                        .narrow(0, self.online_rows() as i64, human_rows);
                let taken = q.gather(
                    1,
                    &b.codes
                        .narrow(0, self.online_rows() as i64, human_rows)
                        .unsqueeze(1),
                    false,
                );
                (taken.squeeze_dim(1) - q.mean_dim(1, false, Kind::Float))
                    .mean(Kind::Float)
                    .double_value(&[])
            });
            extra.push(("human_advantage", gap));
        }
        let mut stats = vec![
            ("critic_loss", critic_loss.double_value(&[])),
            ("actor_loss", actor_loss.double_value(&[])),
            ("q_mean", q_taken.mean(Kind::Float).double_value(&[])),
            ("target_mean", target.mean(Kind::Float).double_value(&[])),
            ("entropy", entropy),
            ("temperature", alpha),
        ];
        stats.extend(extra);
        Some(UpdateStats(stats))
    }

    fn updates_per_decision(&self) -> f64 {
        self.cfg.updates_per_decision
    }

    fn policy(&self) -> &PolicyNet {
        &self.actor
    }

    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = named_variables(&self.actor.vs, "actor");
        out.extend(named_variables(&self.critics.vs, "critics"));
        out.extend(named_variables(&self.target_critics.vs, "target_critics"));
        out.extend(named_variables(&self.temperature_vs, "temperature"));
        out.extend(self.actor_opt.state_tensors("actor_opt"));
        out.extend(self.critic_opt.state_tensors("critic_opt"));
        out.extend(self.temperature_opt.state_tensors("temperature_opt"));
        out.push(("sac.updates".into(), Tensor::from(self.updates as i64)));
        out
    }

    fn load_state(&mut self, saved: &HashMap<String, Tensor>) -> Result<(), TchError> {
        load_variables(&mut self.actor.vs, saved, "actor")?;
        load_variables(&mut self.critics.vs, saved, "critics")?;
        load_variables(&mut self.target_critics.vs, saved, "target_critics")?;
        load_variables(&mut self.temperature_vs, saved, "temperature")?;
        self.actor_opt.load_state(saved, "actor_opt")?;
        self.critic_opt.load_state(saved, "critic_opt")?;
        self.temperature_opt.load_state(saved, "temperature_opt")?;
        self.updates = counter(saved, "sac.updates")? as u64;
        Ok(())
    }
}
