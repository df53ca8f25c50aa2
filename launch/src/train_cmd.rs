//! `himaq train`: resolve the configuration, pretrain the codebooks when no
//! pretrained run is given, write the run folder, then supervise the processes.

use std::path::Path;
use std::process::ExitCode;

use himaq_common::codebook::CodebookMeta;
use himaq_common::config::{self, Algorithm, PretrainConfig, TrainConfig};
use himaq_common::{demos, run_dir};
use himaq_learner::checkpoint;

use crate::cli::TrainArgs;

pub fn run(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    if let Some(dir) = &args.resume {
        return resume(args, dir);
    }
    if let Some(source) = &args.from_offline {
        return from_offline(args, source);
    }
    let mut cfg: TrainConfig = config::resolve(args.config.config.as_deref(), &args.overrides())?;
    if cfg.runtime.actors == 0 {
        cfg.runtime.actors = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
    }
    if let Some(given) = cfg.train.pretrained.clone() {
        adopt_codebook_shape(&mut cfg, &check_pretrained(&given)?)?;
        warn_if_other_protocol(&cfg, &given);
    }
    let name = run_dir::default_name(
        cfg.run.task.name(),
        &cfg.agent_kind(),
        cfg.codebook.levels,
        cfg.run.seed,
    );
    let dir = run_dir::create(cfg.run.out.as_deref(), &name)?;
    let pretrained = match &cfg.train.pretrained {
        Some(path) => path.clone(),
        None => {
            tracing::info!("no pretrained codebooks given: pretraining them first");
            let pretrain = PretrainConfig {
                protocol: cfg.train.protocol,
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
    adopt_codebook_shape(&mut cfg, &check_pretrained(&pretrained)?)?;
    cfg.train.pretrained = Some(pretrained.canonicalize()?);
    if cfg.train.algo != Algorithm::Sac {
        // RLPD and IQL read the human demos again: fail now, not in the learner.
        let source = demos::locate(cfg.run.task, cfg.data.demos.as_deref())?;
        cfg.data.demos = Some(source.path.canonicalize()?);
    }
    cfg.run.out = Some(dir.canonicalize()?);
    check_cluster(&mut cfg)?;
    std::fs::write(dir.join("config.toml"), config::to_toml(&cfg))?;
    crate::provenance::record(&dir, "train", cfg.data.assets.as_deref())?;
    if cfg.train.algo == Algorithm::Bc {
        let code = crate::bc_train::train(&cfg, &dir)?;
        println!("{}", dir.display());
        return Ok(code);
    }
    tracing::info!(
        "training {} on {} with {} actors into {}",
        cfg.train.algo.name(),
        cfg.run.task,
        cfg.runtime.actors,
        dir.display()
    );
    let code = crate::supervisor::supervise(&cfg, &dir, None)?;
    println!("{}", dir.display());
    Ok(code)
}

/// `himaq train --resume RUN [--steps N] [--actors N]`: the run's own configuration, the
/// learner restored from `checkpoints/resume`, actors numbering episodes past
/// every earlier one.
fn resume(args: &TrainArgs, dir: &Path) -> anyhow::Result<ExitCode> {
    let file = dir.join("config.toml");
    anyhow::ensure!(
        file.is_file(),
        "{} is not a training run: {} is missing",
        dir.display(),
        file.display()
    );
    let overrides = changes_to_a_run(args);
    let mut cfg: TrainConfig = config::resolve(Some(&file), &overrides)?;
    check_cluster(&mut cfg)?;
    anyhow::ensure!(
        cfg.train.algo != Algorithm::Bc,
        "{} is a behaviour cloning run, which trains in one go: start a new one (--set bc.epochs=N for longer)",
        dir.display()
    );
    let state = checkpoint::load_state(&dir.join("checkpoints"))?;
    let done = state.counters.macro_decisions;
    anyhow::ensure!(
        done < cfg.train.macro_decisions,
        "{} already made {done} of its {} macro decisions: raise the budget with --steps",
        dir.display(),
        cfg.train.macro_decisions
    );
    if !overrides.is_empty() {
        std::fs::write(&file, config::to_toml(&cfg))?;
    }
    let generation = state.next_generation;
    crate::provenance::record(dir, "resume", cfg.data.assets.as_deref())?;
    tracing::info!(
        "resuming {} at {done} of {} macro decisions",
        dir.display(),
        cfg.train.macro_decisions
    );
    let code = crate::supervisor::supervise(&cfg, dir, Some(generation))?;
    println!("{}", dir.display());
    Ok(code)
}

/// `himaq train --from-offline RUN`: a new run whose online stage starts where
/// RUN's offline stage ended (networks, optimizer moments, behaviour prior,
/// counters), so online settings can be compared without repeating IQL's 1e6
/// offline updates. The new run keeps RUN's offline metrics lines, so its curves
/// and clock start from there, and names RUN in `source.json`.
fn from_offline(args: &TrainArgs, source: &Path) -> anyhow::Result<ExitCode> {
    let offline = source.join("checkpoints").join(checkpoint::OFFLINE_DIR);
    anyhow::ensure!(
        offline.join("state.json").is_file(),
        "{} has no offline-stage checkpoint ({} with state.json): only IQL runs whose offline stage finished keep one",
        source.display(),
        offline.display()
    );
    let overrides = changes_to_a_run(args);
    let mut cfg: TrainConfig = config::resolve(Some(&source.join("config.toml")), &overrides)?;
    let name = run_dir::default_name(
        cfg.run.task.name(),
        cfg.train.algo.name(),
        cfg.codebook.levels,
        cfg.run.seed,
    );
    let dir = run_dir::create(args.out.as_deref(), &name)?;
    let checkpoints = dir.join("checkpoints");
    for target in [checkpoint::OFFLINE_DIR, checkpoint::RESUME_DIR] {
        copy_files(&offline, &checkpoints.join(target))?;
    }
    let reference = source.join("eval").join("reference.json");
    if reference.is_file() {
        std::fs::copy(&reference, dir.join("eval").join("reference.json"))?;
    }
    copy_offline_metrics(&source.join("metrics.jsonl"), &dir.join("metrics.jsonl"))?;
    let source = source.canonicalize()?;
    std::fs::write(
        dir.join("source.json"),
        serde_json::to_string_pretty(&serde_json::json!({ "offline_stage_of": source }))?,
    )?;
    cfg.run.out = Some(dir.canonicalize()?);
    check_cluster(&mut cfg)?;
    std::fs::write(dir.join("config.toml"), config::to_toml(&cfg))?;
    crate::provenance::record(&dir, "from-offline", cfg.data.assets.as_deref())?;
    let state = checkpoint::load_state(&checkpoints)?;
    tracing::info!(
        "a new online stage from the offline checkpoint of {} ({} updates) into {}",
        source.display(),
        state.counters.updates,
        dir.display()
    );
    let code = crate::supervisor::supervise(&cfg, &dir, Some(state.next_generation))?;
    println!("{}", dir.display());
    Ok(code)
}

/// What may change an existing run's configuration (`--resume`,
/// `--from-offline`): `--set`, then `--steps` and `--actors`.
fn changes_to_a_run(args: &TrainArgs) -> Vec<String> {
    let mut overrides = args.config.set.clone();
    if let Some(steps) = args.steps {
        overrides.push(format!("train.macro_decisions={steps}"));
    }
    if let Some(actors) = args.actors {
        overrides.push(format!("runtime.actors={actors}"));
    }
    if let Some(listen) = &args.listen {
        overrides.push(format!("cluster.listen={listen:?}"));
    }
    if let Some(file) = &args.secret_file {
        overrides.push(format!(
            "cluster.secret_file={:?}",
            file.display().to_string()
        ));
    }
    overrides
}

/// A listening run's credentials, checked now (owner-only, well-formed) rather
/// than in the bridge, and named by an absolute path for it.
fn check_cluster(cfg: &mut TrainConfig) -> anyhow::Result<()> {
    if cfg.cluster.listen.is_none() {
        return Ok(());
    }
    if let Some(file) = &cfg.cluster.secret_file {
        himaq_bridge::secret::read(file)?;
        cfg.cluster.secret_file = Some(file.canonicalize()?);
    } else {
        tracing::warn!(
            "cluster.allow_unauthenticated: any host that reaches the endpoint may join this run"
        );
    }
    Ok(())
}

/// Copies the plain files of one folder into another (created).
fn copy_files(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name()))?;
        }
    }
    Ok(())
}

