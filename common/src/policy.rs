//! The policy over codes: an MLP obs -> 256 -> 256 -> codes logits (MAQ's actor),
//! in f32, whose parameters travel as one flat slice (learner -> actors).

use rand::Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::nets::mlp;

pub struct PolicyNet {
    pub vs: nn::VarStore,
    net: nn::Sequential,
    pub codes: usize,
    pub obs_dim: usize,
    pub hidden: usize,
}

impl PolicyNet {
    pub fn new(obs_dim: usize, codes: usize, hidden: usize, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let net = mlp(root, obs_dim, hidden, codes, false);
        Self {
            vs,
            net,
            codes,
            obs_dim,
            hidden,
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
}
