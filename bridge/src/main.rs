//! `himaq-bridge`: one bridge process, started by `himaq train --listen` (role
//! `learner`) or by `himaq actors --connect` (role `actors`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use clap::{Parser, Subcommand};
use himaq_bridge::actor_host::{ActorHost, Outcome};
use himaq_bridge::learner_host::LearnerHost;
use himaq_common::config::{self, LogSection, TrainConfig};
use himaq_common::logging;

#[derive(Debug, Parser)]
#[command(
    name = "himaq-bridge",
    about = "Carries a HiMAQ run's services between hosts over Zenoh (started by `himaq train --listen` and `himaq actors`)"
)]
struct Args {
    #[command(subcommand)]
    role: Role,
}

#[derive(Debug, Subcommand)]
enum Role {
    /// On the learner host: accept actor hosts into the run.
    Learner {
        /// The run folder (its config.toml sets `[cluster]`).
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        run_id: String,
    },
    /// On an actor host: join the run and carry its actors' services.
    Actors {
        #[arg(long)]
        connect: String,
        #[arg(long)]
        run: String,
        #[arg(long)]
        actors: u32,
        /// The name this host joins under (its slots are kept for it).
        #[arg(long)]
        host: String,
        /// The `user:password` file (owner-readable only).
        #[arg(long)]
        secret_file: Option<PathBuf>,
        /// For a tls/ endpoint: the CA that signed the learner host's certificate.
        #[arg(long)]
        tls_ca: Option<PathBuf>,
        /// For mutual TLS: this host's certificate and private key.
        #[arg(long)]
        tls_certificate: Option<PathBuf>,
        #[arg(long)]
        tls_private_key: Option<PathBuf>,
        /// The local run folder for this host's actors.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 30)]
        connect_timeout_s: u64,
        #[arg(long, default_value_t = 120)]
        learner_timeout_s: u64,
    },
}

fn main() -> ExitCode {
    let args = Args::parse();
    let process = match &args.role {
        Role::Learner { .. } => "bridge (learner side)",
        Role::Actors { .. } => "bridge (actor side)",
    };
    logging::exit_status(process, run(args))
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    match args.role {
        Role::Learner { run_dir, run_id } => {
            let cfg: TrainConfig = config::resolve(Some(&run_dir.join("config.toml")), &[])?;
            logging::init(&cfg.log);
            let host = LearnerHost {
                cfg,
                run_dir,
                run_id,
            };
            host.run(&stop)?;
            Ok(ExitCode::SUCCESS)
        }
        Role::Actors {
            connect,
            run,
            actors,
            host,
            secret_file,
            tls_ca,
            tls_certificate,
            tls_private_key,
            out,
            connect_timeout_s,
            learner_timeout_s,
        } => {
            logging::init(&LogSection::default());
            let credentials = secret_file
                .as_deref()
                .map(himaq_bridge::secret::read_one)
                .transpose()?;
            let bridge = ActorHost {
                endpoint: connect,
                run_id: run,
                host,
                actors,
                credentials,
                tls: himaq_bridge::link::TlsFiles {
                    ca: tls_ca,
                    certificate: tls_certificate,
                    private_key: tls_private_key,
                },
                out,
                connect_timeout: Duration::from_secs(connect_timeout_s),
                learner_timeout: Duration::from_secs(learner_timeout_s),
            };
            match bridge.run(&stop)? {
                Outcome::RunEnded | Outcome::Stopped => Ok(ExitCode::SUCCESS),
                Outcome::LearnerLost => Ok(ExitCode::from(3)),
            }
        }
    }
}
