//! An actor host's bridge: joins the run on the learner host, lays out a local
//! run folder its actors read (the run's configuration, the codebook), then
//! carries transitions, episodes and heartbeats out and weights and control in.
//!
//! The link may drop: the Zenoh client reconnects by itself and the bridge goes
//! on; transitions sent meanwhile block (backpressure to the actors) or are lost
//! in flight, which the learner host counts as dropped. The run ending (the
//! learner host says so) stops the local actors and ends the bridge with
//! [`Outcome::RunEnded`]; a learner host unheard of for `learner_timeout` ends
//! it with [`Outcome::LearnerLost`].

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use himaq_common::config::{self, RunKind, TrainConfig};
use himaq_common::messages::{Control, Weights};
use himaq_common::transport::{self, RunShape};
use serde::{Deserialize, Serialize};
use zenoh::handlers::{FifoChannel, RingChannel};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::join::{JoinError, JoinReply, JoinRequest, PROTOCOL};
use crate::keys::Keys;
use crate::secret::Credentials;
use crate::stats::{self, BridgeStats};
use crate::{zenoh_err, BridgeError};

/// How an actor host's bridge ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The learner host said the run is over.
    RunEnded,
    /// Stopped here (a signal).
    Stopped,
    /// No word from the learner host for `learner_timeout`.
    LearnerLost,
}

pub struct ActorHost {
    pub endpoint: String,
    pub run_id: String,
    pub host: String,
    pub actors: u32,
    pub credentials: Option<Credentials>,
    /// For a `tls/` endpoint.
    pub tls: crate::link::TlsFiles,
    /// The local run folder the actors read.
    pub out: PathBuf,
    pub connect_timeout: Duration,
    pub learner_timeout: Duration,
}

/// `<out>/remote.json`: what the join gave this host, written once the run
/// folder is complete (the launcher waits for it).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Joined {
    pub run_id: String,
    pub endpoint: String,
    pub host: String,
    pub first_actor_id: u32,
    pub actors: u32,
    pub generation: u64,
}

pub const JOINED_FILE: &str = "remote.json";

impl ActorHost {
    /// Connects and joins, then bridges until the run ends, `stop`, or the
    /// learner host is lost.
    pub fn run(&self, stop: &Arc<AtomicBool>) -> Result<Outcome, BridgeError> {
        let keys = Keys::new(&self.run_id)?;
        let session = crate::link::connect(
            &self.endpoint,
            self.credentials.as_ref(),
            &self.tls,
            self.connect_timeout,
        )?;
        let reply = self.join(&session, &keys)?;
        let cfg = self.lay_out_run(&reply)?;
        let shape = RunShape::for_run(&cfg).map_err(|e| BridgeError::Config(e.to_string()))?;
        tracing::info!(
            "joined run {} on {}: actors {}..{}",
            self.run_id,
            self.endpoint,
            reply.first_actor_id,
            reply.first_actor_id + reply.actors
        );
        let shared = Arc::new((keys, BridgeStats::default()));
        let ended = Arc::new(AtomicBool::new(false));
        let threads = [
            std::thread::Builder::new()
                .name("bridge-uplink".into())
                .spawn({
                    let (session, shared, stop) = (session.clone(), shared.clone(), stop.clone());
                    move || uplink(&session, &shared.0, &shared.1, shape, &stop)
                }),
            std::thread::Builder::new()
                .name("bridge-downlink".into())
                .spawn({
                    let (session, shared, stop, ended) =
                        (session.clone(), shared.clone(), stop.clone(), ended.clone());
                    move || downlink(&session, &shared.0, &shared.1, shape, &stop, &ended)
                }),
        ]
        .map(|t| t.expect("spawning a bridge thread"));
        let outcome = self.watch_learner(&session, &shared.0, &shared.1, stop, &ended);
        stop.store(true, Ordering::Relaxed);
        let mut result = Ok(outcome?);
        for thread in threads {
            if let Ok(Err(err)) = thread.join() {
                result = Err(err);
            }
        }
        let _ = stats::write_report(&self.out, &shared.1.report("actor-host", Vec::new()));
        let _ = session.close().wait();
        result
    }

