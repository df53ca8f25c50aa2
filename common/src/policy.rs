//! The policy the actors act with, an MLP obs -> 256 -> 256 -> head in f32 whose
//! parameters travel as one flat slice (learner -> actors). Its head is logits
//! over codes (MAQ's actor) or, for the agents over primitive actions, one of
//! two Gaussians. RLPD's and SAC's is tanh-squashed (reference RLPD's
//! `TanhNormal`):
//!
//!   [mu, log_sigma] = MLP(s),  log_sigma clipped to [-20, 2],
//!   u = mu + sigma * eps (eps ~ N(0, I)),  a = tanh(u),
//!   log pi(a|s) = sum_j [log N(u_j; mu_j, sigma_j) - log(1 - tanh(u_j)^2)],
//!
//! the last term computed as 2 (ln 2 - u - softplus(-2u)), which stays finite
//! where tanh saturates. IQL's (MAQ's `IQL/iql.py` `GaussianPolicy`) squashes
//! only its mean and learns one log standard deviation for all states, over
//! states normalised by fixed moments that travel with the weights:
//!
//!   mu = tanh(MLP((s - shift) / scale)),  log_sigma a vector clipped to [-20, 2],
//!   a = clip(mu + sigma * eps, -1, 1),  log pi(a|s) = sum_j log N(a_j; mu_j, sigma_j).

use rand::Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::config::Algorithm;
use crate::nets::mlp;

/// Reference RLPD's clip of the Gaussian head's log standard deviation
/// (`rlpd/distributions/tanh_normal.py`, `Normal`).
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;

/// What the policy's last layer gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyHead {
    /// Logits over this many codes.
    Codes(usize),
    /// Mean and log standard deviation of a tanh-squashed Gaussian over this
    /// many primitive action dimensions.
    TanhGaussian(usize),
    /// The pre-tanh mean of a Gaussian over this many primitive action
    /// dimensions whose log standard deviation is a learned vector (IQL's).
    TanhMeanGaussian(usize),
}

impl PolicyHead {
    fn outputs(self) -> usize {
        match self {
            PolicyHead::Codes(codes) => codes,
            PolicyHead::TanhGaussian(act_dim) => 2 * act_dim,
            PolicyHead::TanhMeanGaussian(act_dim) => act_dim,
        }
    }

    /// The head of a policy over primitive actions for `algo`: IQL's
    /// state-independent Gaussian, or the tanh-squashed one of RLPD, SAC (and
    /// what BC's runs are described with).
    pub fn primitive(algo: Algorithm, act_dim: usize) -> Self {
        match algo {
            Algorithm::Iql => PolicyHead::TanhMeanGaussian(act_dim),
            Algorithm::Rlpd | Algorithm::Sac | Algorithm::Bc => PolicyHead::TanhGaussian(act_dim),
        }
    }
}

/// The parameters of IQL's Gaussian besides the MLP.
struct StateFreeGaussian {
    /// ln sigma, one per action dimension (learned, starts at 0).
    log_std: Tensor,
    /// The fixed input moments: the network reads (s - shift) / scale. Not
    /// trained; they are in the store so that they travel with the weights.
    shift: Tensor,
    scale: Tensor,
}

pub struct PolicyNet {
    pub vs: nn::VarStore,
    net: nn::Sequential,
    pub head: PolicyHead,
    state_free: Option<StateFreeGaussian>,
    pub obs_dim: usize,
    pub hidden: usize,
}

impl PolicyNet {
    /// A policy over `codes` codes.
    pub fn new(obs_dim: usize, codes: usize, hidden: usize, device: Device) -> Self {
        Self::with_head(obs_dim, PolicyHead::Codes(codes), hidden, device)
    }

    /// A tanh-Gaussian policy over `act_dim` primitive action dimensions.
    pub fn tanh_gaussian(obs_dim: usize, act_dim: usize, hidden: usize, device: Device) -> Self {
        Self::with_head(obs_dim, PolicyHead::TanhGaussian(act_dim), hidden, device)
    }

