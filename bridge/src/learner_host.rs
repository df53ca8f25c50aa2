//! The learner host's bridge: listens for actor hosts, admits their messages
//! onto the run's local iceoryx2 services, and sends weights and control out.
//!
//! Threads, each with its own iceoryx2 node (ports stay on the thread that made
//! them):
//! - inbound: Zenoh transitions and episodes -> [`Admission`] -> the local
//!   transitions and episodes services. A full learner makes the local send
//!   wait, which stops this thread taking from Zenoh's bounded queue, which
//!   stops Zenoh reading the link: backpressure reaches the remote actors;
//! - outbound: local weights (latest wins: while a slow link takes one
//!   broadcast, only the newest waiting is sent next) and control -> Zenoh;
//! - Zenoh's own threads answer join and latest-weights queries and note
//!   heartbeats (never blocked by the inbound backlog);
//! - the caller's: every second, the stats file and which hosts went silent.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use himaq_common::config::TrainConfig;
use himaq_common::messages::{Control, EpisodeId, EpisodeSummary, Heartbeat, Transition};
use himaq_common::transport::{self, RunShape};
use zenoh::handlers::FifoChannel;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

use crate::join::{JoinReply, JoinRequest, RunFile, Slots, PROTOCOL};
use crate::keys::Keys;
use crate::stats::{self, BridgeStats, HostReport};
use crate::{zenoh_err, BridgeError};

/// Zenoh's queue of received transitions before it stops reading the link.
const INBOUND_QUEUE: usize = 256;

/// Why a peer's transition was not forwarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Malformed,
    UnknownActor,
    WrongRun,
    /// After a gap in its actor's stream, until that actor starts an episode.
    AfterGap {
        lost: u64,
    },
}

#[derive(Debug, Default)]
struct Stream {
    episode_id: u64,
    next_step: u32,
    /// A gap was seen in this episode: its later transitions are dropped.
    broken: bool,
}

/// The checks every remote transition passes before the learner sees it: it
/// decodes (checksum, sizes) to this run's shape, names this run, comes from
/// an actor id a host was given, and continues its actor's stream without a
/// gap. Transitions lost in flight (a link that dropped and came back) leave a
/// gap; the rest of that episode is dropped here, so that the learner's order
/// checks see an episode cut short (counted as dropped there), never a
/// transition out of order, and nothing is trained on twice.
pub struct Admission {
    run_id: String,
    shape: RunShape,
    streams: HashMap<u32, Stream>,
}

impl Admission {
    pub fn new(run_id: &str, shape: RunShape) -> Self {
        Self {
            run_id: run_id.to_string(),
            shape,
            streams: HashMap::new(),
        }
    }

    /// `bytes` as received on `key`: the transition to forward, or why not.
    pub fn admit(&mut self, key: &str, bytes: &[u8], slots: &Slots) -> Result<Transition, Refusal> {
        if Keys::run_of(key) != Some(self.run_id.as_str()) {
            return Err(Refusal::WrongRun);
        }
        let t = Transition::decode(bytes).map_err(|_| Refusal::Malformed)?;
        let fits = t.state.len() == self.shape.obs_dim
            && t.horizon as usize == self.shape.horizon
            && t.act_dim() == self.shape.act_dim;
        if !fits {
            return Err(Refusal::Malformed);
        }
        if slots.host_of(t.actor_id).is_none() || EpisodeId(t.episode_id).actor() != t.actor_id {
            return Err(Refusal::UnknownActor);
        }
        let stream = self.streams.entry(t.actor_id).or_default();
        if t.episode_id != stream.episode_id || stream.next_step == 0 && !stream.broken {
            // A new episode: it must start at its first step.
            *stream = Stream {
                episode_id: t.episode_id,
                next_step: t.step + 1,
                broken: t.step != 0,
            };
            return if t.step == 0 {
                Ok(t)
            } else {
                Err(Refusal::AfterGap {
                    lost: u64::from(t.step),
                })
            };
        }
        let expected = stream.next_step;
        if t.step >= expected {
            stream.next_step = t.step + 1;
        }
        if t.step != expected {
            stream.broken = true;
            return Err(Refusal::AfterGap {
                lost: u64::from(t.step.saturating_sub(expected)),
            });
        }
        if stream.broken {
            return Err(Refusal::AfterGap { lost: 0 });
        }
        Ok(t)
    }
}

