//! Critic networks: an ensemble of MLPs obs -> hidden -> hidden -> codes (MAQ's
//! critics), optionally with LayerNorm after each hidden layer (reference RLPD).

use himaq_common::nets::mlp;
use tch::nn::{self, Module};
use tch::{Device, Tensor};

pub struct CriticEnsemble {
    pub vs: nn::VarStore,
    members: Vec<nn::Sequential>,
}

impl CriticEnsemble {
    pub fn new(
        critics: usize,
        obs_dim: usize,
        hidden: usize,
        codes: usize,
        layer_norm: bool,
        device: Device,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let members = (0..critics)
            .map(|i| {
                mlp(
                    vs.root() / format!("q{i}"),
                    obs_dim,
                    hidden,
                    codes,
                    layer_norm,
                )
            })
            .collect();
        Self { vs, members }
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Q-values of every member: (critics x B x codes).
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        Tensor::stack(&forward_members(&self.members, obs), 0)
    }

    /// Q-values of the members at `picked` only: (picked x B x codes).
    pub fn forward_some(&self, obs: &Tensor, picked: &[usize]) -> Tensor {
        let members: Vec<Tensor> = picked
            .iter()
            .map(|&i| self.members[i].forward(obs))
            .collect();
        Tensor::stack(&members, 0)
    }

    /// The members in two halves (the first one larger when their number is odd),
    /// for computing them on two threads at once.
    pub fn halves_mut(&mut self) -> (&mut [nn::Sequential], &mut [nn::Sequential]) {
        let half = self.front_len();
        self.members.split_at_mut(half)
    }

    /// How many members the first of [`Self::halves_mut`] holds.
    pub fn front_len(&self) -> usize {
        self.members.len().div_ceil(2)
    }
}

/// Each member's Q-values (B x codes).
pub fn forward_members(members: &[nn::Sequential], obs: &Tensor) -> Vec<Tensor> {
    members.iter().map(|m| m.forward(obs)).collect()
}