    pub fn with_head(obs_dim: usize, head: PolicyHead, hidden: usize, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let net = mlp(vs.root(), obs_dim, hidden, head.outputs(), false);
        let state_free = match head {
            PolicyHead::TanhMeanGaussian(act_dim) => {
                let root = vs.root();
                Some(StateFreeGaussian {
                    log_std: root.zeros("log_std", &[act_dim as i64]),
                    shift: root.zeros_no_train("input_shift", &[obs_dim as i64]),
                    scale: root.ones_no_train("input_scale", &[obs_dim as i64]),
                })
            }
            _ => None,
        };
        Self {
            vs,
            net,
            head,
            state_free,
            obs_dim,
            hidden,
        }
    }

    /// The codes it chooses among (0 for a Gaussian head).
    pub fn codes(&self) -> usize {
        match self.head {
            PolicyHead::Codes(codes) => codes,
            PolicyHead::TanhGaussian(_) | PolicyHead::TanhMeanGaussian(_) => 0,
        }
    }

    /// Primitive action dimensions of a Gaussian head (0 for a head over codes).
    pub fn act_dim(&self) -> usize {
        match self.head {
            PolicyHead::Codes(_) => 0,
            PolicyHead::TanhGaussian(act_dim) | PolicyHead::TanhMeanGaussian(act_dim) => act_dim,
        }
    }

    /// Sets the input moments of IQL's Gaussian: it reads (s - shift) / scale.
    pub fn set_input_moments(&mut self, shift: &[f32], scale: &[f32]) {
        let parts = self
            .state_free
            .as_mut()
            .expect("only IQL's Gaussian normalises its input");
        let device = self.vs.device();
        tch::no_grad(|| {
            parts.shift.copy_(&Tensor::from_slice(shift).to(device));
            parts.scale.copy_(&Tensor::from_slice(scale).to(device));
        });
    }

    /// States as the network reads them: normalised by IQL's Gaussian's
    /// moments, unchanged for the other heads. IQL's critics read the same.
    pub fn normalised(&self, obs: &Tensor) -> Tensor {
        match &self.state_free {
            Some(parts) => (obs - &parts.shift) / &parts.scale,
            None => obs.shallow_clone(),
        }
    }

    /// Parameters in a fixed order (sorted by name).
    fn ordered(&self) -> Vec<Tensor> {
        let mut vars: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars.into_iter().map(|(_, t)| t).collect()
    }

    pub fn param_count(&self) -> usize {
        self.ordered().iter().map(|t| t.numel()).sum()
    }

    /// All parameters as one flat f32 vector.
    pub fn flat_params(&self) -> Vec<f32> {
        let flat = Tensor::cat(
            &self
                .ordered()
                .iter()
                .map(|t| t.detach().flatten(0, -1))
                .collect::<Vec<_>>(),
            0,
        );
        Vec::<f32>::try_from(flat.to_kind(Kind::Float).to_device(Device::Cpu))
            .expect("flat parameters")
    }

    /// Loads parameters from a flat vector (bit-identical to what was flattened).
    pub fn load_flat(&mut self, params: &[f32]) -> Result<(), String> {
        if params.len() != self.param_count() {
            return Err(format!(
                "{} parameters received, the policy has {}",
                params.len(),
                self.param_count()
            ));
        }
        let device = self.vs.device();
        let mut offset = 0i64;
        let source = Tensor::from_slice(params).to(device);
        tch::no_grad(|| {
            for mut var in self.ordered() {
                let n = var.numel() as i64;
                var.copy_(&source.narrow(0, offset, n).view_as(&var));
                offset += n;
            }
        });
        Ok(())
    }

    pub fn logits(&self, obs: &Tensor) -> Tensor {
        self.net.forward(obs)
    }