/// What the learner host's bridge serves: the run and its folder.
pub struct LearnerHost {
    pub cfg: TrainConfig,
    pub run_dir: PathBuf,
    pub run_id: String,
}

/// State the Zenoh callbacks and the bridge's threads share.
struct Shared {
    keys: Keys,
    slots: Mutex<Slots>,
    stats: BridgeStats,
    /// When each host was last heard from (a heartbeat of one of its actors).
    heard: Mutex<HashMap<String, Instant>>,
    /// The newest weights broadcast, encoded, for hosts that (re)join.
    latest_weights: Mutex<Option<Vec<u8>>>,
}

impl LearnerHost {
    /// Serves until `stop`; then tells the actor hosts the run has ended.
    pub fn run(&self, stop: &Arc<AtomicBool>) -> Result<(), BridgeError> {
        let listen = self.cfg.cluster.listen.as_deref().ok_or_else(|| {
            BridgeError::Config("the run's config.toml sets no cluster.listen".into())
        })?;
        let shape = RunShape::for_run(&self.cfg).map_err(|e| BridgeError::Config(e.to_string()))?;
        let cluster = &self.cfg.cluster;
        let tls = crate::link::TlsFiles {
            ca: cluster.tls_ca.clone(),
            certificate: cluster.tls_certificate.clone(),
            private_key: cluster.tls_private_key.clone(),
        };
        let session = crate::link::listen(listen, cluster.secret_file.as_deref(), &tls)?;
        let shared = Arc::new(Shared {
            keys: Keys::new(&self.run_id)?,
            slots: Mutex::new(Slots::new(
                self.cfg.runtime.actors as u32,
                self.cfg.cluster.remote_actors as u32,
            )),
            stats: BridgeStats::default(),
            heard: Mutex::new(HashMap::new()),
            latest_weights: Mutex::new(None),
        });
        let join_reply = JoinTemplate::read(&self.cfg, &self.run_dir)?;
        let _token = session
            .liveliness()
            .declare_token(&shared.keys.learner_alive)
            .wait()
            .map_err(zenoh_err("liveliness token"))?;
        let _join = serve_joins(&session, &shared, join_reply)?;
        let _latest = serve_latest_weights(&session, &shared)?;
        let _health = note_heartbeats(&session, &shared)?;
        tracing::info!(
            "listening on {listen} for actor hosts: `himaq actors --connect {listen} --run {} --actors N`",
            self.run_id
        );

        let threads = [
            spawn_named("bridge-inbound", {
                let (session, shared, stop) = (session.clone(), shared.clone(), stop.clone());
                move || inbound(&session, &shared, shape, &stop)
            })?,
            spawn_named("bridge-outbound", {
                let (session, shared, stop) = (session.clone(), shared.clone(), stop.clone());
                move || outbound(&session, &shared, shape, &stop)
            })?,
        ];
        let timeout = Duration::from_millis(self.cfg.cluster.host_timeout_ms);
        let mut silent: Vec<String> = Vec::new();
        while !stop.load(Ordering::Relaxed) && threads.iter().all(|t| !t.is_finished()) {
            std::thread::sleep(Duration::from_millis(200));
            watch_hosts(&shared, timeout, &mut silent);
            let report = shared
                .stats
                .report("learner-host", host_reports(&shared, timeout));
            let _ = stats::write_report(&self.run_dir, &report);
        }
        stop.store(true, Ordering::Relaxed);
        let mut result = Ok(());
        for thread in threads {
            if let Ok(Err(err)) = thread.join() {
                result = Err(err);
            }
        }
        announce_end(&session, &shared.keys);
        let report = shared
            .stats
            .report("learner-host", host_reports(&shared, timeout));
        let _ = stats::write_report(&self.run_dir, &report);
        let _ = session.close().wait();
        result
    }
}

