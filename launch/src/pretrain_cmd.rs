//! `himaq pretrain`: learn the codebooks, write a run folder.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use himaq_common::config::{self, PretrainConfig};
use himaq_common::plot::{LinePlot, Series};
use himaq_common::{demos, run_dir, torch_runtime};
use himaq_learner::pretrain::{self, EpochReport};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::cli::PretrainArgs;

pub fn run(args: &PretrainArgs) -> anyhow::Result<ExitCode> {
    let cfg: PretrainConfig = config::resolve(args.config.config.as_deref(), &args.overrides())?;
    let dir = pretrain_into(&cfg)?;
    println!("{}", dir.display());
    Ok(ExitCode::SUCCESS)
}

/// Runs a whole pretraining into its run folder; returns the folder. Also used by
/// `himaq train` when no pretrained run is given.
pub fn pretrain_into(cfg: &PretrainConfig) -> anyhow::Result<PathBuf> {
    let task = cfg.run.task;
    let device = torch_runtime::select_device(cfg.run.device)?;
    torch_runtime::set_threads(cfg.run.torch_threads);
    torch_runtime::apply_flush_denormals(cfg.run.flush_denormals);
    let source = demos::locate(task, cfg.data.demos.as_deref())?;
    let (loaded, _) = demos::load_one_origin(&source, task)?;
    let name = run_dir::default_name(task.name(), "pretrain", cfg.codebook.levels, cfg.run.seed);
    let dir = run_dir::create(cfg.run.out.as_deref(), &name)?;
    std::fs::write(dir.join("config.toml"), config::to_toml(cfg))?;
    crate::provenance::record(&dir, "pretrain", cfg.data.assets.as_deref())?;
    tracing::info!(
        "pretraining {} codebook on {} {} demos ({}) into {}",
        if cfg.codebook.levels == 2 {
            "HiMAQ's two-level"
        } else {
            "MAQ's single-level"
        },
        loaded.len(),
        task,
        source.path.display(),
        dir.display()
    );

    let mut metrics = run_dir::MetricsLog::open(&dir.join("metrics.jsonl"))?;
    let progress = ProgressBar::new(cfg.codebook.epochs as u64).with_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] epoch {pos}/{len} {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut epoch_lines = EpochLines::new(&progress, cfg.log.interval_s, cfg.codebook.epochs);
    let mut history: Vec<EpochReport> = Vec::new();
    let mut write_error = None;
    let trained = pretrain::pretrain(cfg, &loaded, device, |report| {
        let summary = format!(
            "recon {:.4} test {:.4} ppl {:.1}{}",
            report.train_recon_mse,
            report.test_recon_mse,
            report.level1.perplexity,
            report
                .level2
                .as_ref()
                .map_or(String::new(), |l2| format!("/{:.1}", l2.perplexity))
        );
        epoch_lines.epoch_done(report.epoch, &summary);
        progress.set_position(report.epoch as u64);
        progress.set_message(summary);
        if let Err(err) = metrics.write(&serde_json::to_value(report).expect("report serialises")) {
            write_error.get_or_insert(err);
        }
        history.push(report.clone());
    })?;
    progress.finish();
    if let Some(err) = write_error {
        return Err(err).context("writing metrics.jsonl");
    }
    pretrain::save(&trained, cfg, &dir.join("checkpoints"))?;
    write_plots(&dir.join("plots"), &history)?;
    let summary = json!({
        "task": task.name(), "levels": cfg.codebook.levels, "seed": cfg.run.seed,
        "demos": source.path, "train_episodes": trained.train_episodes, "test_episodes": trained.test_episodes,
        "final": trained.last,
    });
    run_dir::write_atomically(
        &dir.join(himaq_learner::pretrain::SUMMARY_FILE),
        serde_json::to_string_pretty(&summary)?,
    )?;
    let last = &trained.last;
    tracing::info!(
        "done: test recon MSE {:.5}, level 1 perplexity {:.1} ({} dead of {}){}",
        last.test_recon_mse,
        last.level1.perplexity,
        last.level1.dead,
        last.level1.codes,
        last.level2.as_ref().map_or(String::new(), |l2| format!(
            ", level 2 perplexity {:.1} ({} dead of {})",
            l2.perplexity, l2.dead, l2.codes
        ))
    );
    Ok(dir)
}

/// Progress as log lines when the bar cannot be drawn (stderr is a file or a
/// pipe, as under `nohup` or a batch system): the first and last epochs and at
/// most one in between per log interval, so a log shows pretraining moving.
struct EpochLines {
    progress: ProgressBar,
    interval: Duration,
    epochs: usize,
    last_line: Option<Instant>,
}

impl EpochLines {
    fn new(progress: &ProgressBar, interval_s: f64, epochs: usize) -> Self {
        Self {
            progress: progress.clone(),
            interval: Duration::from_secs_f64(interval_s),
            epochs,
            last_line: None,
        }
    }

    fn epoch_done(&mut self, epoch: usize, summary: &str) {
        let due = self
            .last_line
            .is_none_or(|at| at.elapsed() >= self.interval);
        if !self.progress.is_hidden() || !(due || epoch == self.epochs) {
            return;
        }
        self.last_line = Some(Instant::now());
        tracing::info!(
            "pretraining epoch {epoch}/{} | {summary} | {:.0} s",
            self.epochs,
            self.progress.elapsed().as_secs_f64()
        );
    }
}

fn write_plots(dir: &Path, history: &[EpochReport]) -> std::io::Result<()> {
    let series = |name: &str, f: &dyn Fn(&EpochReport) -> Option<f64>| Series {
        name: name.into(),
        points: history
            .iter()
            .filter_map(|r| f(r).map(|y| (r.epoch as f64, y)))
            .collect(),
        ..Default::default()
    };
    let recon = LinePlot {
        title: "Reconstruction error".into(),
        x_label: "epoch".into(),
        y_label: "MSE".into(),
        series: vec![
            series("train", &|r| Some(r.train_recon_mse)),
            series("test", &|r| Some(r.test_recon_mse)),
        ],
        log_y: true,
    };
    let mut usage_series = vec![
        series("level 1 perplexity", &|r| Some(r.level1.perplexity)),
        series("level 1 codes used", &|r| Some(r.level1.used as f64)),
    ];
    if history.first().is_some_and(|r| r.level2.is_some()) {
        usage_series.push(series("level 2 perplexity", &|r| {
            r.level2.as_ref().map(|l| l.perplexity)
        }));
        usage_series.push(series("level 2 codes used", &|r| {
            r.level2.as_ref().map(|l| l.used as f64)
        }));
    }
    let usage = LinePlot {
        title: "Code usage (train windows)".into(),
        x_label: "epoch".into(),
        y_label: "codes".into(),
        series: usage_series,
        log_y: false,
    };
    run_dir::write_atomically(&dir.join("recon_mse.svg"), recon.to_svg())?;
    run_dir::write_atomically(&dir.join("code_usage.svg"), usage.to_svg())
}