    /// A Gaussian head's mean (before the squash, for the tanh-squashed one)
    /// and clipped log standard deviation (B x act_dim each).
    pub fn mean_and_log_std(&self, obs: &Tensor) -> (Tensor, Tensor) {
        if let Some(parts) = &self.state_free {
            let mean = self.net.forward(&self.normalised(obs)).tanh();
            let log_std = parts
                .log_std
                .clamp(LOG_STD_MIN, LOG_STD_MAX)
                .expand_as(&mean);
            return (mean, log_std);
        }
        let out = self.net.forward(obs);
        let act_dim = self.act_dim() as i64;
        assert!(act_dim > 0, "a policy over codes has no Gaussian head");
        let mean = out.narrow(1, 0, act_dim);
        let log_std = out
            .narrow(1, act_dim, act_dim)
            .clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// Reparameterised actions a = tanh(mu + sigma * noise) and their log
    /// probabilities (B), differentiable in the policy's parameters; `noise` is
    /// standard normal, B x act_dim (see [`standard_normal`]).
    pub fn sample_with_log_prob(&self, obs: &Tensor, noise: &Tensor) -> (Tensor, Tensor) {
        assert!(
            matches!(self.head, PolicyHead::TanhGaussian(_)),
            "reparameterised tanh-squashed draws are RLPD's and SAC's head's"
        );
        let (mean, log_std) = self.mean_and_log_std(obs);
        let u = &mean + log_std.exp() * noise;
        let gaussian = gaussian_log_density(noise, &log_std);
        let squash = ((&u * -2.0).softplus() + &u - std::f64::consts::LN_2) * 2.0;
        let log_prob = gaussian + squash.sum_dim_intlist(1, false, Kind::Float);
        (u.tanh(), log_prob)
    }

    /// log pi(a|s) (B) of given actions under IQL's Gaussian, differentiable in
    /// the policy's parameters.
    pub fn log_prob_of(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        assert!(
            self.state_free.is_some(),
            "the log-likelihood of given actions is IQL's Gaussian's"
        );
        let (mean, log_std) = self.mean_and_log_std(obs);
        gaussian_log_density(&((actions - &mean) / log_std.exp()), &log_std)
    }

    /// A primitive action for one observation: the Gaussian's mode when
    /// `deterministic` (how reference RLPD, SAC and iql.py evaluate), else a
    /// draw with `rng` (tanh of it, or for IQL's Gaussian clipped to [-1, 1]).
    pub fn act(&self, obs: &[f64], deterministic: bool, rng: &mut impl Rng) -> Vec<f64> {
        let x = Tensor::from_slice(obs)
            .to_kind(Kind::Float)
            .unsqueeze(0)
            .to(self.vs.device());
        let (mean, log_std) = tch::no_grad(|| self.mean_and_log_std(&x));
        let to_vec = |t: Tensor| {
            Vec::<f64>::try_from(
                t.squeeze_dim(0)
                    .to_kind(Kind::Double)
                    .to_device(Device::Cpu),
            )
            .expect("a row of actions")
        };
        let (mean, log_std) = (to_vec(mean), to_vec(log_std));
        let squash = |u: f64| match self.head {
            PolicyHead::TanhMeanGaussian(_) => u.clamp(-1.0, 1.0),
            _ => u.tanh(),
        };
        if deterministic {
            return mean.iter().map(|&m| squash(m)).collect();
        }
        let noise = standard_normals(rng, mean.len());
        mean.iter()
            .zip(&log_std)
            .zip(noise)
            .map(|((m, s), e)| squash(m + s.exp() * f64::from(e)))
            .collect()
    }

    /// A code for one observation: argmax when `deterministic`, else sampled from
    /// the softmax with `rng` (so actors' choices follow their own seeds).
    pub fn choose(&self, obs: &[f64], deterministic: bool, rng: &mut impl Rng) -> usize {
        let x = Tensor::from_slice(obs)
            .to_kind(Kind::Float)
            .unsqueeze(0)
            .to(self.vs.device());
        let logits = tch::no_grad(|| self.logits(&x))
            .squeeze_dim(0)
            .to_device(Device::Cpu);
        let logits = Vec::<f32>::try_from(logits).expect("logits");
        if deterministic {
            return logits
                .iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |best, (i, &v)| {
                    if v > best.1 {
                        (i, v)
                    } else {
                        best
                    }
                })
                .0;
        }
        let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let weights: Vec<f64> = logits.iter().map(|&v| f64::from(v - max).exp()).collect();
        let mut draw = rng.gen::<f64>() * weights.iter().sum::<f64>();
        for (i, w) in weights.iter().enumerate() {
            draw -= w;
            if draw <= 0.0 {
                return i;
            }
        }
        weights.len() - 1
    }
}

