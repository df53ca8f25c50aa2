//! `himaq study serve|export`: the human-judgment study (`himaq_study`).

use std::process::ExitCode;

use anyhow::Context;

use crate::cli::{StudyCommand, StudyExportArgs, StudyServeArgs};

pub fn run(command: &StudyCommand) -> anyhow::Result<ExitCode> {
    match command {
        StudyCommand::Serve(args) => serve(args),
        StudyCommand::Export(args) => export(args),
    }
}

fn serve(args: &StudyServeArgs) -> anyhow::Result<ExitCode> {
    let options = himaq_study::ServeOptions {
        clips: args.clips.clone(),
        db: args
            .db
            .clone()
            .unwrap_or_else(|| args.clips.join("study.sqlite")),
        listen: args.listen,
        public_url: args.public_url.clone(),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the server's runtime")?;
    runtime.block_on(async {
        let stopped = stopped().context("installing the signal handlers")?;
        himaq_study::serve(options, stopped).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    println!("study server stopped; every vote is in the database");
    Ok(ExitCode::SUCCESS)
}

/// A future that completes on Ctrl-C or SIGTERM. The handlers are installed
/// here, before the server announces itself, so a signal sent as soon as
/// the address is printed still stops it cleanly.
fn stopped() -> std::io::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut interrupt = signal(SignalKind::interrupt())?;
    let mut terminate = signal(SignalKind::terminate())?;
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
    })
}

fn export(args: &StudyExportArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| {
        args.db
            .parent()
            .unwrap_or(std::path::Path::new("."))
            .join("results")
    });
    let files = himaq_study::export(&args.db, &out)?;
    println!(
        "{} files in {}: {}",
        files.len(),
        out.display(),
        files.join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
