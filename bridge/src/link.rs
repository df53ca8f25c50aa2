//! The Zenoh sessions: the learner host listens (peer mode), an actor host
//! connects (client mode, which reconnects by itself when the link comes back).
//! Scouting is off on both, so a bridge talks only to the endpoint it is given.
//!
//! Endpoints are `tcp/<address>:<port>` (peers authenticated, the link not
//! encrypted) or `tls/<address>:<port>` (encrypted; with a CA given, mutual:
//! each side presents a certificate the other's CA signed).

use std::path::{Path, PathBuf};
use std::time::Duration;

use zenoh::{Config, Session, Wait};

use crate::secret::{self, Credentials};
use crate::{zenoh_err, BridgeError};

/// A host's TLS files (PEM). On the learner host the certificate and key are
/// the server's, and the CA, when given, makes TLS mutual: only peers with a
/// certificate it signed are accepted. On an actor host the CA verifies the
/// learner host (its certificate must name the address connected to), and the
/// certificate and key are presented to it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: Option<PathBuf>,
    pub certificate: Option<PathBuf>,
    pub private_key: Option<PathBuf>,
}

impl TlsFiles {
    fn is_empty(&self) -> bool {
        self.ca.is_none() && self.certificate.is_none() && self.private_key.is_none()
    }
}

fn base_config(mode: &str) -> Result<Config, BridgeError> {
    let mut config = Config::default();
    let mut set = |key: &str, value: &str| {
        config
            .insert_json5(key, value)
            .map_err(zenoh_err("configuration"))
    };
    set("mode", &format!("{mode:?}"))?;
    set("scouting/multicast/enabled", "false")?;
    set("scouting/gossip/enabled", "false")?;
    set("adminspace/enabled", "false")?;
    // A blocked put is backpressure here (a learner checkpointing, catching
    // up on updates), not a fault: Zenoh's default closes the link after 5 s
    // of it. A dead peer is still found by the session's lease (keep-alives on
    // their own queue).
    set(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        &BLOCK_BEFORE_CLOSE.as_micros().to_string(),
    )?;
    Ok(config)
}

/// How long a put may wait for room before Zenoh gives the link up.
const BLOCK_BEFORE_CLOSE: Duration = Duration::from_secs(3600);

fn set_path(config: &mut Config, key: &str, path: &Path) -> Result<(), BridgeError> {
    if !path.is_file() {
        return Err(BridgeError::Config(format!(
            "{key}: {} is not a file",
            path.display()
        )));
    }
    config
        .insert_json5(key, &serde_json::json!(path).to_string())
        .map_err(zenoh_err("TLS configuration"))
}

/// Checks that `endpoint` and `tls` agree, and writes the TLS files into
/// `config` for `side` (`listen` or `connect`).
fn configure_tls(
    config: &mut Config,
    endpoint: &str,
    tls: &TlsFiles,
    side: &str,
) -> Result<(), BridgeError> {
    let is_tls = endpoint.starts_with("tls/");
    if !is_tls && !endpoint.starts_with("tcp/") {
        return Err(BridgeError::Config(format!(
            "`{endpoint}` is neither a tcp/ nor a tls/ endpoint (tcp/<address>:<port>)"
        )));
    }
    if !is_tls {
        return match tls.is_empty() {
            true => Ok(()),
            false => Err(BridgeError::Config(format!(
                "TLS files given for the unencrypted endpoint `{endpoint}`: use tls/ in its place"
            ))),
        };
    }
    if let Some(key) = &tls.private_key {
        // A private key is a secret: readable by its owner only.
        secret::check_private(key)?;
        set_path(
            config,
            &format!("transport/link/tls/{side}_private_key"),
            key,
        )?;
    }
    if let Some(certificate) = &tls.certificate {
        set_path(
            config,
            &format!("transport/link/tls/{side}_certificate"),
            certificate,
        )?;
    }
    if let Some(ca) = &tls.ca {
        set_path(config, "transport/link/tls/root_ca_certificate", ca)?;
    }
    match side {
        "listen" => {
            if tls.certificate.is_none() || tls.private_key.is_none() {
                return Err(BridgeError::Config(format!(
                    "listening on `{endpoint}` needs the host's TLS certificate and private key"
                )));
            }
            if tls.ca.is_some() {
                config
                    .insert_json5("transport/link/tls/enable_mtls", "true")
                    .map_err(zenoh_err("TLS configuration"))?;
            }
        }
        _ => {
            if tls.ca.is_none() {
                return Err(BridgeError::Config(format!(
                    "connecting to `{endpoint}` needs the CA that signed the learner host's certificate"
                )));
            }
            if tls.certificate.is_some() != tls.private_key.is_some() {
                return Err(BridgeError::Config(
                    "a client certificate needs its private key, and the reverse".into(),
                ));
            }
            // A client certificate: the learner host asks for one (mutual TLS).
            if tls.certificate.is_some() {
                config
                    .insert_json5("transport/link/tls/enable_mtls", "true")
                    .map_err(zenoh_err("TLS configuration"))?;
            }
        }
    }
    Ok(())
}

