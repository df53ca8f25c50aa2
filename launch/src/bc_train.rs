//! `himaq train --algo bc`: behaviour cloning within the command itself, with
//! no actors and no learner process (it needs no environment): the pretraining
//! run's train split of the demos, a metrics line per epoch, and the policy in
//! `checkpoints/policy.safetensors` for `himaq eval`.

use std::io::Write;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use himaq_common::config::TrainConfig;
use himaq_common::{demos, torch_runtime};
use himaq_learner::algos::bc;

pub fn train(cfg: &TrainConfig, dir: &Path) -> anyhow::Result<ExitCode> {
    let task = cfg.run.task;
    let source = demos::locate(task, cfg.data.demos.as_deref())?;
    let (loaded, _) = demos::load_one_origin(&source, task)?;
    let pretrained = himaq_common::codebook::pretrained_run(cfg)?;
    let (train_eps, test_eps) = himaq_learner::pretrain::read_split(pretrained, loaded.len())
        .with_context(|| format!("the demos in {}", source.path.display()))?;
    let pick = |episodes: &[usize]| episodes.iter().map(|&e| &loaded[e]).collect::<Vec<_>>();
    let device = torch_runtime::select_device(cfg.run.device)?;
    let metrics_path = dir.join("metrics.jsonl");
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .with_context(|| format!("opening {}", metrics_path.display()))?;
    tracing::info!(
        "behaviour cloning on {} train demos ({} held out), {} epochs",
        train_eps.len(),
        test_eps.len(),
        cfg.bc.epochs
    );
    let start = Instant::now();
    let mut write_error = None;
    let policy = bc::train(
        &cfg.bc,
        cfg.run.init,
        &pick(&train_eps),
        &pick(&test_eps),
        device,
        cfg.run.seed,
        |e| {
            let line = serde_json::json!({
                "phase": "bc", "epoch": e.epoch, "bc_loss": e.train_loss,
                "bc_test_loss": e.test_loss, "elapsed_s": start.elapsed().as_secs_f64(),
            });
            if let Err(err) = writeln!(metrics, "{line}") {
                write_error.get_or_insert(err);
            }
            if e.epoch % 10 == 0 || e.epoch == cfg.bc.epochs {
                tracing::info!(
                    "epoch {}/{} | loss {:.5} | test loss {:.5}",
                    e.epoch,
                    cfg.bc.epochs,
                    e.train_loss,
                    e.test_loss
                );
            }
        },
    )?;
    if let Some(err) = write_error {
        return Err(err).with_context(|| format!("writing {}", metrics_path.display()));
    }
    let checkpoints = dir.join("checkpoints");
    std::fs::create_dir_all(&checkpoints)?;
    let path = checkpoints.join("policy.safetensors");
    policy
        .save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    tracing::info!(
        "policy in {} ({:.1} s)",
        path.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
