//! The five loss terms and their stop-gradients (HiMAQ paper, eq. 4-7).

use tch::{Kind, Tensor};

use super::model::{MacroVqVae, Quantized};

#[derive(Debug, Clone, Copy)]
pub struct LossWeights {
    /// lambda_commit (0.25).
    pub commitment: f64,
    /// lambda_codebook (1.0).
    pub codebook: f64,
}

/// Each term as a scalar tensor, and their weighted sum.
pub struct Losses {
    pub recon: Tensor,
    /// ||e - sg(q1)||^2: moves the encoder only.
    pub commit1: Tensor,
    /// ||sg(e) - q1||^2: moves level 1 only.
    pub codebook1: Tensor,
    /// HiMAQ: ||q^Z - sg(q^A)||^2, moves the Z prototypes only.
    pub commit2: Option<Tensor>,
    /// HiMAQ: ||sg(q^Z) - q^A||^2, moves A only.
    pub codebook2: Option<Tensor>,
    pub total: Tensor,
}

fn mse(a: &Tensor, b: &Tensor) -> Tensor {
    (a - b).square().mean(None::<Kind>)
}

impl MacroVqVae {
    /// All terms for a batch.
    pub fn losses(
        &self,
        states: &Tensor,
        macros: &Tensor,
        weights: LossWeights,
    ) -> (Losses, Quantized) {
        let q = self.quantize(states, macros);
        let recon = mse(&self.decode(states, &q.decoder_latent), macros);
        let commit1 = mse(&q.e, &q.q1.detach());
        let codebook1 = mse(&q.e.detach(), &q.q1);
        let (commit2, codebook2) = match &q.q2 {
            Some(q2) => (
                Some(mse(&q.q1, &q2.detach())),
                Some(mse(&q.q1.detach(), q2)),
            ),
            None => (None, None),
        };
        // Sums as new tensors: `+=` on a tch Tensor adds in place, which would
        // fold level 2's terms into the level-1 tensors reported above.
        let (commit, codebook) = match (&commit2, &codebook2) {
            (Some(c2), Some(b2)) => (&commit1 + c2, &codebook1 + b2),
            _ => (commit1.shallow_clone(), codebook1.shallow_clone()),
        };
        let total = &recon + commit * weights.commitment + codebook * weights.codebook;
        (
            Losses {
                recon,
                commit1,
                codebook1,
                commit2,
                codebook2,
                total,
            },
            q,
        )
    }
}
