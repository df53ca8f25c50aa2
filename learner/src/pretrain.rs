//! Offline stage: learn the macro-action codebooks from human demonstrations.
//!
//! Read top to bottom: split the demos 9:1 by trajectory, cut H-step windows,
//! train the VQ-VAE with Adam (MAQ's step schedule: the learning rate is divided by
//! n+1 after every `lr_step_epochs` epochs), resample under-used prototypes every
//! `reinit_every_epochs` epochs (level-aware thresholds), and log one metrics line
//! per epoch. Defaults are the paper's (H 9, K 16, alpha 4, 100 epochs, batch 32).

use std::path::Path;
use std::time::Instant;

use himaq_common::codebook::reinit::{
    perplexity, reinit_underused, reinit_unused_as_copies, usage_counts,
};
use himaq_common::codebook::{CodebookMeta, CodebookShape, LossWeights, MacroVqVae};
use himaq_common::config::{CodebookSection, Precision, PretrainConfig, SingleLevelRules};
use himaq_common::demos::{split_by_trajectory, Demonstration, Windows};
use himaq_common::Task;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum PretrainError {
    #[error("too few demonstrations: {0} (at least 2, for a train and a test split)")]
    TooFewDemos(usize),
    #[error("no {horizon}-step windows in the {split} split (episodes shorter than H?)")]
    NoWindows { split: &'static str, horizon: usize },
    #[error("training diverged at epoch {epoch}: the loss is {loss}")]
    Diverged { epoch: usize, loss: f64 },
    #[error("saving the codebook: {0}")]
    Save(#[from] tch::TchError),
}

/// Per-level code statistics over one pass of the train windows.
#[derive(Debug, Clone, Serialize)]
pub struct LevelStats {
    pub codes: usize,
    pub used: usize,
    pub dead: usize,
    pub perplexity: f64,
}

/// One metrics line.
#[derive(Debug, Clone, Serialize)]
pub struct EpochReport {
    pub epoch: usize,
    pub learning_rate: f64,
    pub train_loss: f64,
    pub train_recon_mse: f64,
    pub test_recon_mse: f64,
    /// Level 1 (Z for HiMAQ, MAQ's codebook).
    pub level1: LevelStats,
    /// Level 2 (A), HiMAQ only.
    pub level2: Option<LevelStats>,
    pub reinit_level1: usize,
    pub reinit_level2: usize,
    pub seconds: f64,
}

/// The trained model, its last epoch, and the split it was trained on.
pub struct Pretrained {
    pub model: MacroVqVae,
    pub last: EpochReport,
    pub train_episodes: Vec<usize>,
    pub test_episodes: Vec<usize>,
}

/// The file a pretraining run records its split in (`train_episodes`,
/// `test_episodes`, with the demos and the final epoch's figures).
pub const SUMMARY_FILE: &str = "summary.json";

#[derive(Debug, thiserror::Error)]
pub enum SplitReadError {
    #[error("reading {path}: {source}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} has no valid {key}: {message}")]
    Field {
        path: std::path::PathBuf,
        key: &'static str,
        message: String,
    },
    #[error("{path} names demo {episode}, but the demos hold {demos}: not the demos the codebooks were trained on")]
    Mismatch {
        path: std::path::PathBuf,
        episode: usize,
        demos: usize,
    },
}

/// The train and test episodes of a pretraining run, checked against the
/// number of demos they index.
pub fn read_split(
    pretrained: &Path,
    demos: usize,
) -> Result<(Vec<usize>, Vec<usize>), SplitReadError> {
    let path = pretrained.join(SUMMARY_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| SplitReadError::Read {
        path: path.clone(),
        source,
    })?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| SplitReadError::Field {
            path: path.clone(),
            key: "JSON",
            message: e.to_string(),
        })?;
    let get = |key: &'static str| -> Result<Vec<usize>, SplitReadError> {
        serde_json::from_value(summary[key].clone()).map_err(|e| SplitReadError::Field {
            path: path.clone(),
            key,
            message: e.to_string(),
        })
    };
    let (train, test) = (get("train_episodes")?, get("test_episodes")?);
    if let Some(&episode) = train.iter().chain(&test).find(|&&e| e >= demos) {
        return Err(SplitReadError::Mismatch {
            path,
            episode,
            demos,
        });
    }
    Ok((train, test))
}

/// Windows as tensors: states (N x obs) and macro actions (N x H*act).
pub struct Split {
    pub states: Tensor,
    pub macros: Tensor,
}

