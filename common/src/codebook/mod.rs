//! The macro-action VQ-VAE: HiMAQ's two-level codebook, and MAQ as its
//! single-level special case.
//!
//! Encoder E(s_t, a_{t:t+H-1}) -> e_t. Level 1 quantises e_t to its nearest
//! prototype; HiMAQ's level 1 is the subaction codebook Z (alpha*K prototypes) and
//! its level 2 quantises q^Z to the nearest of the K action prototypes A. MAQ has
//! only level 1, with K prototypes. The decoder D(s_t, q) reads the state and the
//! configured prototype(s) and returns H primitive actions. Straight-through
//! estimators carry the reconstruction gradient past each argmin to the encoder.

mod checkpoint;
mod losses;
mod model;
pub mod reinit;

pub use checkpoint::{
    pretrained_run, CodebookLoadError, CodebookMeta, PretrainedError, CHECKPOINT_FILES, META_FILE,
    WEIGHTS_FILE,
};
pub use losses::{LossWeights, Losses};
pub use model::{CodebookShape, MacroVqVae, Quantized};

#[cfg(test)]
mod tests;
