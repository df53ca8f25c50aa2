//! `himaq plots RUN...`: redraws a run's learning-curve plots from its
//! `metrics.jsonl`, with the same reader the learner and `himaq report` use.
//! The learner draws them at every checkpoint, so a run stopped between
//! checkpoints, or archived before the reader learned to drop the lines a
//! resume superseded, keeps plots that no longer match its metrics.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;

use crate::cli::PlotsArgs;

pub fn run(args: &PlotsArgs) -> anyhow::Result<ExitCode> {
    for run_dir in &args.runs {
        let lines = redraw(run_dir)?;
        println!(
            "{}: plots redrawn from {lines} metrics line(s)",
            run_dir.join("plots").display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Checks the run has metrics to draw before touching its `plots/`, so a wrong
/// path or an empty file leaves the old plots in place.
fn redraw(run_dir: &Path) -> anyhow::Result<usize> {
    let metrics = run_dir.join("metrics.jsonl");
    let records = himaq_learner::curves::read_metrics(run_dir)
        .with_context(|| format!("cannot read {}", metrics.display()))?;
    anyhow::ensure!(
        !records.is_empty(),
        "{} holds no metrics lines (nothing to plot); the plots are left as they were",
        metrics.display()
    );
    himaq_learner::curves::draw(run_dir, &records)
        .with_context(|| format!("cannot write {}", run_dir.join("plots").display()))?;
    Ok(records.len())
}