/// The learner host's session, listening on `endpoint`. With `secret_file`, a
/// peer is accepted only with one of its `user:password` lines; on a `tls/`
/// endpoint, with `tls.ca`, only with a certificate that CA signed.
pub fn listen(
    endpoint: &str,
    secret_file: Option<&Path>,
    tls: &TlsFiles,
) -> Result<Session, BridgeError> {
    let mut config = base_config("peer")?;
    config
        .insert_json5(
            "listen/endpoints",
            &serde_json::json!([endpoint]).to_string(),
        )
        .map_err(zenoh_err("listen endpoint"))?;
    configure_tls(&mut config, endpoint, tls, "listen")?;
    if let Some(path) = secret_file {
        // Checked here (owner-only, well-formed) so that Zenoh's own reading
        // of it cannot fail later with a vaguer message.
        secret::read(path)?;
        config
            .insert_json5(
                "transport/auth/usrpwd/dictionary_file",
                &serde_json::json!(path).to_string(),
            )
            .map_err(zenoh_err("credentials"))?;
    }
    zenoh::open(config).wait().map_err(|e| BridgeError::Zenoh {
        what: "listening",
        message: format!("on {endpoint}: {e}"),
    })
}

/// An actor host's session to `endpoint`, presenting `credentials` (and on a
/// `tls/` endpoint its certificate). Waits up to `timeout` for the first
/// connection.
pub fn connect(
    endpoint: &str,
    credentials: Option<&Credentials>,
    tls: &TlsFiles,
    timeout: Duration,
) -> Result<Session, BridgeError> {
    let mut config = base_config("client")?;
    configure_tls(&mut config, endpoint, tls, "connect")?;
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(zenoh_err("connect configuration"))
    };
    set(
        "connect/endpoints",
        serde_json::json!([endpoint]).to_string(),
    )?;
    set("connect/timeout_ms", timeout.as_millis().to_string())?;
    if let Some(c) = credentials {
        set(
            "transport/auth/usrpwd/user",
            serde_json::json!(c.user).to_string(),
        )?;
        set(
            "transport/auth/usrpwd/password",
            serde_json::json!(c.password).to_string(),
        )?;
    }
    zenoh::open(config).wait().map_err(|e| BridgeError::Zenoh {
        what: "connecting",
        message: format!(
            "to {endpoint} (is the learner host listening, the port open, and are the credentials its?): {e}"
        ),
    })
}

/// Listens on `endpoint` once and lets go (`himaq doctor --listen`).
pub fn probe_listen(
    endpoint: &str,
    secret_file: Option<&Path>,
    tls: &TlsFiles,
) -> Result<(), BridgeError> {
    let session = listen(endpoint, secret_file, tls)?;
    session.close().wait().map_err(zenoh_err("closing"))
}

/// Connects to `endpoint` once, presenting `credentials`, and lets go
/// (`himaq doctor --connect`): reachable, and the credentials accepted.
pub fn probe_connect(
    endpoint: &str,
    credentials: Option<&Credentials>,
    tls: &TlsFiles,
    timeout: Duration,
) -> Result<(), BridgeError> {
    let session = connect(endpoint, credentials, tls, timeout)?;
    session.close().wait().map_err(zenoh_err("closing"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_tls_files_must_agree() {
        let mut config = base_config("peer").unwrap();
        let files = TlsFiles {
            certificate: Some("/nonexistent/cert.pem".into()),
            ..Default::default()
        };
        let err = configure_tls(&mut config, "tcp/127.0.0.1:7447", &files, "listen").unwrap_err();
        assert!(err.to_string().contains("use tls/"), "{err}");
        let err = configure_tls(
            &mut config,
            "udp/127.0.0.1:7447",
            &TlsFiles::default(),
            "listen",
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("neither a tcp/ nor a tls/"),
            "{err}"
        );
        let err = configure_tls(
            &mut config,
            "tls/127.0.0.1:7447",
            &TlsFiles::default(),
            "listen",
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("certificate and private key"),
            "{err}"
        );
        let err = configure_tls(
            &mut config,
            "tls/127.0.0.1:7447",
            &TlsFiles::default(),
            "connect",
        )
        .unwrap_err();
        assert!(err.to_string().contains("needs the CA"), "{err}");
        let err = configure_tls(&mut config, "tls/127.0.0.1:7447", &files, "connect").unwrap_err();
        assert!(err.to_string().contains("not a file"), "{err}");
    }
}