fn spawn_named(
    name: &str,
    body: impl FnOnce() -> Result<(), BridgeError> + Send + 'static,
) -> Result<std::thread::JoinHandle<Result<(), BridgeError>>, BridgeError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(body)
        .map_err(|source| BridgeError::Io {
            path: PathBuf::from(name),
            source,
        })
}

/// The parts of every join reply that do not depend on the host.
#[derive(Clone)]
struct JoinTemplate {
    config_toml: String,
    codebook: Vec<RunFile>,
}

impl JoinTemplate {
    fn read(cfg: &TrainConfig, run_dir: &Path) -> Result<Self, BridgeError> {
        let read =
            |path: PathBuf| std::fs::read(&path).map_err(|source| BridgeError::Io { path, source });
        let config_toml = String::from_utf8_lossy(&read(run_dir.join("config.toml"))?).into_owned();
        let mut codebook = Vec::new();
        if !cfg.acts_with_primitive_actions() {
            let dir = himaq_common::codebook::pretrained_run(cfg)
                .map_err(|e| BridgeError::Config(e.to_string()))?
                .join("checkpoints");
            for name in himaq_common::codebook::CHECKPOINT_FILES {
                codebook.push(RunFile {
                    name: name.to_string(),
                    bytes: read(dir.join(name))?,
                });
            }
        }
        Ok(Self {
            config_toml,
            codebook,
        })
    }
}

fn serve_joins(
    session: &Session,
    shared: &Arc<Shared>,
    template: JoinTemplate,
) -> Result<zenoh::query::Queryable<()>, BridgeError> {
    let shared = shared.clone();
    session
        .declare_queryable(&shared.keys.join.clone())
        .callback(move |query| {
            let request: Result<JoinRequest, String> = query
                .payload()
                .map(|p| p.to_bytes())
                .ok_or_else(|| "a join request without a payload".to_string())
                .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()));
            let admitted = request.and_then(|r| {
                let slots = shared
                    .slots
                    .lock()
                    .unwrap()
                    .admit(&r)
                    .map_err(|e| e.to_string())?;
                Ok((r, slots))
            });
            let sent = match admitted {
                Ok((request, slots)) => {
                    tracing::info!(
                        host = request.host,
                        "actor host joined: actors {}..{}, generation {}",
                        slots.first_actor_id,
                        slots.first_actor_id + slots.actors,
                        slots.next_generation
                    );
                    shared
                        .heard
                        .lock()
                        .unwrap()
                        .insert(request.host, Instant::now());
                    let reply = JoinReply {
                        protocol: PROTOCOL,
                        first_actor_id: slots.first_actor_id,
                        actors: slots.actors,
                        generation: slots.next_generation,
                        config_toml: template.config_toml.clone(),
                        codebook: template.codebook.clone(),
                    };
                    query.reply(query.key_expr().clone(), reply.encode()).wait()
                }
                Err(message) => {
                    tracing::warn!("refused a join: {message}");
                    query.reply_err(message).wait()
                }
            };
            if let Err(err) = sent {
                tracing::warn!("could not answer a join request: {err}");
            }
        })
        .wait()
        .map_err(zenoh_err("join queryable"))
}

fn serve_latest_weights(
    session: &Session,
    shared: &Arc<Shared>,
) -> Result<zenoh::query::Queryable<()>, BridgeError> {
    let shared = shared.clone();
    session
        .declare_queryable(&shared.keys.latest_weights.clone())
        .callback(move |query| {
            let latest = shared.latest_weights.lock().unwrap().clone();
            if let Some(bytes) = latest {
                if let Err(err) = query.reply(query.key_expr().clone(), bytes).wait() {
                    tracing::warn!("could not answer a weights query: {err}");
                }
            }
        })
        .wait()
        .map_err(zenoh_err("weights queryable"))
}