/// sum_j log N(x_j; mu_j, sigma_j) (B) from the standardised z = (x - mu) / sigma
/// and ln sigma (B x act_dim each).
fn gaussian_log_density(z: &Tensor, log_std: &Tensor) -> Tensor {
    (z.square() * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
        1,
        false,
        Kind::Float,
    )
}

/// `n` independent standard normal draws from `rng` (Box-Muller), so that the
/// learner's and actors' noise follows their checkpointed seeds.
pub fn standard_normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        let u1: f64 = 1.0 - rng.gen::<f64>(); // in (0, 1]
        let u2: f64 = rng.gen();
        let r = (-2.0 * u1.ln()).sqrt();
        let angle = 2.0 * std::f64::consts::PI * u2;
        out.push((r * angle.cos()) as f32);
        out.push((r * angle.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// A rows x cols tensor of standard normal draws from `rng`, on `device`.
pub fn standard_normal(rng: &mut impl Rng, rows: usize, cols: usize, device: Device) -> Tensor {
    Tensor::from_slice(&standard_normals(rng, rows * cols))
        .view([rows as i64, cols as i64])
        .to(device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn flat_parameters_round_trip_bit_for_bit() {
        let a = PolicyNet::new(39, 64, 256, Device::Cpu);
        let mut b = PolicyNet::new(39, 64, 256, Device::Cpu);
        let flat = a.flat_params();
        assert_eq!(flat.len(), a.param_count());
        assert_eq!(flat.len(), 39 * 256 + 256 + 256 * 256 + 256 + 256 * 64 + 64);
        b.load_flat(&flat).unwrap();
        assert_eq!(b.flat_params(), flat);
        let obs = [0.3; 39];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        assert_eq!(
            a.choose(&obs, true, &mut rng),
            b.choose(&obs, true, &mut rng)
        );
        assert!(b.load_flat(&flat[1..]).is_err());
    }

    #[test]
    fn the_tanh_gaussian_log_probability_is_the_change_of_variables() {
        let policy = PolicyNet::tanh_gaussian(5, 3, 16, Device::Cpu);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let obs = standard_normal(&mut rng, 4, 5, Device::Cpu);
        let noise = standard_normal(&mut rng, 4, 3, Device::Cpu);
        let (actions, log_prob) = policy.sample_with_log_prob(&obs, &noise);
        let (mean, log_std) = policy.mean_and_log_std(&obs);
        // The same density the naive way, in f64 (in f32, 1 - tanh(u)^2 loses
        // its digits where tanh saturates): N(u) / prod(1 - tanh(u)^2).
        let (mean, log_std) = (mean.to_kind(Kind::Double), log_std.to_kind(Kind::Double));
        let u = &mean + log_std.exp() * noise.to_kind(Kind::Double);
        let std = log_std.exp();
        let z = (&u - &mean) / &std;
        let density = (z.square() * -0.5).exp() / (&std * (2.0 * std::f64::consts::PI).sqrt());
        let jacobian = u.tanh().square().neg() + 1.0;
        let naive = (density.log() - jacobian.log()).sum_dim_intlist(1, false, Kind::Double);
        let diff = (log_prob.to_kind(Kind::Double) - &naive).abs();
        let relative = (diff / (naive.abs() + 1.0)).max().double_value(&[]);
        assert!(
            relative < 1e-5,
            "log-probabilities differ by {relative} (relative)"
        );
        assert!(actions.abs().max().double_value(&[]) < 1.0);
        assert_eq!(log_prob.size(), [4]);
    }

    #[test]
    fn gaussian_actions_are_in_range_and_the_mean_when_deterministic() {
        let policy = PolicyNet::tanh_gaussian(4, 2, 8, Device::Cpu);
        assert_eq!(policy.act_dim(), 2);
        assert_eq!(policy.codes(), 0);
        assert_eq!(policy.param_count(), 4 * 8 + 8 + 8 * 8 + 8 + 8 * 4 + 4);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let obs = [0.1, -0.2, 0.3, 0.0];
        let a = policy.act(&obs, true, &mut rng);
        assert_eq!(a, policy.act(&obs, true, &mut rng));
        let sampled = policy.act(&obs, false, &mut rng);
        assert_ne!(a, sampled);
        assert!(sampled.iter().all(|v| v.abs() < 1.0));
        let draws = standard_normals(&mut rng, 20_000);
        let mean = draws.iter().map(|&v| f64::from(v)).sum::<f64>() / 20_000.0;
        let var = draws.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / 20_000.0;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
    #[test]
    fn iqls_gaussian_reads_normalised_states_and_its_moments_travel_with_the_weights() {
        let head = PolicyHead::primitive(Algorithm::Iql, 2);
        assert_eq!(head, PolicyHead::TanhMeanGaussian(2));
        let mut policy = PolicyNet::with_head(3, head, 8, Device::Cpu);
        // The MLP, one log sigma per action dimension, the two moment vectors.
        assert_eq!(
            policy.param_count(),
            3 * 8 + 8 + 8 * 8 + 8 + 8 * 2 + 2 + 2 + 3 + 3
        );
        let (shift, scale) = ([1.0f32, -2.0, 0.5], [2.0f32, 4.0, 0.25]);
        policy.set_input_moments(&shift, &scale);
        let obs = Tensor::from_slice(&[3.0f32, 2.0, 1.0]).view([1, 3]);
        let by_hand = Tensor::from_slice(&[1.0f32, 1.0, 2.0]).view([1, 3]);
        let diff = (policy.normalised(&obs) - &by_hand)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-6, "{diff}");

        let mut copy = PolicyNet::with_head(3, head, 8, Device::Cpu);
        copy.load_flat(&policy.flat_params()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let state = [3.0, 2.0, 1.0];
        let mode = policy.act(&state, true, &mut rng);
        assert_eq!(mode, copy.act(&state, true, &mut rng));
        assert!(mode.iter().all(|a| a.abs() < 1.0));
        let draws: Vec<Vec<f64>> = (0..200)
            .map(|_| policy.act(&state, false, &mut rng))
            .collect();
        // sigma starts at 1: draws are clipped to the action range, some at its ends.
        assert!(draws.iter().flatten().all(|a| a.abs() <= 1.0));
        assert!(draws.iter().flatten().any(|a| a.abs() == 1.0));

        // log pi(a|s): a diagonal Gaussian around tanh(MLP(s)) with sigma = 1.
        let actions = Tensor::from_slice(&[0.3f32, -1.5]).view([1, 2]);
        let log_prob = policy.log_prob_of(&obs, &actions).double_value(&[0]);
        let (mean, _) = policy.mean_and_log_std(&obs);
        let mean = Vec::<f32>::try_from(mean.flatten(0, -1)).unwrap();
        let naive: f64 = [0.3f64, -1.5]
            .iter()
            .zip(&mean)
            .map(|(a, m)| {
                -0.5 * (a - f64::from(*m)).powi(2) - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum();
        assert!((log_prob - naive).abs() < 1e-5, "{log_prob} vs {naive}");
    }
}
