//! Actors on other hosts: a bridge process on each host joins the run's iceoryx2
//! services on that host to one Zenoh session, so the actor and the learner keep
//! speaking shared memory on their own host and neither changes.
//!
//! - On the learner host ([`learner_host`]): transitions, episode summaries and
//!   heartbeats come in from Zenoh and are published on the local services
//!   (transitions with the actors' own backpressure: a full learner stalls the
//!   bridge, then Zenoh's link, then the remote actors); weights and control go
//!   out. It answers join requests ([`join`]) with the run's configuration and
//!   codebook and a range of actor ids.
//! - On an actor host ([`actor_host`]): the reverse, after joining.
//!
//! Keys are namespaced by run id ([`keys`]). Every message from a peer is checked
//! before it is forwarded ([`learner_host::Admission`]): a transition that fails
//! its checksum, comes from an actor id no host was given, names another run, or
//! follows a gap (lost in flight when a link dropped) is dropped and counted,
//! never trained on. Peers authenticate with Zenoh's user-password scheme
//! ([`secret`], [`link`]).

pub mod actor_host;
pub mod join;
pub mod keys;
pub mod learner_host;
pub mod link;
pub mod secret;
pub mod stats;

/// A bridge's failure: what it was doing and why.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Secret(#[from] secret::SecretError),
    #[error("zenoh {what}: {message}")]
    Zenoh { what: &'static str, message: String },
    #[error(transparent)]
    Transport(#[from] himaq_common::transport::TransportError),
    #[error(transparent)]
    Join(#[from] join::JoinError),
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Config(String),
}

pub(crate) fn zenoh_err(what: &'static str) -> impl Fn(zenoh::Error) -> BridgeError {
    move |e| BridgeError::Zenoh {
        what,
        message: e.to_string(),
    }
}