fn note_heartbeats(
    session: &Session,
    shared: &Arc<Shared>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let shared = shared.clone();
    session
        .declare_subscriber(&shared.keys.health.clone())
        .callback(move |sample| {
            let Ok(beat) = serde_json::from_slice::<Heartbeat>(&sample.payload().to_bytes()) else {
                BridgeStats::add(&shared.stats.dropped_malformed, 1);
                return;
            };
            let host = shared
                .slots
                .lock()
                .unwrap()
                .host_of(beat.actor_id)
                .map(str::to_string);
            match host {
                Some(host) => {
                    BridgeStats::add(&shared.stats.heartbeats, 1);
                    shared.heard.lock().unwrap().insert(host, Instant::now());
                }
                None => BridgeStats::add(&shared.stats.dropped_unknown_actor, 1),
            }
        })
        .wait()
        .map_err(zenoh_err("health subscriber"))
}

/// Logs each host that falls silent past `timeout`, and each that comes back.
fn watch_hosts(shared: &Shared, timeout: Duration, silent: &mut Vec<String>) {
    let heard = shared.heard.lock().unwrap();
    for (host, at) in heard.iter() {
        let is_silent = at.elapsed() > timeout;
        let was_silent = silent.contains(host);
        if is_silent && !was_silent {
            tracing::warn!(
                host,
                "actor host silent for {:?}: training on without it",
                at.elapsed()
            );
            silent.push(host.clone());
        } else if !is_silent && was_silent {
            tracing::info!(host, "actor host heard from again");
            silent.retain(|h| h != host);
        }
    }
}

fn host_reports(shared: &Shared, timeout: Duration) -> Vec<HostReport> {
    let heard = shared.heard.lock().unwrap();
    let slots = shared.slots.lock().unwrap();
    slots
        .hosts()
        .iter()
        .map(|(host, s)| HostReport {
            host: host.clone(),
            first_actor_id: s.first_actor_id,
            actors: s.actors,
            alive: heard.get(host).is_some_and(|at| at.elapsed() <= timeout),
        })
        .collect()
}

/// Zenoh -> checks -> the local transitions and episodes services.
fn inbound(
    session: &Session,
    shared: &Shared,
    shape: RunShape,
    stop: &Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let node = transport::node("bridge-inbound")?;
    let keys = &shared.keys;
    let transitions = transport::TransitionSender::new(&node, &keys.run_id, &shape, stop.clone())?;
    let episodes = transport::EpisodeSender::new(&node, &keys.run_id, &shape)?;
    let remote_transitions = session
        .declare_subscriber(&keys.any_run_transitions)
        .with(FifoChannel::new(INBOUND_QUEUE))
        .wait()
        .map_err(zenoh_err("transitions subscriber"))?;
    let remote_episodes = session
        .declare_subscriber(&keys.episodes)
        .with(FifoChannel::new(1024))
        .wait()
        .map_err(zenoh_err("episodes subscriber"))?;
    let mut admission = Admission::new(&keys.run_id, shape);
    let stats = &shared.stats;
    while !stop.load(Ordering::Relaxed) {
        let Ok(next) = remote_transitions.recv_timeout(Duration::from_millis(20)) else {
            break; // the session closed
        };
        let cpu_before = stats::thread_cpu_us();
        if let Some(sample) = next {
            let bytes = sample.payload().to_bytes();
            let verdict = {
                let mut slots = shared.slots.lock().unwrap();
                let verdict = admission.admit(sample.key_expr().as_str(), &bytes, &slots);
                if let Ok(t) = &verdict {
                    slots.saw_generation(t.actor_id, EpisodeId(t.episode_id).generation());
                }
                verdict
            };
            match verdict {
                Ok(_) => {
                    // A learner restarting from its checkpoint takes nothing for
                    // a while: hold on (the remote actors wait meanwhile).
                    while let Err(err) = transitions.send_encoded(&bytes) {
                        if stop.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        tracing::warn!(
                            "the learner takes no transitions ({err}): holding the remote ones"
                        );
                    }
                    BridgeStats::add(&stats.transitions, 1);
                    BridgeStats::add(&stats.transition_bytes, bytes.len() as u64);
                }
                Err(refusal) => count_refusal(stats, refusal),
            }
        }
        while let Ok(Some(sample)) = remote_episodes.try_recv() {
            let summary: Option<EpisodeSummary> =
                serde_json::from_slice(&sample.payload().to_bytes()).ok();
            match summary {
                Some(s) if shared.slots.lock().unwrap().host_of(s.actor_id).is_some() => {
                    episodes.send(s)?;
                    BridgeStats::add(&stats.episodes, 1);
                }
                Some(_) => BridgeStats::add(&stats.dropped_unknown_actor, 1),
                None => BridgeStats::add(&stats.dropped_malformed, 1),
            }
        }
        BridgeStats::add(
            &stats.forwarding_cpu_us,
            stats::thread_cpu_us().saturating_sub(cpu_before),
        );
    }
    Ok(())
}