/// One pass over `split` in the given order: a gradient step per batch. Adds each
/// batch's code usage to the counters; returns the mean total loss.
#[allow(clippy::too_many_arguments)]
pub fn train_epoch(
    model: &MacroVqVae,
    opt: &mut tch::nn::Optimizer,
    split: &Split,
    order: &[i64],
    batch_size: usize,
    weights: LossWeights,
    usage1: &mut [u64],
    usage2: &mut [u64],
) -> f64 {
    let device = split.states.device();
    let (mut loss_sum, mut batches) = (0.0, 0usize);
    for chunk in order.chunks(batch_size) {
        let idx = Tensor::from_slice(chunk).to(device);
        let (states, macros) = (
            split.states.index_select(0, &idx),
            split.macros.index_select(0, &idx),
        );
        let (losses, q) = model.losses(&states, &macros, weights);
        opt.zero_grad();
        losses.total.backward();
        opt.step();
        loss_sum += losses.total.double_value(&[]);
        batches += 1;
        add_usage(usage1, &q.i1);
        if let Some(i2) = &q.i2 {
            add_usage(usage2, i2);
        }
    }
    loss_sum / batches.max(1) as f64
}

fn add_usage(usage: &mut [u64], indices: &Tensor) {
    let counts = usage_counts(indices, usage.len());
    usage.iter_mut().zip(counts).for_each(|(u, c)| *u += c);
}

pub fn to_tensors(windows: &Windows, kind: Kind, device: Device) -> Split {
    let n = windows.len() as i64;
    Split {
        states: Tensor::from_slice(&windows.states)
            .reshape([n, windows.obs_dim as i64])
            .to_kind(kind)
            .to(device),
        macros: Tensor::from_slice(&windows.actions)
            .reshape([n, (windows.horizon * windows.act_dim) as i64])
            .to_kind(kind)
            .to(device),
    }
}

/// Reconstruction MSE and code indices over a whole split, in chunks.
fn evaluate(model: &MacroVqVae, split: &Split) -> (f64, Tensor, Option<Tensor>, Tensor, Tensor) {
    tch::no_grad(|| {
        let q = model.quantize(&split.states, &split.macros);
        let recon = (model.decode(&split.states, &q.decoder_latent) - &split.macros)
            .square()
            .mean(Kind::Double);
        (recon.double_value(&[]), q.i1, q.i2, q.e, q.q1)
    })
}

fn stats(indices: &Tensor, codes: usize) -> LevelStats {
    let usage = usage_counts(indices, codes);
    let used = usage.iter().filter(|&&n| n > 0).count();
    LevelStats {
        codes,
        used,
        dead: codes - used,
        perplexity: perplexity(&usage),
    }
}

/// Whether the codebook is MAQ's one level under MAQ's own rules.
fn maq_rules(c: &CodebookSection) -> bool {
    c.levels == 1 && c.single_level_rules == SingleLevelRules::Maq
}

/// One reinitialisation of dead codes; returns how many were replaced per level.
///
/// MAQ's rules (one level): usage is counted as `VQVAE/vqvae_train.py` counts it,
/// on the first window of each test batch, and unused codes become copies of
/// used ones. HiMAQ's (the paper): usage over the training batches since the
/// last reinitialisation, under-used prototypes resampled from the latents each
/// level covers, from the current networks: e_t for level 1; for level 2 the
/// q^Z_t after level 1 was refreshed, as distinct prototypes (copies of one Z
/// row would revive several A prototypes as twins).
fn reinitialise(
    model: &MacroVqVae,
    c: &CodebookSection,
    (train, test): (&Split, &Split),
    (usage1, usage2): (&[u64], &[u64]),
    rng: &mut rand_chacha::ChaCha8Rng,
) -> (usize, usize) {
    let codes1 = model.shape.level1_codes();
    if maq_rules(c) {
        let (_, i1, _, _, _) = evaluate(model, test);
        let firsts = Vec::<i64>::try_from(i1.to_device(Device::Cpu)).expect("codes");
        let mut usage = vec![0u64; codes1];
        for &code in firsts.iter().step_by(c.batch_size) {
            usage[code as usize] += 1;
        }
        return (reinit_unused_as_copies(&model.level1, &usage, rng).len(), 0);
    }
    let (_, _, _, e, _) = evaluate(model, train);
    let level1 = reinit_underused(
        &model.level1,
        usage1,
        c.reinit_min_uses_subaction as u64,
        &e,
        rng,
    )
    .len();
    let Some(level2) = &model.level2 else {
        return (level1, 0);
    };
    let (_, i1, _, _, _) = evaluate(model, train);
    let used: Vec<i64> = usage_counts(&i1, codes1)
        .iter()
        .enumerate()
        .filter(|(_, &n)| n > 0)
        .map(|(j, _)| j as i64)
        .collect();
    let candidates = model
        .level1
        .detach()
        .index_select(0, &Tensor::from_slice(&used).to(train.states.device()));
    let level2 = reinit_underused(
        level2,
        usage2,
        c.reinit_min_uses_action as u64,
        &candidates,
        rng,
    )
    .len();
    (level1, level2)
}

