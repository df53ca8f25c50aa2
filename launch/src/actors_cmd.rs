//! `himaq actors --connect ENDPOINT --run RUN_ID`: an actor host. Its bridge
//! joins the run on the learner host and lays out a local run folder; its
//! actors act on this host's cores and reach the learner through the bridge.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::cli::ActorsArgs;

pub fn run(args: &ActorsArgs) -> anyhow::Result<ExitCode> {
    if let Some(file) = &args.secret_file {
        // A bad file is named here, before anything connects.
        himaq_bridge::secret::read_one(file)?;
    }
    himaq_bridge::keys::Keys::new(&args.run)?;
    let host = match &args.host {
        Some(host) => host.clone(),
        None => hostname()?,
    };
    let actors = match args.actors {
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/remote-{}-{host}", args.run)));
    std::fs::create_dir_all(&out)?;
    let out = out.canonicalize()?;
    let mut bridge_args: Vec<OsString> = vec![
        "actors".into(),
        "--connect".into(),
        args.connect.clone().into(),
        "--run".into(),
        args.run.clone().into(),
        "--actors".into(),
        actors.to_string().into(),
        "--host".into(),
        host.clone().into(),
        "--out".into(),
        out.clone().into(),
        "--connect-timeout-s".into(),
        args.connect_timeout_s.to_string().into(),
        "--learner-timeout-s".into(),
        args.learner_timeout_s.to_string().into(),
    ];
    let tls = &args.tls;
    for (flag, file) in [
        ("--secret-file", &args.secret_file),
        ("--tls-ca", &tls.tls_ca),
        ("--tls-certificate", &tls.tls_certificate),
        ("--tls-private-key", &tls.tls_private_key),
    ] {
        if let Some(file) = file {
            let file = file
                .canonicalize()
                .with_context(|| format!("{flag} {}", file.display()))?;
            bridge_args.push(flag.into());
            bridge_args.push(file.into());
        }
    }
    tracing::info!(
        "joining run {} on {} as host `{host}` with {actors} actors (folder {})",
        args.run,
        args.connect,
        out.display()
    );
    crate::supervisor::supervise_actor_host(&bridge_args, &out)
}

fn hostname() -> anyhow::Result<String> {
    let mut buf = [0u8; 256];
    // SAFETY: a buffer of the length given; gethostname NUL-terminates within it.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    anyhow::ensure!(rc == 0, "gethostname failed: name this host with --host");
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let name: String = String::from_utf8_lossy(&buf[..end])
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .collect();
    anyhow::ensure!(
        !name.is_empty(),
        "this host has no usable name: give one with --host"
    );
    Ok(name)
}