fn count_refusal(stats: &BridgeStats, refusal: Refusal) {
    let counter = match refusal {
        Refusal::Malformed => &stats.dropped_malformed,
        Refusal::UnknownActor => &stats.dropped_unknown_actor,
        Refusal::WrongRun => &stats.dropped_wrong_run,
        Refusal::AfterGap { lost } => {
            BridgeStats::add(&stats.lost_in_flight, lost);
            &stats.dropped_after_gap
        }
    };
    BridgeStats::add(counter, 1);
}

/// The local weights and control services -> Zenoh.
fn outbound(
    session: &Session,
    shared: &Shared,
    shape: RunShape,
    stop: &Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let node = transport::node("bridge-outbound")?;
    let keys = &shared.keys;
    let mut weights = transport::WeightsReceiver::new(&node, &keys.run_id, &shape)?;
    let control = transport::ControlReceiver::new(&node, &keys.run_id, &shape)?;
    // Blocking, not dropping: Zenoh fragments a policy (a megabyte) and would
    // drop such a message whole under congestion. Latest-wins holds all the
    // same: while a put waits, newer broadcasts replace older ones locally
    // (`try_latest` takes only the newest).
    let weights_out = session
        .declare_publisher(keys.weights.clone())
        .congestion_control(CongestionControl::Block)
        .priority(Priority::DataHigh)
        .wait()
        .map_err(zenoh_err("weights publisher"))?;
    let control_out = session
        .declare_publisher(keys.control.clone())
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .wait()
        .map_err(zenoh_err("control publisher"))?;
    while !stop.load(Ordering::Relaxed) {
        let mut idle = true;
        if let Some(bytes) = weights.try_latest_encoded()? {
            *shared.latest_weights.lock().unwrap() = Some(bytes.clone());
            weights_out
                .put(bytes)
                .wait()
                .map_err(zenoh_err("weights put"))?;
            BridgeStats::add(&shared.stats.weights, 1);
            idle = false;
        }
        while let Some(command) = control.try_recv()? {
            let text = serde_json::to_vec(&command).expect("a control message serialises");
            control_out
                .put(text)
                .wait()
                .map_err(zenoh_err("control put"))?;
            BridgeStats::add(&shared.stats.controls, 1);
            idle = false;
        }
        if idle {
            // A broadcast waits half this on average before it leaves.
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

/// Tells the actor hosts the run is over (they stop their actors and exit 0),
/// and gives the message a moment to leave before the session closes.
fn announce_end(session: &Session, keys: &Keys) {
    let stop_all = Control {
        command: Control::STOP,
        target: Control::ALL_ACTORS,
        ..Default::default()
    };
    let text = serde_json::to_vec(&stop_all).expect("a control message serialises");
    if let Err(err) = session
        .put(&keys.ended, text)
        .congestion_control(CongestionControl::Block)
        .wait()
    {
        tracing::warn!("could not tell the actor hosts the run ended: {err}");
    }
    std::thread::sleep(Duration::from_millis(300));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::join::JoinRequest;
    use himaq_common::messages::TransitionFlags;

    const SHAPE: RunShape = RunShape {
        actors: 1,
        obs_dim: 3,
        horizon: 2,
        act_dim: 2,
        policy_params: 4,
    };

    fn transition(actor: u32, episode: u64, step: u32) -> Vec<u8> {
        let t = Transition {
            actor_id: actor,
            episode_id: EpisodeId::new(actor, 0, episode).0,
            step,
            code: 1,
            policy_version: 0,
            reward: 0.5,
            flags: TransitionFlags::default(),
            executed: 2,
            horizon: 2,
            state: vec![0.0; 3],
            next_state: vec![1.0; 3],
            actions: vec![0.1; 4],
        };
        let mut out = vec![0; Transition::wire_len(3, 2, 2)];
        t.encode_into(&mut out);
        out
    }

    fn slots() -> Slots {
        let mut slots = Slots::new(1, 4);
        slots
            .admit(&JoinRequest {
                protocol: PROTOCOL,
                host: "b".into(),
                actors: 2,
            })
            .unwrap();
        slots
    }

    const KEY: &str = "himaq/run1/transitions";

    #[test]
    fn admits_an_episode_in_order_and_refuses_strangers() {
        let (slots, mut admission) = (slots(), Admission::new("run1", SHAPE));
        for step in 0..3 {
            assert!(admission
                .admit(KEY, &transition(1, 0, step), &slots)
                .is_ok());
        }
        assert_eq!(
            admission.admit("himaq/run2/transitions", &transition(1, 1, 0), &slots),
            Err(Refusal::WrongRun)
        );
        assert_eq!(
            admission.admit(KEY, &transition(0, 0, 0), &slots),
            Err(Refusal::UnknownActor),
            "actor 0 is the learner host's own"
        );
        let mut corrupt = transition(2, 0, 0);
        corrupt[40] ^= 1;
        assert_eq!(
            admission.admit(KEY, &corrupt, &slots),
            Err(Refusal::Malformed)
        );
        assert_eq!(
            admission.admit(KEY, &transition(2, 0, 0)[..20], &slots),
            Err(Refusal::Malformed)
        );
    }

    #[test]
    fn a_gap_drops_the_rest_of_its_episode_only() {
        let (slots, mut admission) = (slots(), Admission::new("run1", SHAPE));
        assert!(admission.admit(KEY, &transition(1, 0, 0), &slots).is_ok());
        // Steps 1 and 2 were lost in flight.
        assert_eq!(
            admission.admit(KEY, &transition(1, 0, 3), &slots),
            Err(Refusal::AfterGap { lost: 2 })
        );
        assert_eq!(
            admission.admit(KEY, &transition(1, 0, 4), &slots),
            Err(Refusal::AfterGap { lost: 0 })
        );
        // A replayed step is never forwarded twice.
        assert!(admission.admit(KEY, &transition(1, 0, 1), &slots).is_err());
        // The next episode is whole again.
        assert!(admission.admit(KEY, &transition(1, 1, 0), &slots).is_ok());
        assert!(admission.admit(KEY, &transition(1, 1, 1), &slots).is_ok());
        // An episode whose start was lost is dropped to its end.
        assert_eq!(
            admission.admit(KEY, &transition(1, 2, 2), &slots),
            Err(Refusal::AfterGap { lost: 2 })
        );
        assert!(admission.admit(KEY, &transition(1, 2, 3), &slots).is_err());
        // Another actor's stream is its own.
        assert!(admission.admit(KEY, &transition(2, 0, 0), &slots).is_ok());
    }
}
