//! `himaq bench codebook`: seconds per training epoch of the macro-action VQ-VAE,
//! HiMAQ's Rust trainer next to the same model in PyTorch from Python
//! (`scripts/reference/bench_codebook.py`), on the same machine and thread count.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use himaq_common::codebook::{CodebookShape, LossWeights, MacroVqVae};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

use crate::pretrain::{train_epoch, Split};

#[derive(Debug, Clone, Serialize)]
pub struct CodebookBenchRow {
    pub levels: u8,
    pub float64: bool,
    pub threads: usize,
    pub windows: usize,
    pub rust_seconds_per_epoch: f64,
    pub python_seconds_per_epoch: Option<f64>,
}

/// Times `epochs` epochs (after one warm-up epoch) of the Rust trainer.
pub fn rust_epoch_seconds(
    shape: &CodebookShape,
    windows: usize,
    batch: usize,
    epochs: usize,
    seed: u64,
) -> f64 {
    tch::manual_seed(seed as i64);
    let model = MacroVqVae::new(shape.clone(), Device::Cpu);
    let mut opt =
        tch::nn::OptimizerConfig::build(tch::nn::Adam::default(), &model.vs, 3e-4).expect("Adam");
    let split = Split {
        states: Tensor::randn(
            [windows as i64, shape.obs_dim as i64],
            (shape.kind, Device::Cpu),
        ),
        macros: Tensor::randn(
            [windows as i64, (shape.horizon * shape.act_dim) as i64],
            (shape.kind, Device::Cpu),
        ),
    };
    let weights = LossWeights {
        commitment: 0.25,
        codebook: 1.0,
    };
    let (mut usage1, mut usage2) = (vec![0u64; shape.level1_codes()], vec![0u64; shape.k]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<i64> = (0..windows as i64).collect();
    let mut run = || {
        order.shuffle(&mut rng);
        train_epoch(
            &model,
            &mut opt,
            &split,
            &order,
            batch,
            weights,
            &mut usage1,
            &mut usage2,
        )
    };
    run();
    let start = Instant::now();
    for _ in 0..epochs {
        run();
    }
    start.elapsed().as_secs_f64() / epochs as f64
}

/// The same with PyTorch, through `python` (a venv with torch); None when it fails.
pub fn python_epoch_seconds(
    python: &Path,
    script: &Path,
    shape: &CodebookShape,
    windows: usize,
    batch: usize,
    epochs: usize,
    threads: usize,
) -> Option<f64> {
    let params = serde_json::json!({
        "windows": windows, "obs_dim": shape.obs_dim, "act_dim": shape.act_dim, "horizon": shape.horizon,
        "k": shape.k, "alpha": shape.alpha, "levels": shape.levels, "latent": shape.latent_dim,
        "hidden": shape.hidden_dim, "batch": batch, "epochs": epochs, "threads": threads,
        "float64": shape.kind == Kind::Double, "seed": 0,
    });
    let output = Command::new(python)
        .arg(script)
        .arg(params.to_string())
        .output()
        .ok()?;
    if !output.status.success() {
        tracing::warn!(
            "the PyTorch reference failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        return None;
    }
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
    value["seconds_per_epoch"].as_f64()
}