/// The `"phase": "offline"` lines of a metrics file, copied into a new one.
fn copy_offline_metrics(from: &Path, to: &Path) -> anyhow::Result<()> {
    let text = match std::fs::read_to_string(from) {
        Ok(text) => text,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(err) => return Err(anyhow::anyhow!("reading {}: {err}", from.display())),
    };
    let mut kept = String::new();
    for line in text.lines() {
        let offline = serde_json::from_str::<serde_json::Value>(line)
            .map(|record| record["phase"] == "offline")
            .unwrap_or(false);
        if offline {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    std::fs::write(to, kept)?;
    Ok(())
}

/// The run's `codebook` section takes the pretrained codebooks' shape, so that
/// config.toml, run names and reports say what was trained (a `--levels 2` run
/// given MAQ's one-level codebooks is a MAQ run).
fn adopt_codebook_shape(cfg: &mut TrainConfig, meta: &CodebookMeta) -> anyhow::Result<()> {
    anyhow::ensure!(
        meta.task == cfg.run.task.name(),
        "the pretrained codebooks are for {}, the run is on {}",
        meta.task,
        cfg.run.task
    );
    let c = &mut cfg.codebook;
    if (c.levels, c.horizon, c.k, c.alpha) != (meta.levels, meta.horizon, meta.k, meta.alpha) {
        tracing::info!(
            "the pretrained codebooks have levels {}, H {}, K {}, alpha {}: the run uses them",
            meta.levels,
            meta.horizon,
            meta.k,
            meta.alpha
        );
    }
    (c.levels, c.horizon, c.k, c.alpha) = (meta.levels, meta.horizon, meta.k, meta.alpha);
    (c.latent_dim, c.hidden_dim, c.decoder_input) =
        (meta.latent_dim, meta.hidden_dim, meta.decoder_input);
    Ok(())
}

/// Codebooks pretrained under another protocol than the run's are allowed (an
/// ablation may want them), but said.
fn warn_if_other_protocol(cfg: &TrainConfig, pretrained: &Path) {
    let file = pretrained.join("config.toml");
    if let Ok(theirs) = config::resolve::<PretrainConfig>(Some(&file), &[]) {
        if theirs.protocol != cfg.train.protocol {
            tracing::warn!(
                "the codebooks in {} were pretrained under the {} protocol, this run follows {}",
                pretrained.display(),
                theirs.protocol.name(),
                cfg.train.protocol.name()
            );
        }
    }
}

fn check_pretrained(dir: &Path) -> anyhow::Result<CodebookMeta> {
    let checkpoints = dir.join("checkpoints");
    let meta = checkpoints.join(himaq_common::codebook::META_FILE);
    anyhow::ensure!(
        meta.is_file(),
        "{} is not a pretraining run: {} is missing (run `himaq pretrain` first, or omit --pretrained)",
        dir.display(),
        meta.display()
    );
    Ok(CodebookMeta::read(&checkpoints)?)
}
