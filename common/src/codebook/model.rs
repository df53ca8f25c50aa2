//! Networks and codebooks.

use tch::nn::{self, Module};

use crate::nets::mlp;
use tch::{Device, Kind, Tensor};

use crate::config::{CodebookSection, DecoderInput, PolicyOver, Precision};

/// Everything that fixes the networks' shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct CodebookShape {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub horizon: usize,
    pub levels: u8,
    pub k: usize,
    pub alpha: usize,
    pub latent_dim: usize,
    pub hidden_dim: usize,
    pub decoder_input: DecoderInput,
    pub kind: Kind,
    /// Which codes the RL policy picks (not part of the checkpoint: chosen per run).
    pub policy_over: PolicyOver,
}

impl CodebookShape {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &CodebookSection) -> Self {
        Self {
            obs_dim,
            act_dim,
            horizon: cfg.horizon,
            levels: cfg.levels,
            k: cfg.k,
            alpha: cfg.alpha,
            latent_dim: cfg.latent_dim,
            hidden_dim: cfg.hidden_dim,
            decoder_input: cfg.decoder_input,
            kind: match cfg.precision {
                Precision::Float32 => Kind::Float,
                Precision::Float64 => Kind::Double,
            },
            policy_over: PolicyOver::Subaction,
        }
    }

    /// Prototypes in level 1 (the codebook that quantises e_t).
    pub fn level1_codes(&self) -> usize {
        if self.levels == 2 {
            self.alpha * self.k
        } else {
            self.k
        }
    }

    /// Codes the policy chooses among: level 1's, or level 2's K action codes
    /// when the policy is over action codes (the paper's ablation).
    pub fn policy_codes(&self) -> usize {
        match (self.policy_over, self.levels) {
            (PolicyOver::Action, 2) => self.k,
            _ => self.level1_codes(),
        }
    }

    fn decoder_latent_dim(&self) -> usize {
        match self.decoder_input {
            DecoderInput::Both => 2 * self.latent_dim,
            _ => self.latent_dim,
        }
    }
}

/// The encoder, decoder and codebooks, with their parameters in one VarStore
/// (paths `encoder.*`, `decoder.*`, `codebook.level1`, `codebook.level2`).
pub struct MacroVqVae {
    pub shape: CodebookShape,
    pub vs: nn::VarStore,
    encoder: nn::Sequential,
    decoder: nn::Sequential,
    /// Level 1: Z for HiMAQ, MAQ's single codebook. (codes x latent)
    pub level1: Tensor,
    /// Level 2: A for HiMAQ; absent for MAQ. (K x latent)
    pub level2: Option<Tensor>,
}

/// What quantising a batch produced.
pub struct Quantized {
    pub e: Tensor,
    /// Level-1 prototypes gathered by index (carry gradient to level 1 only).
    pub q1: Tensor,
    pub i1: Tensor,
    pub q2: Option<Tensor>,
    pub i2: Option<Tensor>,
    /// The decoder's latent input with straight-through gradients to the encoder.
    pub decoder_latent: Tensor,
}

/// Index of the nearest row of `codebook` for each row of `x` (squared Euclidean).
pub fn nearest(x: &Tensor, codebook: &Tensor) -> Tensor {
    let x_sq: Tensor = x.square().sum_dim_intlist(1, true, None::<Kind>);
    let c_sq: Tensor = codebook
        .square()
        .sum_dim_intlist(1, false, None::<Kind>)
        .unsqueeze(0);
    let distances: Tensor = x_sq - x.matmul(&codebook.tr()) * 2.0 + c_sq;
    distances.argmin(1, false)
}

impl MacroVqVae {
    /// Fresh networks; both codebooks drawn from a standard normal (the paper).
    /// Seed libtorch (`tch::manual_seed`) first for reproducible weights.
    pub fn new(shape: CodebookShape, device: Device) -> Self {
        let mut vs = nn::VarStore::new(device);
        let root = vs.root();
        let (obs, latent, hidden) = (shape.obs_dim, shape.latent_dim, shape.hidden_dim);
        // MAQ's sizes: E: obs + H*act -> 256 -> 256 -> latent; D: obs + latent -> 256 -> 256 -> H*act.
        let encoder = mlp(
            &root / "encoder",
            obs + shape.horizon * shape.act_dim,
            hidden,
            latent,
            false,
        );
        let decoder = mlp(
            &root / "decoder",
            obs + shape.decoder_latent_dim(),
            hidden,
            shape.horizon * shape.act_dim,
            false,
        );
        let randn = nn::Init::Randn {
            mean: 0.0,
            stdev: 1.0,
        };
        let codebooks = &root / "codebook";
        let level1 = codebooks.var(
            "level1",
            &[shape.level1_codes() as i64, latent as i64],
            randn,
        );
        let level2 = (shape.levels == 2)
            .then(|| codebooks.var("level2", &[shape.k as i64, latent as i64], randn));
        vs.set_kind(shape.kind);
        Self {
            shape,
            vs,
            encoder,
            decoder,
            level1,
            level2,
        }
    }

