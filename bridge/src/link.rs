//! The Zenoh sessions: the learner host listens (peer mode), an actor host
//! connects (client mode, which reconnects by itself when the link comes back).
//! Scouting is off on both, so a bridge talks only to the endpoint it is given.

use std::path::Path;
use std::time::Duration;

use zenoh::{Config, Session, Wait};

use crate::secret::{self, Credentials};
use crate::{zenoh_err, BridgeError};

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
    Ok(config)
}

/// The learner host's session, listening on `endpoint`. With `secret_file`, a
/// peer is accepted only with one of its `user:password` lines.
pub fn listen(endpoint: &str, secret_file: Option<&Path>) -> Result<Session, BridgeError> {
    let mut config = base_config("peer")?;
    config
        .insert_json5(
            "listen/endpoints",
            &serde_json::json!([endpoint]).to_string(),
        )
        .map_err(zenoh_err("listen endpoint"))?;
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

/// An actor host's session to `endpoint`, presenting `credentials`. Waits up
/// to `timeout` for the first connection.
pub fn connect(
    endpoint: &str,
    credentials: Option<&Credentials>,
    timeout: Duration,
) -> Result<Session, BridgeError> {
    let mut config = base_config("client")?;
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
pub fn probe_listen(endpoint: &str, secret_file: Option<&Path>) -> Result<(), BridgeError> {
    let session = listen(endpoint, secret_file)?;
    session.close().wait().map_err(zenoh_err("closing"))
}

/// Connects to `endpoint` once, presenting `credentials`, and lets go
/// (`himaq doctor --connect`): reachable, and the credentials accepted.
pub fn probe_connect(
    endpoint: &str,
    credentials: Option<&Credentials>,
    timeout: Duration,
) -> Result<(), BridgeError> {
    let session = connect(endpoint, credentials, timeout)?;
    session.close().wait().map_err(zenoh_err("closing"))
}
