//! `himaq train`: resolve the configuration, pretrain the codebooks when no
//! pretrained run is given, write the run folder, then supervise the processes.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use himaq_common::config::{self, PretrainConfig, TrainConfig};
use himaq_common::run_dir;

use crate::cli::TrainArgs;

pub fn run(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let mut cfg: TrainConfig = config::resolve(args.config.config.as_deref(), &args.overrides())?;
    if cfg.runtime.actors == 0 {
        cfg.runtime.actors = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
    }
    let name = run_dir::default_name(
        cfg.run.task.name(),
        cfg.train.algo.name(),
        cfg.codebook.levels,
        cfg.run.seed,
    );
    let dir = run_dir::create(cfg.run.out.as_deref(), &name)?;
    let pretrained = match &cfg.train.pretrained {
        Some(path) => path.clone(),
        None => {
            tracing::info!("no pretrained codebooks given: pretraining them first");
            let pretrain = PretrainConfig {
                run: config::RunSection {
                    out: Some(dir.join("pretrain")),
                    ..cfg.run.clone()
                },
                data: cfg.data.clone(),
                codebook: cfg.codebook.clone(),
                log: cfg.log.clone(),
            };
            crate::pretrain_cmd::pretrain_into(&pretrain)?
        }
    };
    check_pretrained(&pretrained)?;
    cfg.train.pretrained = Some(pretrained.canonicalize()?);
    cfg.run.out = Some(dir.canonicalize()?);
    std::fs::write(dir.join("config.toml"), config::to_toml(&cfg))?;
    tracing::info!(
        "training {} on {} with {} actors into {}",
        cfg.train.algo.name(),
        cfg.run.task,
        cfg.runtime.actors,
        dir.display()
    );
    let code = crate::supervisor::supervise(&cfg, &dir)?;
    println!("{}", dir.display());
    Ok(code)
}

fn check_pretrained(dir: &Path) -> anyhow::Result<()> {
    let meta = dir
        .join("checkpoints")
        .join(himaq_common::codebook::META_FILE);
    anyhow::ensure!(
        meta.is_file(),
        "{} is not a pretraining run: {} is missing (run `himaq pretrain` first, or omit --pretrained)",
        dir.display(),
        meta.display()
    );
    std::fs::read_to_string(&meta).with_context(|| format!("reading {}", meta.display()))?;
    Ok(())
}