    pub fn encode(&self, states: &Tensor, macros: &Tensor) -> Tensor {
        self.encoder.forward(&Tensor::cat(&[states, macros], 1))
    }

    /// Quantises a batch: states (B x obs), macro actions (B x H*act).
    pub fn quantize(&self, states: &Tensor, macros: &Tensor) -> Quantized {
        let e = self.encode(states, macros);
        let i1 = nearest(&e.detach(), &self.level1.detach());
        let q1 = self.level1.index_select(0, &i1);
        let q1_st = &e + (&q1 - &e).detach();
        let (q2, i2, q2_st) = match &self.level2 {
            Some(level2) => {
                let i2 = nearest(&q1.detach(), &level2.detach());
                let q2 = level2.index_select(0, &i2);
                let q2_st = &q1_st + (&q2 - &q1_st).detach();
                (Some(q2), Some(i2), Some(q2_st))
            }
            None => (None, None, None),
        };
        let decoder_latent = match (self.shape.decoder_input, &q2_st) {
            (crate::config::DecoderInput::Action, Some(q2_st)) => q2_st.shallow_clone(),
            (crate::config::DecoderInput::Both, Some(q2_st)) => Tensor::cat(&[&q1_st, q2_st], 1),
            _ => q1_st,
        };
        Quantized {
            e,
            q1,
            i1,
            q2,
            i2,
            decoder_latent,
        }
    }

    /// D(s, q): (B x H*act) primitive actions.
    pub fn decode(&self, states: &Tensor, latent: &Tensor) -> Tensor {
        self.decoder.forward(&Tensor::cat(&[states, latent], 1))
    }

    /// For each level-1 code, its nearest level-2 prototype: the table the
    /// policy's coarse-to-fine path uses once the codebooks are frozen. For MAQ,
    /// the identity.
    pub fn lookup_table(&self) -> Tensor {
        match &self.level2 {
            Some(level2) => nearest(&self.level1.detach(), &level2.detach()),
            None => Tensor::arange(
                self.shape.level1_codes() as i64,
                (Kind::Int64, self.level1.device()),
            ),
        }
    }

    /// The decoder's latent input for policy codes, as in training: for level-1
    /// codes z_j the coarse-to-fine path (z_j -> nearest a_i -> decoder input);
    /// for action codes (the ablation) a_i itself.
    pub fn latent_for_codes(&self, codes: &Tensor) -> Tensor {
        if let (PolicyOver::Action, Some(level2)) = (self.shape.policy_over, &self.level2) {
            return level2.detach().index_select(0, codes);
        }
        let q1 = self.level1.detach().index_select(0, codes);
        let Some(level2) = &self.level2 else {
            return q1;
        };
        let q2 = level2
            .detach()
            .index_select(0, &self.lookup_table().index_select(0, codes));
        match self.shape.decoder_input {
            DecoderInput::Action => q2,
            DecoderInput::Subaction => q1,
            DecoderInput::Both => Tensor::cat(&[&q1, &q2], 1),
        }
    }

    /// H primitive actions for each (state, policy code): (B x H*act).
    pub fn decode_codes(&self, states: &Tensor, codes: &Tensor) -> Tensor {
        tch::no_grad(|| self.decode(states, &self.latent_for_codes(codes)))
    }

    /// The policy code of each window, for relabelling human data: j* = the
    /// nearest z_j to e_t (or, for a policy over action codes, z_j*'s a_i).
    pub fn policy_codes_for(&self, states: &Tensor, macros: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let subaction = nearest(&self.encode(states, macros), &self.level1);
            match (self.shape.policy_over, &self.level2) {
                (PolicyOver::Action, Some(_)) => self.lookup_table().index_select(0, &subaction),
                _ => subaction,
            }
        })
    }

    /// Parameter names that belong to each part (for gradient checks and logs).
    pub fn part_of(name: &str) -> &'static str {
        match name.split('.').next() {
            Some("encoder") => "encoder",
            Some("decoder") => "decoder",
            _ if name.ends_with("level1") => "level1",
            _ => "level2",
        }
    }
}
