//! Implicit Q-learning over codes (Kostrikov et al. 2022) with MAQ's settings:
//! `offline_updates` steps on the relabelled human windows alone, then online
//! fine-tuning on human and online data together (sampled uniformly over both).
//!
//! Per update, top to bottom:
//! 1. value:  expectile regression of V(s) onto min_k Q'_k(s, a) (expectile 0.7);
//! 2. critics: Q_k(s, a) onto r + gamma (1 - d) V(s');
//! 3. policy: advantage-weighted likelihood of the data's code,
//!    weights exp(temperature * (Q'(s, a) - V(s))) clamped at `max_weight`,
//!    plus `prior_kl_coefficient * KL(prior || policy)` towards MAQ's behaviour
//!    prior (fitted on the human windows before the first update, see
//!    [`super::behaviour_prior`]);
//! 4. Polyak-average the target critics.
//!
//! With `optimizer = "joint"` (MAQ's `MAQImplicitQLearning._update`) the four
//! losses are computed from the same parameters, so step 2's target reads V
//! before step 1 moves it, and summed as V + (Q1 + Q2) / 2 + policy + KL; one
//! Adam over all the networks takes one step, the gradient norm of all of them
//! clipped at `gradient_clip` together. With `"separate"` each network has its
//! own Adam and clip, and the steps run in the order above. The critics read
//! the code one-hot next to the state, as MAQ's do; `critic_layer_norm` puts a
//! LayerNorm after each hidden layer of the critics and the value network, which
//! bounds what they say about states never regressed (the last H states of each
//! demo, seen only as s'), through which plain critics can drift without limit.
//!
//! In `separate`, step 3 reads only values computed before steps 1 and 2 change
//! anything, so with `parallel` (the default) it runs on a second thread while
//! they run here: bit for bit the same numbers, see [`crate::parallel`].
//!
//! With `shared_replay` (MAQ's) the human windows sit in the online replay's
//! ring, which is all a batch is drawn from; else batches are drawn uniformly
//! over the human windows and the online replay together.

use std::collections::HashMap;

use himaq_common::config::{IqlConfig, IqlOptimizer, NetworkInit};
use himaq_common::policy::PolicyNet;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, TchError, Tensor};

use super::behaviour_prior::{kl_from_prior, BehaviourPrior, PriorFit};
use super::{
    counter, load_variables, named_variables, sample_uniform_over_both, Algorithm, Data,
    UpdateStats,
};
use crate::optim::{soft_update, Adam};
use crate::parallel::join;
use crate::replay::{Batch, Replay};
use himaq_common::nets::mlp;

/// Two critics Q(s, onehot(a)) -> scalar.
struct TwinQ {
    vs: nn::VarStore,
    q: [nn::Sequential; 2],
}

impl TwinQ {
    fn new(obs_dim: usize, codes: usize, hidden: usize, layer_norm: bool, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let q = [0, 1].map(|i| {
            mlp(
                vs.root() / format!("q{i}"),
                obs_dim + codes,
                hidden,
                1,
                layer_norm,
            )
        });
        Self { vs, q }
    }

    /// (2 x B) values of the taken codes.
    fn forward(&self, states: &Tensor, onehot: &Tensor) -> Tensor {
        let x = Tensor::cat(&[states, onehot], 1);
        Tensor::stack(&[self.q[0].forward(&x), self.q[1].forward(&x)], 0).squeeze_dim(2)
    }
}

/// IQL's optimizers (`iql.optimizer`).
enum Optimizers {
    /// One Adam over the policy, critics and value network (MAQ's).
    Joint(Adam),
    Separate {
        policy: Adam,
        critic: Adam,
        value: Adam,
    },
}

impl Optimizers {
    fn all_mut(&mut self) -> Vec<&mut Adam> {
        match self {
            Optimizers::Joint(opt) => vec![opt],
            Optimizers::Separate {
                policy,
                critic,
                value,
            } => vec![policy, critic, value],
        }
    }
}

