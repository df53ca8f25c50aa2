//! The tracing subscriber every HiMAQ binary installs: logs go to stderr, so
//! stdout stays free for machine-readable output (`--json`).

use tracing_subscriber::EnvFilter;

use crate::config::{LogFormat, LogSection};

/// Installs the global subscriber. `RUST_LOG`, when set, wins over the configured
/// filter. Calling it twice is harmless (the second call does nothing).
pub fn init(log: &LogSection) {
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|value| EnvFilter::try_new(value).ok())
        .unwrap_or_else(|| EnvFilter::new(&log.filter));
    // Colour only on a terminal: logs redirected to a file stay plain text.
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    let _ = match log.format {
        LogFormat::Human => builder.with_target(false).try_init(),
        LogFormat::Json => builder.json().with_current_span(false).try_init(),
    };
}

/// An error and its causes on one line, `outer: cause: ...`, as `{:#}` of an
/// `anyhow::Error` prints them, but without a cause that the message before it
/// already ends with: the error enums here name their cause in their own message
/// and also keep it as `source`, which `{:#}` would print twice.
pub fn error_chain<'a>(
    chain: impl IntoIterator<Item = &'a (dyn std::error::Error + 'static)>,
) -> String {
    let mut line = String::new();
    for error in chain {
        let message = error.to_string();
        if line.ends_with(&message) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&message);
    }
    line
}

/// The end of a process's `main`: on error, one line naming the process and the
/// error's causes (through the log when one is installed, so JSON logs stay JSON;
/// on stderr otherwise) and exit status 1. Returning the error from `main` instead
/// would print Rust's multi-line `Debug` form after it, every cause again.
pub fn exit_status<E: AsRef<dyn std::error::Error + 'static>>(
    process: &str,
    result: Result<std::process::ExitCode, E>,
) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        Err(error) => {
            let line = error_chain(std::iter::successors(Some(error.as_ref()), |e| e.source()));
            if tracing::dispatcher::has_been_set() {
                tracing::error!("{process} stopped: {line}");
            } else {
                eprintln!("error: {process} stopped: {line}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot read config file x.toml: {source}")]
    struct Read {
        source: std::io::Error,
    }

    #[test]
    fn a_cause_named_in_its_message_is_printed_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let error = Read { source: io };
        let chain: Vec<&(dyn std::error::Error + 'static)> =
            vec![&error, std::error::Error::source(&error).unwrap()];
        assert_eq!(
            error_chain(chain),
            "cannot read config file x.toml: no such file"
        );
    }

    #[test]
    fn other_causes_are_joined() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let outer = std::io::Error::other("opening the run");
        let chain: Vec<&(dyn std::error::Error + 'static)> = vec![&outer, &io];
        assert_eq!(error_chain(chain), "opening the run: no such file");
    }
}