    /// Asks for slots until the learner host answers or `connect_timeout`.
    fn join(&self, session: &Session, keys: &Keys) -> Result<JoinReply, BridgeError> {
        let request = JoinRequest {
            protocol: PROTOCOL,
            host: self.host.clone(),
            actors: self.actors,
        };
        let payload = serde_json::to_vec(&request).expect("a join request serialises");
        let deadline = Instant::now() + self.connect_timeout;
        loop {
            let replies = session
                .get(&keys.join)
                .payload(payload.clone())
                .timeout(Duration::from_secs(5))
                .wait()
                .map_err(zenoh_err("join query"))?;
            if let Ok(reply) = replies.recv() {
                return match reply.into_result() {
                    Ok(sample) => Ok(JoinReply::decode(&sample.payload().to_bytes())?),
                    Err(refusal) => Err(JoinError::Refused(
                        String::from_utf8_lossy(&refusal.payload().to_bytes()).into_owned(),
                    )
                    .into()),
                };
            }
            if Instant::now() >= deadline {
                return Err(BridgeError::Config(format!(
                    "no learner of run {} answered on {} within {:?}: is `himaq train --listen` running there, with this run id (its runtime.json)?",
                    self.run_id, self.endpoint, self.connect_timeout
                )));
            }
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Writes `<out>/config.toml` (the run's, with its paths made this host's),
    /// the codebook, then [`JOINED_FILE`].
    fn lay_out_run(&self, reply: &JoinReply) -> Result<TrainConfig, BridgeError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| BridgeError::Io { path, source }
        };
        let codebook_dir = self.out.join("codebook").join("checkpoints");
        std::fs::create_dir_all(&codebook_dir).map_err(io(&codebook_dir))?;
        let mut cfg: TrainConfig = toml::from_str(&reply.config_toml)
            .map_err(|e| BridgeError::Config(format!("the run's config.toml: {e}")))?;
        if !reply.codebook.is_empty() {
            for file in &reply.codebook {
                let known = himaq_common::codebook::CHECKPOINT_FILES.contains(&file.name.as_str());
                if !known {
                    return Err(BridgeError::Config(format!(
                        "the learner host sent a codebook file `{}` this host does not know",
                        file.name
                    )));
                }
                let path = codebook_dir.join(&file.name);
                std::fs::write(&path, &file.bytes).map_err(io(&path))?;
            }
            cfg.train.pretrained = Some(self.out.join("codebook"));
        }
        // This host's own assets; the learner host's paths mean nothing here.
        cfg.data.assets = None;
        cfg.run.out = Some(self.out.clone());
        cfg.runtime.actors = reply.actors as usize;
        cfg.cluster = Default::default();
        cfg.validate()
            .map_err(|e| BridgeError::Config(e.to_string()))?;
        let text = config::to_toml(&cfg);
        let path = self.out.join("config.toml");
        std::fs::write(&path, text).map_err(io(&path))?;
        let joined = Joined {
            run_id: self.run_id.clone(),
            endpoint: self.endpoint.clone(),
            host: self.host.clone(),
            first_actor_id: reply.first_actor_id,
            actors: reply.actors,
            generation: reply.generation,
        };
        let path = self.out.join(JOINED_FILE);
        himaq_common::run_dir::write_atomically(
            &path,
            serde_json::to_string_pretty(&joined).expect("serialises"),
        )
        .map_err(io(&path))?;
        Ok(cfg)
    }