pub struct Iql {
    cfg: IqlConfig,
    gamma: f64,
    codes: i64,
    policy: PolicyNet,
    critics: TwinQ,
    target_critics: TwinQ,
    value_vs: nn::VarStore,
    value: nn::Sequential,
    optimizers: Optimizers,
    /// MAQ's behaviour prior (None when `prior_kl_coefficient` is 0).
    prior: Option<BehaviourPrior>,
    updates: u64,
    /// The policy step on a second thread (same results).
    parallel: bool,
    /// Adam and Polyak averaging in one pass per parameter (`crate::fused`).
    fused: bool,
}

impl Iql {
    /// `policy` comes initialised; the critics, value network and prior are
    /// made here and initialised as `init` says.
    pub fn new(
        cfg: &IqlConfig,
        gamma: f64,
        policy: PolicyNet,
        init: NetworkInit,
        device: Device,
    ) -> Self {
        let (obs_dim, codes, hidden) = (policy.obs_dim, policy.codes(), policy.hidden);
        let layer_norm = cfg.critic_layer_norm;
        let critics = TwinQ::new(obs_dim, codes, hidden, layer_norm, device);
        himaq_common::nets::initialise(&critics.vs, init);
        let mut target_critics = TwinQ::new(obs_dim, codes, hidden, layer_norm, device);
        target_critics
            .vs
            .copy(&critics.vs)
            .expect("same critic layout");
        target_critics.vs.freeze();
        let value_vs = nn::VarStore::new(device);
        let value = mlp(value_vs.root() / "v", obs_dim, hidden, 1, layer_norm);
        himaq_common::nets::initialise(&value_vs, init);
        // Made last, so the other networks' initial weights do not depend on it.
        let prior = (cfg.prior_kl_coefficient > 0.0).then(|| {
            let prior = BehaviourPrior::new(obs_dim, codes, hidden, device);
            himaq_common::nets::initialise(&prior.vs, init);
            prior
        });
        let lr = cfg.learning_rate;
        let optimizers = match cfg.optimizer {
            IqlOptimizer::Joint => Optimizers::Joint(Adam::over(
                &[
                    ("actor", &policy.vs),
                    ("critics", &critics.vs),
                    ("value", &value_vs),
                ],
                lr,
            )),
            IqlOptimizer::Separate => Optimizers::Separate {
                policy: Adam::new(&policy.vs, lr),
                critic: Adam::new(&critics.vs, lr),
                value: Adam::new(&value_vs, lr),
            },
        };
        Self {
            optimizers,
            cfg: cfg.clone(),
            gamma,
            codes: codes as i64,
            policy,
            critics,
            target_critics,
            value_vs,
            value,
            prior,
            updates: 0,
            parallel: true,
            fused: true,
        }
    }

    /// Whether the optimizers and Polyak averaging use the fused pass (the
    /// default) or libtorch's op sequence.
    pub fn with_fused(mut self, fused: bool) -> Self {
        self.fused = fused;
        for opt in self.optimizers.all_mut() {
            opt.set_fused(fused);
        }
        self
    }

    /// Whether the policy step runs on a second thread beside the value and critic
    /// steps.
    pub fn with_parallel(mut self, parallel: bool) -> Self {
        self.parallel = parallel;
        self
    }

    /// Fits the behaviour prior on the human windows, once; None when there is
    /// no prior, it is fitted already, or there is no human data yet.
    pub fn fit_prior(&mut self, human: &Replay, rng: &mut ChaCha8Rng) -> Option<PriorFit> {
        let prior = self.prior.as_mut().filter(|prior| !prior.fitted)?;
        if human.is_empty() {
            return None;
        }
        let fit = prior.fit(human, &self.cfg, rng);
        tracing::info!(
            "behaviour prior fitted on {} human windows: {} epochs, cross-entropy {:.4}, \
             accuracy {:.1}%",
            fit.windows,
            fit.epochs,
            fit.final_loss,
            100.0 * fit.accuracy
        );
        Some(fit)
    }

