//! Offline stage: learn the macro-action codebooks from human demonstrations.
//!
//! Read top to bottom: split the demos 9:1 by trajectory, cut H-step windows,
//! train the VQ-VAE with Adam (MAQ's step schedule: the learning rate is divided by
//! n+1 after every `lr_step_epochs` epochs), resample under-used prototypes every
//! `reinit_every_epochs` epochs (level-aware thresholds), and log one metrics line
//! per epoch. Defaults are the paper's (H 9, K 16, alpha 4, 100 epochs, batch 32).

use std::path::Path;
use std::time::Instant;

use himaq_common::codebook::reinit::{perplexity, reinit_underused, usage_counts};
use himaq_common::codebook::{CodebookMeta, CodebookShape, LossWeights, MacroVqVae};
use himaq_common::config::{Precision, PretrainConfig};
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

struct Split {
    states: Tensor,
    macros: Tensor,
}

fn to_tensors(windows: &Windows, kind: Kind, device: Device) -> Split {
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
        let (mut loss_sum, mut batches) = (0.0, 0usize);
        for chunk in order.chunks(c.batch_size) {
            let idx = Tensor::from_slice(chunk).to(device);
            let (states, macros) = (
                train.states.index_select(0, &idx),
                train.macros.index_select(0, &idx),
            );
            let (losses, q) = model.losses(&states, &macros, weights);
            opt.zero_grad();
            losses.total.backward();
            opt.step();
            loss_sum += losses.total.double_value(&[]);
            batches += 1;
            for (usage, counts) in [(&mut period_usage1, usage_counts(&q.i1, codes1))]
                .into_iter()
                .chain(
                    q.i2.as_ref()
                        .map(|i2| (&mut period_usage2, usage_counts(i2, codes2))),
                )
            {
                usage.iter_mut().zip(counts).for_each(|(u, c)| *u += c);
            }
        }
        let train_loss = loss_sum / batches as f64;
        if !train_loss.is_finite() {
            return Err(PretrainError::Diverged {
                epoch,
                loss: train_loss,
            });
        }

        let (mut reinit_level1, mut reinit_level2) = (0, 0);
        if (epoch + 1) % c.reinit_every_epochs == 0 && epoch + 1 < c.epochs {
            // Candidates are the latents each level covers, from the current
            // networks: e_t for level 1; for level 2 the q^Z_t after level 1 was
            // refreshed, as distinct prototypes (copies of one Z row would revive
            // several A prototypes as twins).
            let (_, _, _, e, _) = evaluate(&model, &train);
            reinit_level1 = reinit_underused(
                &model.level1,
                &period_usage1,
                c.reinit_min_uses_subaction as u64,
                &e,
                &mut rng,
            )
            .len();
            if let Some(level2) = &model.level2 {
                let (_, i1, _, _, _) = evaluate(&model, &train);
                let used: Vec<i64> = usage_counts(&i1, codes1)
                    .iter()
                    .enumerate()
                    .filter(|(_, &n)| n > 0)
                    .map(|(j, _)| j as i64)
                    .collect();
                let candidates = model
                    .level1
                    .detach()
                    .index_select(0, &Tensor::from_slice(&used).to(device));
                reinit_level2 = reinit_underused(
                    level2,
                    &period_usage2,
                    c.reinit_min_uses_action as u64,
                    &candidates,
                    &mut rng,
                )
                .len();
            }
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
    let c = &cfg.codebook;
    let meta = CodebookMeta {
        task: cfg.run.task.name().into(),
        seed: cfg.run.seed,
        epochs: c.epochs,
        obs_dim: cfg.run.task.obs_dim(),
        act_dim: cfg.run.task.act_dim(),
        horizon: c.horizon,
        levels: c.levels,
        k: c.k,
        alpha: c.alpha,
        latent_dim: c.latent_dim,
        hidden_dim: c.hidden_dim,
        decoder_input: c.decoder_input,
        float64: c.precision == Precision::Float64,
    };
    pretrained.model.save(dir, &meta)?;
    Ok(())
}