    /// Follows the learner host's liveliness token until the run ends, `stop`,
    /// or it has been gone for `learner_timeout`.
    fn watch_learner(
        &self,
        session: &Session,
        keys: &Keys,
        stats: &BridgeStats,
        stop: &Arc<AtomicBool>,
        ended: &Arc<AtomicBool>,
    ) -> Result<Outcome, BridgeError> {
        let presence = session
            .liveliness()
            .declare_subscriber(&keys.learner_alive)
            .history(true)
            .with(FifoChannel::new(16))
            .wait()
            .map_err(zenoh_err("learner liveliness"))?;
        let mut gone_since: Option<Instant> = None;
        loop {
            if ended.load(Ordering::Relaxed) {
                return Ok(Outcome::RunEnded);
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(Outcome::Stopped);
            }
            while let Ok(Some(sample)) = presence.try_recv() {
                match sample.kind() {
                    SampleKind::Delete => {
                        tracing::warn!(
                            "lost the learner host: waiting for it (the link may come back)"
                        );
                        gone_since.get_or_insert_with(Instant::now);
                    }
                    SampleKind::Put => {
                        if gone_since.take().is_some() {
                            tracing::info!("the learner host is back");
                        }
                    }
                }
            }
            if gone_since.is_some_and(|at| at.elapsed() > self.learner_timeout) {
                tracing::error!(
                    "no learner host for {:?}: stopping this host's actors",
                    self.learner_timeout
                );
                return Ok(Outcome::LearnerLost);
            }
            let _ = stats::write_report(&self.out, &stats.report("actor-host", Vec::new()));
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// The local transitions, episodes and heartbeats -> Zenoh. Transitions go
/// unparsed (the learner host checks them); a congested link blocks the put,
/// which stops this thread draining the local buffer, which makes the actors
/// wait.
fn uplink(
    session: &Session,
    keys: &Keys,
    stats: &BridgeStats,
    shape: RunShape,
    stop: &Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let node = transport::node("bridge-uplink")?;
    let transitions = transport::TransitionReceiver::new(&node, &keys.run_id, &shape)?;
    let episodes = transport::EpisodeReceiver::new(&node, &keys.run_id, &shape)?;
    let health = transport::HeartbeatReceiver::new(&node, &keys.run_id, &shape)?;
    let publisher = |key: &String, congestion| {
        session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .priority(Priority::Data)
            .wait()
            .map_err(zenoh_err("publisher"))
    };
    let transitions_out = publisher(&keys.transitions, CongestionControl::Block)?;
    let episodes_out = publisher(&keys.episodes, CongestionControl::Block)?;
    // A heartbeat late is worth nothing; the next one follows.
    let health_out = publisher(&keys.health, CongestionControl::Drop)?;
    while !stop.load(Ordering::Relaxed) {
        let cpu_before = stats::thread_cpu_us();
        let mut moved = 0;
        while let Some(put) = transitions.try_recv_encoded(|bytes| {
            BridgeStats::add(&stats.transition_bytes, bytes.len() as u64);
            transitions_out.put(bytes.to_vec()).wait()
        })? {
            put.map_err(zenoh_err("transition put"))?;
            BridgeStats::add(&stats.transitions, 1);
            moved += 1;
            if moved == 64 {
                break; // let episodes and heartbeats through
            }
        }
        while let Some(summary) = episodes.try_recv()? {
            let text = serde_json::to_vec(&summary).expect("serialises");
            episodes_out
                .put(text)
                .wait()
                .map_err(zenoh_err("episode put"))?;
            BridgeStats::add(&stats.episodes, 1);
        }
        while let Some(beat) = health.try_recv()? {
            let text = serde_json::to_vec(&beat).expect("serialises");
            health_out
                .put(text)
                .wait()
                .map_err(zenoh_err("heartbeat put"))?;
            BridgeStats::add(&stats.heartbeats, 1);
        }
        BridgeStats::add(
            &stats.forwarding_cpu_us,
            stats::thread_cpu_us().saturating_sub(cpu_before),
        );
        if moved == 0 {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    Ok(())
}

/// Zenoh weights and control -> the local services; the run's end -> STOP to
/// the local actors and `ended`.
fn downlink(
    session: &Session,
    keys: &Keys,
    stats: &BridgeStats,
    shape: RunShape,
    stop: &Arc<AtomicBool>,
    ended: &Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let node = transport::node("bridge-downlink")?;
    let weights = transport::WeightsSender::new(&node, &keys.run_id, &shape)?;
    let control = transport::ControlSender::new(&node, &keys.run_id, &shape)?;
    let weights_in = session
        .declare_subscriber(&keys.weights)
        .with(RingChannel::new(1))
        .wait()
        .map_err(zenoh_err("weights subscriber"))?;
    let control_in = session
        .declare_subscriber(&keys.control)
        .with(FifoChannel::new(256))
        .wait()
        .map_err(zenoh_err("control subscriber"))?;
    let ended_in = session
        .declare_subscriber(&keys.ended)
        .with(FifoChannel::new(4))
        .wait()
        .map_err(zenoh_err("end subscriber"))?;
    let mut version = 0;
    // Forwarded as they came: each actor checks the checksum as it takes them
    // (a corrupt message is dropped and counted there); one of another size
    // is refused here.
    let expected_len = Weights::wire_len(shape.policy_params);
    let mut publish = |bytes: &[u8]| -> Result<(), BridgeError> {
        match Weights::peek_version(bytes) {
            Some(v) if bytes.len() == expected_len => {
                if v > version {
                    weights.send_encoded(bytes)?;
                    version = v;
                    BridgeStats::add(&stats.weights, 1);
                }
            }
            _ => BridgeStats::add(&stats.dropped_malformed, 1),
        }
        Ok(())
    };
    // The newest weights now: a host that joins after the last broadcast
    // (an IQL learner broadcasts once after its offline stage) gets them too.
    if let Ok(replies) = session.get(&keys.latest_weights).wait() {
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                publish(&sample.payload().to_bytes())?;
            }
        }
    }
    let mut last_connect = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if let Ok(Some(sample)) = weights_in.recv_timeout(Duration::from_millis(5)) {
            publish(&sample.payload().to_bytes())?;
        }
        while let Ok(Some(sample)) = control_in.try_recv() {
            match serde_json::from_slice::<Control>(&sample.payload().to_bytes()) {
                Ok(command) => {
                    control.send(command)?;
                    BridgeStats::add(&stats.controls, 1);
                }
                Err(_) => BridgeStats::add(&stats.dropped_malformed, 1),
            }
        }
        if let Ok(Some(_)) = ended_in.try_recv() {
            tracing::info!("the learner host ended the run: stopping this host's actors");
            control.send(Control {
                command: Control::STOP,
                target: Control::ALL_ACTORS,
                ..Default::default()
            })?;
            ended.store(true, Ordering::Relaxed);
            break;
        }
        if last_connect.elapsed() > Duration::from_millis(200) {
            // Actors restarted here get the current policy from history.
            weights.connect_new_subscribers()?;
            last_connect = Instant::now();
        }
    }
    Ok(())
}