pub fn pretrain(
    cfg: &PretrainConfig,
    demos: &[Demonstration],
    device: Device,
    mut on_epoch: impl FnMut(&EpochReport),
) -> Result<Pretrained, PretrainError> {
    let c = &cfg.codebook;
    let task: Task = cfg.run.task;
    if demos.len() < 2 {
        return Err(PretrainError::TooFewDemos(demos.len()));
    }
    let (train_episodes, test_episodes) =
        split_by_trajectory(demos.len(), cfg.data.train_fraction, cfg.run.seed);
    let train_windows = Windows::build(
        demos,
        &train_episodes,
        c.horizon,
        cfg.data.cross_episode_windows,
    );
    let test_windows = Windows::build(
        demos,
        &test_episodes,
        c.horizon,
        cfg.data.cross_episode_windows,
    );
    for (split, w) in [("train", &train_windows), ("test", &test_windows)] {
        if w.is_empty() {
            return Err(PretrainError::NoWindows {
                split,
                horizon: c.horizon,
            });
        }
    }
    let kind = match c.precision {
        Precision::Float32 => Kind::Float,
        Precision::Float64 => Kind::Double,
    };
    let (train, test) = (
        to_tensors(&train_windows, kind, device),
        to_tensors(&test_windows, kind, device),
    );

    tch::manual_seed(cfg.run.seed as i64);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.run.seed);
    let model = MacroVqVae::new(
        CodebookShape::new(task.obs_dim(), task.act_dim(), c),
        device,
    );
    himaq_common::nets::initialise(&model.vs, cfg.run.init);
    if maq_rules(c) {
        // MAQ's VQEmbedding: U(-1/K, 1/K) (HiMAQ's: a standard normal).
        let bound = 1.0 / c.k as f64;
        tch::no_grad(|| {
            let _ = model.level1.shallow_clone().uniform_(-bound, bound);
        });
    }
    let mut opt =
        tch::nn::OptimizerConfig::build(tch::nn::Adam::default(), &model.vs, c.learning_rate)?;
    let weights = LossWeights {
        commitment: c.commitment_weight,
        codebook: c.codebook_weight,
    };
    let (codes1, codes2) = (model.shape.level1_codes(), c.k);
    // Usage since the last reinitialisation, counted on the training batches.
    let mut period_usage1 = vec![0u64; codes1];
    let mut period_usage2 = vec![0u64; codes2];
    let n = train_windows.len();
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut last = None;

    for epoch in 0..c.epochs {
        let started = Instant::now();
        let learning_rate = c.learning_rate / (epoch / c.lr_step_epochs + 1) as f64;
        opt.set_lr(learning_rate);
        order.shuffle(&mut rng);
        let train_loss = train_epoch(
            &model,
            &mut opt,
            &train,
            &order,
            c.batch_size,
            weights,
            &mut period_usage1,
            &mut period_usage2,
        );
        if !train_loss.is_finite() {
            return Err(PretrainError::Diverged {
                epoch,
                loss: train_loss,
            });
        }

        let (mut reinit_level1, mut reinit_level2) = (0, 0);
        if (epoch + 1) % c.reinit_every_epochs == 0 && epoch + 1 < c.epochs {
            (reinit_level1, reinit_level2) = reinitialise(
                &model,
                c,
                (&train, &test),
                (&period_usage1, &period_usage2),
                &mut rng,
            );
            period_usage1.iter_mut().for_each(|u| *u = 0);
            period_usage2.iter_mut().for_each(|u| *u = 0);
        }

        let (train_recon_mse, i1, i2, _, _) = evaluate(&model, &train);
        let (test_recon_mse, _, _, _, _) = evaluate(&model, &test);
        let report = EpochReport {
            epoch: epoch + 1,
            learning_rate,
            train_loss,
            train_recon_mse,
            test_recon_mse,
            level1: stats(&i1, codes1),
            level2: i2.map(|i2| stats(&i2, codes2)),
            reinit_level1,
            reinit_level2,
            seconds: started.elapsed().as_secs_f64(),
        };
        on_epoch(&report);
        last = Some(report);
    }
    Ok(Pretrained {
        model,
        last: last.expect("at least one epoch"),
        train_episodes,
        test_episodes,
    })
}

