//! Level-aware dead-code reinitialisation (HiMAQ paper, Sec. 3.2): every few
//! epochs, prototypes used fewer than a level's threshold are resampled from the
//! latents that level covers (e_t for Z, q^Z_t for A).

use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// Replaces each row of `codebook` whose `usage` is below `min_uses` with a
/// distinct row drawn from `candidates` (N x latent); other rows are untouched.
/// Returns the replaced row indices.
pub fn reinit_underused(
    codebook: &Tensor,
    usage: &[u64],
    min_uses: u64,
    candidates: &Tensor,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let dead: Vec<usize> = usage
        .iter()
        .enumerate()
        .filter(|(_, &n)| n < min_uses)
        .map(|(i, _)| i)
        .collect();
    let available = candidates.size()[0] as usize;
    if dead.is_empty() || available == 0 {
        return Vec::new();
    }
    // Distinct sources while there are enough candidates, so that two revived
    // prototypes do not start identical.
    let sources: Vec<i64> = if available >= dead.len() {
        sample(rng, available, dead.len())
            .into_iter()
            .map(|i| i as i64)
            .collect()
    } else {
        (0..dead.len()).map(|n| (n % available) as i64).collect()
    };
    let device = codebook.device();
    let rows = Tensor::from_slice(&dead.iter().map(|&i| i as i64).collect::<Vec<_>>()).to(device);
    let picked = candidates
        .index_select(0, &Tensor::from_slice(&sources).to(device))
        .to_kind(codebook.kind());
    tch::no_grad(|| {
        let mut target = codebook.shallow_clone();
        let _ = target.index_copy_(0, &rows, &picked);
    });
    dead
}

/// MAQ's reinitialisation (`VQVAE/modules.py`, `reinit_unused_codes`): each row
/// of `codebook` with no use in `usage` becomes a copy of a used row, drawn with
/// replacement with probability proportional to its use. Returns the replaced
/// row indices (none when no row is used).
pub fn reinit_unused_as_copies(
    codebook: &Tensor,
    usage: &[u64],
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    use rand::distributions::{Distribution, WeightedIndex};
    let unused: Vec<usize> = (0..usage.len()).filter(|&i| usage[i] == 0).collect();
    let Ok(by_use) = WeightedIndex::new(usage) else {
        return Vec::new(); // nothing used: nothing to copy from
    };
    if unused.is_empty() {
        return unused;
    }
    let sources: Vec<i64> = unused.iter().map(|_| by_use.sample(rng) as i64).collect();
    let device = codebook.device();
    let rows = Tensor::from_slice(&unused.iter().map(|&i| i as i64).collect::<Vec<_>>()).to(device);
    tch::no_grad(|| {
        let copies = codebook.index_select(0, &Tensor::from_slice(&sources).to(device));
        let mut target = codebook.shallow_clone();
        let _ = target.index_copy_(0, &rows, &copies);
    });
    unused
}

/// Usage counts of each of `codes` prototypes from a vector of indices.
pub fn usage_counts(indices: &Tensor, codes: usize) -> Vec<u64> {
    let counts = indices
        .to_kind(Kind::Int64)
        .bincount::<Tensor>(None, codes as i64);
    Vec::<i64>::try_from(counts.to_device(tch::Device::Cpu))
        .expect("counts")
        .into_iter()
        .map(|c| c as u64)
        .collect()
}

/// exp(entropy) of a usage distribution: the effective number of codes in use.
pub fn perplexity(usage: &[u64]) -> f64 {
    let total: u64 = usage.iter().sum();
    if total == 0 {
        return 0.0;
    }
    let entropy: f64 = usage
        .iter()
        .filter(|&&n| n > 0)
        .map(|&n| {
            let p = n as f64 / total as f64;
            -p * p.ln()
        })
        .sum();
    entropy.exp()
}