    /// Offline: human data only. Online: uniform over human and online together
    /// (with `shared_replay`, the online replay holds both).
    fn sample(&self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<Batch> {
        let device = self.policy.vs.device();
        let n = self.cfg.batch_size;
        if self.cfg.shared_replay {
            return (data.online.len() >= n).then(|| data.online.sample(n, rng, device));
        }
        sample_uniform_over_both(data, n, rng, device)
    }

    /// One IQL step on a batch (with the prior's KL term once it is fitted).
    pub fn update_on(&mut self, b: &Batch) -> UpdateStats {
        let stats = match self.optimizers {
            Optimizers::Joint(_) => self.update_joint(b),
            Optimizers::Separate { .. } => self.update_separate(b),
        };
        self.updates += 1;
        stats
    }

    /// MAQ's step: every loss from the same parameters, one Adam, one clip.
    fn update_joint(&mut self, b: &Batch) -> UpdateStats {
        let onehot = b.codes.one_hot(self.codes).to_kind(Kind::Float);
        let target_q = tch::no_grad(|| {
            self.target_critics
                .forward(&b.states, &onehot)
                .amin(0, false)
        });
        // 1. Value: expectile regression onto the target critics' minimum.
        let v = self.value.forward(&b.states).squeeze_dim(1);
        let diff = &target_q - &v;
        let value_loss = ((diff.lt(0.0).to_kind(Kind::Float) - self.cfg.expectile).abs()
            * diff.square())
        .mean(Kind::Float);
        // 2. Critics onto r + gamma V(s'), V as it is before this step.
        let target: Tensor = tch::no_grad(|| {
            let next_v = self.value.forward(&b.next_states).squeeze_dim(1);
            &b.rewards + (&b.terminals * -1.0 + 1.0) * next_v * self.gamma
        });
        let q = self.critics.forward(&b.states, &onehot);
        // Q1's and Q2's MSE summed (the metric, as `separate` reports it); MAQ's
        // loss takes their mean.
        let critic_loss = (&q - target.unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sum(Kind::Float);
        // 3. Policy: advantage-weighted likelihood, plus the prior's KL.
        let weights = tch::no_grad(|| {
            (diff.detach() * self.cfg.temperature)
                .exp()
                .clamp_max(self.cfg.max_weight)
        });
        let log_probs = self.policy.logits(&b.states).log_softmax(1, Kind::Float);
        let prior_log_probs = self.prior_log_probs(&b.states);
        let (awr_loss, kl, entropy) = policy_terms(&log_probs, &b.codes, &weights, prior_log_probs);
        let mut loss = &value_loss + &critic_loss / 2.0 + &awr_loss;
        if let Some(kl) = &kl {
            loss = loss + kl * self.cfg.prior_kl_coefficient;
        }
        let Optimizers::Joint(opt) = &mut self.optimizers else {
            unreachable!("update_joint runs with the joint optimizer")
        };
        opt.backward_step_clip(&loss, self.cfg.gradient_clip);
        // 4. Target critics.
        soft_update(
            &mut self.target_critics.vs,
            &self.critics.vs,
            self.cfg.tau,
            self.fused,
        );
        self.stats(
            &value_loss,
            &critic_loss,
            &awr_loss,
            kl,
            entropy,
            &q,
            &weights,
        )
    }

    /// Each network its own Adam and clip, the steps in order (V, then Q from the
    /// new V), the policy's on a second thread.
    fn update_separate(&mut self, b: &Batch) -> UpdateStats {
        let onehot = b.codes.one_hot(self.codes).to_kind(Kind::Float);
        let target_q = tch::no_grad(|| {
            self.target_critics
                .forward(&b.states, &onehot)
                .amin(0, false)
        });

        // 1. V(s) towards the expectile of the target Q-values.
        let v = self.value.forward(&b.states).squeeze_dim(1);
        // The weights of step 3 (from V before its step).
        let weights = tch::no_grad(|| {
            ((&target_q - v.detach()) * self.cfg.temperature)
                .exp()
                .clamp_max(self.cfg.max_weight)
        });
        let prior_log_probs = self.prior_log_probs(&b.states);
        let Optimizers::Separate {
            policy: policy_opt,
            critic: critic_opt,
            value: value_opt,
        } = &mut self.optimizers
        else {
            unreachable!("update_separate runs with separate optimizers")
        };

        // 3. (on the second thread) advantage-weighted regression onto the data's
        //    codes, held near the behaviour prior.
        let (policy, clip, kl_coefficient) = (
            &mut self.policy,
            self.cfg.gradient_clip,
            self.cfg.prior_kl_coefficient,
        );
        let (states_there, codes_there, weights_there) = (
            b.states.shallow_clone(),
            b.codes.shallow_clone(),
            weights.shallow_clone(),
        );
        let policy_step = move || {
            let log_probs = policy.logits(&states_there).log_softmax(1, Kind::Float);
            let (awr_loss, kl, entropy) =
                policy_terms(&log_probs, &codes_there, &weights_there, prior_log_probs);
            let policy_loss = match &kl {
                Some(kl) => &awr_loss + kl * kl_coefficient,
                None => awr_loss.shallow_clone(),
            };
            policy_opt.backward_step_clip(&policy_loss, clip);
            (awr_loss, kl, entropy)
        };
        let value_and_critic_steps = || {
            let diff = &target_q - &v;
            let weight = (diff.lt(0.0).to_kind(Kind::Float) - self.cfg.expectile).abs();
            let value_loss = (weight * diff.square()).mean(Kind::Float);
            value_opt.backward_step_clip(&value_loss, self.cfg.gradient_clip);

            // 2. Q(s, a) towards r + gamma V(s').
            let target: Tensor = tch::no_grad(|| {
                let next_v = self.value.forward(&b.next_states).squeeze_dim(1);
                &b.rewards + (&b.terminals * -1.0 + 1.0) * next_v * self.gamma
            });
            let q = self.critics.forward(&b.states, &onehot);
            let critic_loss = (&q - target.unsqueeze(0))
                .square()
                .mean_dim(1, false, Kind::Float)
                .sum(Kind::Float);
            critic_opt.backward_step_clip(&critic_loss, self.cfg.gradient_clip);

            // 4. Target critics.
            soft_update(
                &mut self.target_critics.vs,
                &self.critics.vs,
                self.cfg.tau,
                self.fused,
            );
            (value_loss, critic_loss, q)
        };
        let ((value_loss, critic_loss, q), (awr_loss, kl, entropy)) =
            join(self.parallel, value_and_critic_steps, policy_step);
        self.stats(
            &value_loss,
            &critic_loss,
            &awr_loss,
            kl,
            entropy,
            &q,
            &weights,
        )
    }

    /// The fitted prior's log-probabilities at `states` (None before the fit or
    /// without a prior).
    fn prior_log_probs(&self, states: &Tensor) -> Option<Tensor> {
        self.prior
            .as_ref()
            .filter(|prior| prior.fitted)
            .map(|prior| prior.log_probs(states))
    }

    #[allow(clippy::too_many_arguments)]
    fn stats(
        &self,
        value_loss: &Tensor,
        critic_loss: &Tensor,
        awr_loss: &Tensor,
        kl: Option<Tensor>,
        entropy: Tensor,
        q: &Tensor,
        weights: &Tensor,
    ) -> UpdateStats {
        // With unscaled macro rewards most weights are near 0 or at the clamp,
        // and the policy step is then imitation of the codes above V, nothing
        // finer: worth seeing in the metrics.
        let clamped = weights
            .ge(self.cfg.max_weight)
            .to_kind(Kind::Float)
            .mean(Kind::Float);
        let mut stats = vec![
            ("value_loss", value_loss.double_value(&[])),
            ("critic_loss", critic_loss.double_value(&[])),
            ("policy_loss", awr_loss.double_value(&[])),
            ("q_mean", q.mean(Kind::Float).double_value(&[])),
            (
                "advantage_weight_mean",
                weights.mean(Kind::Float).double_value(&[]),
            ),
            ("advantage_weight_clamped", clamped.double_value(&[])),
            ("entropy", entropy.double_value(&[])),
        ];
        if let Some(kl) = kl {
            stats.push(("prior_kl", kl.double_value(&[])));
        }
        UpdateStats(stats)
    }
}

/// The policy's AWR loss on the data's codes, its KL from the prior (when there
/// is one) and its entropy, from its log-probabilities at the batch's states.
fn policy_terms(
    log_probs: &Tensor,
    codes: &Tensor,
    weights: &Tensor,
    prior_log_probs: Option<Tensor>,
) -> (Tensor, Option<Tensor>, Tensor) {
    let log_prob = log_probs
        .gather(1, &codes.unsqueeze(1), false)
        .squeeze_dim(1);
    let awr_loss = -(weights * log_prob).mean(Kind::Float);
    let kl = prior_log_probs.map(|prior| kl_from_prior(&prior, log_probs));
    // How much the policy still explores: its actors sample from it.
    let entropy = tch::no_grad(|| {
        -(log_probs.exp() * log_probs)
            .sum_dim_intlist(1, false, Kind::Float)
            .mean(Kind::Float)
    });
    (awr_loss, kl, entropy)
}

impl Algorithm for Iql {
    fn update(&mut self, data: &Data<'_>, rng: &mut ChaCha8Rng) -> Option<UpdateStats> {
        self.fit_prior(data.human, rng);
        let batch = self.sample(data, rng)?;
        Some(self.update_on(&batch))
    }

    fn offline_updates(&self) -> u64 {
        self.cfg.offline_updates
    }

    fn updates_per_decision(&self) -> f64 {
        self.cfg.updates_per_decision
    }

    fn policy(&self) -> &PolicyNet {
        &self.policy
    }

    fn q_of(&self, b: &Batch) -> Tensor {
        tch::no_grad(|| {
            let onehot = b.codes.one_hot(self.codes).to_kind(Kind::Float);
            self.critics
                .forward(&b.states, &onehot)
                .mean_dim(0, false, Kind::Float)
        })
    }

    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = named_variables(&self.policy.vs, "actor");
        out.extend(named_variables(&self.critics.vs, "critics"));
        out.extend(named_variables(&self.target_critics.vs, "target_critics"));
        out.extend(named_variables(&self.value_vs, "value"));
        match &self.optimizers {
            Optimizers::Joint(opt) => out.extend(opt.state_tensors("iql_opt")),
            Optimizers::Separate {
                policy,
                critic,
                value,
            } => {
                out.extend(policy.state_tensors("actor_opt"));
                out.extend(critic.state_tensors("critic_opt"));
                out.extend(value.state_tensors("value_opt"));
            }
        }
        if let Some(prior) = &self.prior {
            out.extend(named_variables(&prior.vs, "prior"));
            out.push(("iql.prior_fitted".into(), Tensor::from(prior.fitted as i64)));
        }
        out.push(("iql.updates".into(), Tensor::from(self.updates as i64)));
        out
    }

    fn load_state(&mut self, saved: &HashMap<String, Tensor>) -> Result<(), TchError> {
        load_variables(&mut self.policy.vs, saved, "actor")?;
        load_variables(&mut self.critics.vs, saved, "critics")?;
        load_variables(&mut self.target_critics.vs, saved, "target_critics")?;
        load_variables(&mut self.value_vs, saved, "value")?;
        match &mut self.optimizers {
            Optimizers::Joint(opt) => opt.load_state(saved, "iql_opt")?,
            Optimizers::Separate {
                policy,
                critic,
                value,
            } => {
                policy.load_state(saved, "actor_opt")?;
                critic.load_state(saved, "critic_opt")?;
                value.load_state(saved, "value_opt")?;
            }
        }
        self.updates = counter(saved, "iql.updates")? as u64;
        if let Some(prior) = &mut self.prior {
            if saved.contains_key("iql.prior_fitted") {
                load_variables(&mut prior.vs, saved, "prior")?;
                prior.fitted = counter(saved, "iql.prior_fitted")? != 0;
            } else {
                // A checkpoint of a build without the prior: it is fitted at
                // the next update, and the KL term applies from there on.
                tracing::warn!(
                    "the checkpoint has no behaviour prior; one is fitted on the human \
                     windows before the next update"
                );
            }
        }
        Ok(())
    }
}
