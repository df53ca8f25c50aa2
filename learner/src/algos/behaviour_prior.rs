//! MAQ's behaviour prior for IQL: a classifier of the code each human window was
//! relabelled with, fitted once on the human data before IQL's first update, then
//! frozen. IQL's policy loss adds `prior_kl_coefficient * KL(prior || policy)`,
//! which keeps the policy near the demonstrators' code distribution where the
//! advantage weights say little (MAQ's `PriorNet`, `prior_train.py` and its
//! `bm_loss_coefficient`).

use himaq_common::config::IqlConfig;
use himaq_common::nets::mlp;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::optim::Adam;
use crate::replay::Replay;

/// How a fit went, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorFit {
    pub windows: usize,
    pub epochs: usize,
    /// Mean cross-entropy over the last epoch's batches.
    pub final_loss: f64,
    /// Share of the windows whose code is the prior's most likely one.
    pub accuracy: f64,
}

pub struct BehaviourPrior {
    pub(super) vs: nn::VarStore,
    net: nn::Sequential,
    /// Whether `fit` has run (the KL term applies from then on).
    pub fitted: bool,
}

impl BehaviourPrior {
    /// obs -> hidden -> hidden -> code logits, like the policy.
    pub fn new(obs_dim: usize, codes: usize, hidden: usize, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let net = mlp(vs.root() / "prior", obs_dim, hidden, codes, false);
        Self {
            vs,
            net,
            fitted: false,
        }
    }

    /// Log-probabilities of every code (no gradient: the prior stays frozen).
    pub fn log_probs(&self, states: &Tensor) -> Tensor {
        tch::no_grad(|| self.net.forward(states).log_softmax(1, Kind::Float))
    }

    /// Cross-entropy fit on every window of `human` (shuffled each epoch with
    /// `rng`), with MAQ's schedule: the learning rate divided by 1 + epoch / 5.
    pub fn fit(&mut self, human: &Replay, cfg: &IqlConfig, rng: &mut ChaCha8Rng) -> PriorFit {
        let device = self.vs.device();
        let mut opt = Adam::new(&self.vs, cfg.prior_learning_rate);
        let mut order: Vec<usize> = (0..human.len()).collect();
        let mut final_loss = f64::NAN;
        for epoch in 0..cfg.prior_epochs {
            opt.learning_rate = cfg.prior_learning_rate / (1 + epoch / 5) as f64;
            order.shuffle(rng);
            let (mut loss_sum, mut batches) = (0.0, 0);
            for chunk in order.chunks(cfg.prior_batch_size) {
                let b = human.batch(chunk, device);
                let loss = self
                    .net
                    .forward(&b.states)
                    .cross_entropy_for_logits(&b.codes);
                opt.backward_step(&loss);
                loss_sum += loss.double_value(&[]);
                batches += 1;
            }
            final_loss = loss_sum / batches.max(1) as f64;
        }
        let all: Vec<usize> = (0..human.len()).collect();
        let b = human.batch(&all, device);
        let hits = tch::no_grad(|| {
            self.net
                .forward(&b.states)
                .argmax(1, false)
                .eq_tensor(&b.codes)
                .sum(Kind::Int64)
                .int64_value(&[])
        });
        self.fitted = true;
        PriorFit {
            windows: human.len(),
            epochs: cfg.prior_epochs,
            final_loss,
            accuracy: hits as f64 / human.len().max(1) as f64,
        }
    }
}

/// KL(prior || policy) per state, averaged over the batch (PyTorch's
/// `KLDivLoss(reduction="batchmean", log_target=True)(policy, prior)`, as MAQ
/// computes it).
pub fn kl_from_prior(prior_log_probs: &Tensor, policy_log_probs: &Tensor) -> Tensor {
    let batch = prior_log_probs.size()[0].max(1) as f64;
    (prior_log_probs.exp() * (prior_log_probs - policy_log_probs)).sum(Kind::Float) / batch
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::replay::Row;

    #[test]
    fn kl_is_maqs_batchmean_kl_from_the_prior() {
        let prior = Tensor::from_slice(&[0.5f32, 0.5, 0.9, 0.1]).view([2, 2]);
        let policy = Tensor::from_slice(&[0.25f32, 0.75, 0.9, 0.1]).view([2, 2]);
        let kl = kl_from_prior(&prior.log(), &policy.log()).double_value(&[]);
        // Row 1: 0.5 ln(0.5/0.25) + 0.5 ln(0.5/0.75); row 2: 0; mean of the two.
        let expected = 0.5 * (0.5 * 2f64.ln() + 0.5 * (0.5f64 / 0.75).ln());
        assert!((kl - expected).abs() < 1e-6, "{kl} vs {expected}");
        assert!(
            kl_from_prior(&prior.log(), &prior.log())
                .double_value(&[])
                .abs()
                < 1e-7
        );
    }

    /// Codes that follow from the state are learnt to the last window.
    #[test]
    fn the_prior_learns_which_code_each_state_was_given() {
        let _guard = crate::torch_rng_lock();
        tch::manual_seed(0);
        let mut human = Replay::new(200, 3);
        for i in 0..200 {
            let x = i as f32 / 200.0;
            let state = [x, 1.0 - x, (7.0 * x).sin()];
            let code = (i * 4 / 200) as i64;
            human.push_row(Row {
                state: &state,
                code,
                reward: 0.0,
                next_state: &state,
                terminal: false,
            });
        }
        let cfg = IqlConfig {
            prior_epochs: 60,
            ..Default::default()
        };
        let mut prior = BehaviourPrior::new(3, 4, 64, Device::Cpu);
        let fit = prior.fit(&human, &cfg, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!((fit.windows, fit.epochs), (200, 60));
        // Chance: 25% and ln 4 = 1.39 (the windows near a code's border are hard).
        assert!(fit.accuracy > 0.85, "{fit:?}");
        assert!(fit.final_loss < 0.6, "{fit:?}");
        let probs = prior
            .log_probs(&Tensor::from_slice(&[0.05f32, 0.95, 0.35f32.sin()]).view([1, 3]))
            .exp();
        assert!(probs.double_value(&[0, 0]) > 0.7, "{probs}");
    }
}