/// Saves a trained codebook into `dir` (a run's `checkpoints/`).
pub fn save(
    pretrained: &Pretrained,
    cfg: &PretrainConfig,
    dir: &Path,
) -> Result<(), PretrainError> {
    // Described from the trained model itself, so the file cannot disagree with it.
    let meta = CodebookMeta::describe(
        cfg.run.task.name(),
        cfg.run.seed,
        cfg.codebook.epochs,
        &pretrained.model.shape,
    );
    pretrained.model.save(dir, &meta)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use himaq_common::demos::Matrix;
    use rand::Rng;

    /// Random door-sized demos: enough to exercise the loop, not to learn from.
    fn synthetic_demos(n: usize, len: usize) -> Vec<Demonstration> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut matrix = |rows: usize, cols: usize| Matrix {
            rows,
            cols,
            data: (0..rows * cols).map(|_| rng.gen_range(-1.0..1.0)).collect(),
        };
        (0..n)
            .map(|_| Demonstration {
                observations: matrix(len, 39),
                actions: matrix(len, 28),
                rewards: None,
                init_state: None,
                origin: Default::default(),
            })
            .collect()
    }

    fn small_config(levels: u8) -> PretrainConfig {
        let mut cfg = PretrainConfig::default();
        cfg.codebook.levels = levels;
        cfg.codebook.epochs = 3;
        cfg.codebook.hidden_dim = 16;
        cfg.codebook.latent_dim = 8;
        cfg.codebook.reinit_every_epochs = 2;
        cfg
    }

    #[test]
    fn a_saved_codebook_loads_back_and_decodes_the_same() {
        let _guard = crate::torch_rng_lock();
        for levels in [1, 2] {
            let cfg = small_config(levels);
            let trained = pretrain(&cfg, &synthetic_demos(5, 30), Device::Cpu, |_| {}).unwrap();
            assert_eq!(trained.last.epoch, 3);
            let dir = tempfile::tempdir().unwrap();
            save(&trained, &cfg, dir.path()).unwrap();
            let (loaded, meta) = MacroVqVae::load(dir.path(), Device::Cpu).unwrap();
            assert_eq!(meta.levels, levels);
            let states = Tensor::randn([7, 39], (Kind::Double, Device::Cpu));
            let n = trained.model.shape.policy_codes() as i64;
            let codes = Tensor::from_slice(&(0..7).map(|c| c % n).collect::<Vec<i64>>());
            assert!(loaded
                .decode_codes(&states, &codes)
                .equal(&trained.model.decode_codes(&states, &codes)));
            assert!(loaded.lookup_table().equal(&trained.model.lookup_table()));
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        let _guard = crate::torch_rng_lock();
        let cfg = small_config(2);
        assert!(matches!(
            pretrain(&cfg, &synthetic_demos(1, 30), Device::Cpu, |_| {}),
            Err(PretrainError::TooFewDemos(1))
        ));
        let mut long = small_config(2);
        long.codebook.horizon = 40;
        assert!(matches!(
            pretrain(&long, &synthetic_demos(5, 30), Device::Cpu, |_| {}),
            Err(PretrainError::NoWindows { .. })
        ));
    }

    #[test]
    fn corrupt_checkpoints_are_clear_errors() {
        let _guard = crate::torch_rng_lock();
        let cfg = small_config(2);
        let trained = pretrain(&cfg, &synthetic_demos(4, 20), Device::Cpu, |_| {}).unwrap();
        let dir = tempfile::tempdir().unwrap();
        save(&trained, &cfg, dir.path()).unwrap();
        std::fs::write(dir.path().join("codebook.safetensors"), b"garbage").unwrap();
        let err = MacroVqVae::load(dir.path(), Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("codebook.safetensors"), "{err}");
        std::fs::remove_file(dir.path().join("codebook.json")).unwrap();
        let err = MacroVqVae::load(dir.path(), Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("codebook.json"), "{err}");
    }
}
