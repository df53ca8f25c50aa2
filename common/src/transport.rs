//! The run's iceoryx2 services: one node per process, services named per run
//! (`himaq/<run id>/<service>`) so that two runs on one machine never meet.
//!
//! - transitions, actors -> learner: lossless (safe overflow off); a full learner
//!   buffer makes the actor's `send` wait (backpressure) instead of dropping data;
//! - weights, learner -> actors: latest wins (safe overflow on, history 1, so an
//!   actor that starts late still gets the current policy);
//! - control, launcher/learner -> actors; health (heartbeats), actors -> launcher;
//!   episodes (summaries), actors -> learner.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;

use crate::codebook::{pretrained_run, CodebookMeta, PretrainedError};
use crate::config::TrainConfig;
use crate::messages::{Control, DecodeError, EpisodeSummary, Heartbeat, Transition, Weights};
use crate::policy::{PolicyHead, PolicyNet};

pub type IpcNode = Node<ipc::Service>;

/// Transition slots the learner's subscriber buffers before actors wait.
pub const TRANSITION_BUFFER: usize = 128;
/// An actor gives up on a learner that has taken nothing for this long.
pub const BACKPRESSURE_TIMEOUT: Duration = Duration::from_secs(30);

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("iceoryx2 {what}: {message}")]
    Iceoryx { what: &'static str, message: String },
    #[error("a received message was invalid: {0}")]
    Decode(#[from] DecodeError),
}

fn ipc_err(what: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> TransportError {
    move |e| TransportError::Iceoryx {
        what,
        message: format!("{e:?}"),
    }
}

/// Names the iceoryx2 file prefix of every process started with it: processes
/// with different prefixes share no service, as on two hosts (the remote-actor
/// tests run two "hosts" on one machine so).
pub const IPC_PREFIX_ENV: &str = "HIMAQ_IPC_PREFIX";

/// The process's node. Signal handling stays with the process (the launcher and
/// the binaries install their own), and dead nodes of crashed runs are cleaned.
pub fn node(name: &str) -> Result<IpcNode, TransportError> {
    node_with_prefix(name, std::env::var(IPC_PREFIX_ENV).ok().as_deref())
}

/// [`node`] under iceoryx2 file prefix `prefix` (none: iceoryx2's own), whatever
/// [`IPC_PREFIX_ENV`] says: one process standing on two "hosts" (a benchmark).
pub fn node_with_prefix(name: &str, prefix: Option<&str>) -> Result<IpcNode, TransportError> {
    set_log_level_from_env_or(LogLevel::Error);
    let node_name = NodeName::new(name).map_err(|e| ipc_err("node name")(&e))?;
    let mut config = Config::global_config().clone();
    if let Some(prefix) = prefix {
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|e| ipc_err(IPC_PREFIX_ENV)(&e))?;
    }
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ipc_err("node")(&e))?;
    node.try_cleanup_dead_nodes();
    Ok(node)
}

fn service_name(run_id: &str, service: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(&format!("himaq/{run_id}/{service}")).map_err(|e| ipc_err("service name")(&e))
}

/// Sizes fixed for the whole run: every process opens the services with them.
#[derive(Debug, Clone, Copy)]
pub struct RunShape {
    pub actors: usize,
    pub obs_dim: usize,
    pub horizon: usize,
    pub act_dim: usize,
    pub policy_params: usize,
}

impl RunShape {
    /// The shape of `cfg`'s run: its task's dimensions, the horizon and code count
    /// of the codebooks it was pretrained with (a horizon of 1 and a Gaussian
    /// head for agents over primitive actions), and its policy's size. Every
    /// process of a run computes it the same way from the run's config.toml.
    pub fn for_run(cfg: &TrainConfig) -> Result<Self, PretrainedError> {
        let task = cfg.run.task;
        let hidden = cfg.train.hidden_dim;
        let (horizon, head) = if cfg.acts_with_primitive_actions() {
            // One env step per decision, no codebook.
            (1, PolicyHead::primitive(cfg.train.algo, task.act_dim()))
        } else {
            let meta = CodebookMeta::read(&pretrained_run(cfg)?.join("checkpoints"))?;
            let mut codebook = meta.shape();
            codebook.policy_over = cfg.train.policy_over;
            (codebook.horizon, PolicyHead::Codes(codebook.policy_codes()))
        };
        let policy_params =
            PolicyNet::with_head(task.obs_dim(), head, hidden, tch::Device::Cpu).param_count();
        Ok(Self {
            actors: cfg.runtime.actors,
            obs_dim: task.obs_dim(),
            horizon,
            act_dim: task.act_dim(),
            policy_params,
        })
    }

    /// Ports per service: every actor, its restarted successor while the dead one
    /// awaits cleanup, and the launcher and learner.
    fn ports(&self) -> usize {
        2 * self.actors + 4
    }
}

type BytesService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn transitions_service(
    node: &IpcNode,
    run_id: &str,
    shape: &RunShape,
) -> Result<BytesService, TransportError> {
    node.service_builder(&service_name(run_id, "transitions")?)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(TRANSITION_BUFFER)
        .history_size(0)
        .max_publishers(shape.ports())
        .max_subscribers(2)
        .max_nodes(shape.ports() + 2)
        .open_or_create()
        .map_err(|e| ipc_err("transitions service")(&e))
}

fn weights_service(
    node: &IpcNode,
    run_id: &str,
    shape: &RunShape,
) -> Result<BytesService, TransportError> {
    node.service_builder(&service_name(run_id, "weights")?)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(1)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(shape.ports())
        .max_nodes(shape.ports() + 2)
        .open_or_create()
        .map_err(|e| ipc_err("weights service")(&e))
}

fn fixed_service<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &IpcNode,
    run_id: &str,
    name: &str,
    shape: &RunShape,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    TransportError,
> {
    node.service_builder(&service_name(run_id, name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(256)
        .history_size(0)
        .max_publishers(shape.ports())
        .max_subscribers(shape.ports())
        .max_nodes(shape.ports() + 2)
        .open_or_create()
        .map_err(|e| ipc_err("service")(&e))
}

/// An actor's transition publisher.
pub struct TransitionSender {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    len: usize,
    abort: Arc<AtomicBool>,
}

impl TransitionSender {
    /// `abort` (the actor's stop flag) ends any wait for the learner.
    pub fn new(
        node: &IpcNode,
        run_id: &str,
        shape: &RunShape,
        abort: Arc<AtomicBool>,
    ) -> Result<Self, TransportError> {
        let len = Transition::wire_len(shape.obs_dim, shape.horizon, shape.act_dim);
        let handler_abort = abort.clone();
        let publisher = transitions_service(node, run_id, shape)?
            .publisher_builder()
            .initial_max_slice_len(len)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                // Wait for the learner, politely; a learner silent for too long is
                // treated as gone (send then fails and the actor exits).
                if info.elapsed_time > BACKPRESSURE_TIMEOUT || handler_abort.load(Ordering::Relaxed)
                {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    std::thread::sleep(Duration::from_micros(50));
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| ipc_err("transition publisher")(&e))?;
        Ok(Self {
            publisher,
            len,
            abort,
        })
    }

    /// Sends one transition, encoded straight into shared memory. Waits while the
    /// learner's buffer is full, and while no learner is connected yet (a sample
    /// sent to no subscriber would be lost): a transition is either delivered or
    /// this fails after [`BACKPRESSURE_TIMEOUT`].
    pub fn send(&self, transition: &Transition) -> Result<(), TransportError> {
        self.send_with(|out| transition.encode_into(out))
    }

    /// Sends a transition already encoded (a bridge forwarding one it checked
    /// with [`Transition::decode`]), as [`Self::send`] does.
    pub fn send_encoded(&self, encoded: &[u8]) -> Result<(), TransportError> {
        if encoded.len() != self.len {
            return Err(TransportError::Decode(DecodeError::Length {
                expected: self.len,
                found: encoded.len(),
            }));
        }
        self.send_with(|out| out.copy_from_slice(encoded))
    }

    fn send_with(&self, encode: impl Fn(&mut [u8])) -> Result<(), TransportError> {
        let started = std::time::Instant::now();
        loop {
            let mut sample = self
                .publisher
                .loan_slice(self.len)
                .map_err(|e| ipc_err("loan")(&e))?;
            encode(sample.payload_mut());
            let delivered = sample.send().map_err(|e| ipc_err("send transition")(&e))?;
            if delivered > 0 {
                return Ok(());
            }
            if started.elapsed() > BACKPRESSURE_TIMEOUT || self.abort.load(Ordering::Relaxed) {
                return Err(TransportError::Iceoryx {
                    what: "send transition",
                    message: format!(
                        "not delivered: no learner connected, or stopping ({:?})",
                        started.elapsed()
                    ),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
            self.publisher
                .update_connections()
                .map_err(|e| ipc_err("update connections")(&e))?;
        }
    }
}

/// The learner's transition subscriber.
pub struct TransitionReceiver {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
}

impl TransitionReceiver {
    pub fn new(node: &IpcNode, run_id: &str, shape: &RunShape) -> Result<Self, TransportError> {
        let subscriber = transitions_service(node, run_id, shape)?
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(|e| ipc_err("transition subscriber")(&e))?;
        Ok(Self { subscriber })
    }

    /// The next transition, if one is waiting (decoded and checked).
    pub fn try_recv(&self) -> Result<Option<Result<Transition, DecodeError>>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| ipc_err("receive transition")(&e))?;
        Ok(sample.map(|s| Transition::decode(s.payload())))
    }

    /// The next transition's bytes as they came, if one is waiting, handed to
    /// `take` (a bridge forwards them unparsed; the far side checks them).
    pub fn try_recv_encoded<R>(
        &self,
        take: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| ipc_err("receive transition")(&e))?;
        Ok(sample.map(|s| take(s.payload())))
    }
}

/// The learner's weight publisher.
pub struct WeightsSender {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    params: usize,
}

impl WeightsSender {
    pub fn new(node: &IpcNode, run_id: &str, shape: &RunShape) -> Result<Self, TransportError> {
        let publisher = weights_service(node, run_id, shape)?
            .publisher_builder()
            .initial_max_slice_len(Weights::wire_len(shape.policy_params))
            .create()
            .map_err(|e| ipc_err("weights publisher")(&e))?;
        Ok(Self {
            publisher,
            params: shape.policy_params,
        })
    }

    pub fn send(&self, version: u64, params: &[f32]) -> Result<(), TransportError> {
        assert_eq!(params.len(), self.params, "policy size fixed for the run");
        self.send_with(|out| Weights::encode_into(version, params, out))
    }

    /// Sends a weights message as another host's bridge received it: of the
    /// run's size, else refused; its checksum is checked by each actor that
    /// takes it (a corrupt one is dropped and counted there).
    pub fn send_encoded(&self, encoded: &[u8]) -> Result<(), TransportError> {
        let len = Weights::wire_len(self.params);
        if encoded.len() != len {
            return Err(TransportError::Decode(DecodeError::Length {
                expected: len,
                found: encoded.len(),
            }));
        }
        self.send_with(|out| out.copy_from_slice(encoded))
    }

    fn send_with(&self, encode: impl FnOnce(&mut [u8])) -> Result<(), TransportError> {
        let mut sample = self
            .publisher
            .loan_slice(Weights::wire_len(self.params))
            .map_err(|e| ipc_err("loan")(&e))?;
        encode(sample.payload_mut());
        sample.send().map_err(|e| ipc_err("send weights")(&e))?;
        Ok(())
    }

    /// Connects the subscribers that arrived since the last send and hands them
    /// the history, i.e. the current policy. iceoryx2 delivers history only when
    /// the publisher looks for new subscribers, which it otherwise does only on
    /// its next send; an IQL actor that starts after the learner's first publish
    /// (a resumed run on a loaded machine) would wait for weights that the
    /// learner only sends after transitions that the actor never makes.
    pub fn connect_new_subscribers(&self) -> Result<(), TransportError> {
        self.publisher
            .update_connections()
            .map_err(|e| ipc_err("update weight subscribers")(&e))
    }
}

/// An actor's weight subscriber: keeps only the newest.
pub struct WeightsReceiver {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    last_version: u64,
    /// Weights messages dropped as corrupt.
    pub corrupt: u64,
}

impl WeightsReceiver {
    pub fn new(node: &IpcNode, run_id: &str, shape: &RunShape) -> Result<Self, TransportError> {
        let subscriber = weights_service(node, run_id, shape)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| ipc_err("weights subscriber")(&e))?;
        Ok(Self {
            subscriber,
            last_version: 0,
            corrupt: 0,
        })
    }

    /// The newest weights message as it came, if one newer than the last taken
    /// arrived (never blocks; not decoded: a bridge forwards it, the far
    /// side's actors check it).
    pub fn try_latest_encoded(&mut self) -> Result<Option<Vec<u8>>, TransportError> {
        let mut newest: Option<Vec<u8>> = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| ipc_err("receive weights")(&e))?
        {
            if let Some(v) =
                Weights::peek_version(sample.payload()).filter(|&v| v > self.last_version)
            {
                self.last_version = v;
                newest = Some(sample.payload().to_vec());
            }
        }
        Ok(newest)
    }

    /// Newer weights than the last taken, if any arrived (never blocks).
    pub fn try_latest(&mut self) -> Result<Option<Weights>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| ipc_err("receive weights")(&e))?
        {
            if Weights::peek_version(sample.payload()).is_some_and(|v| v > self.last_version) {
                // A corrupt message is dropped: the actor acts on with the
                // policy it has until the next broadcast.
                match Weights::decode(sample.payload()) {
                    Ok(weights) => newest = Some(weights),
                    Err(err) => {
                        self.corrupt += 1;
                        tracing::warn!("dropping a corrupt weights message: {err}");
                    }
                }
            }
        }
        if let Some(w) = &newest {
            self.last_version = w.version;
        }
        Ok(newest)
    }
}

macro_rules! fixed_ports {
    ($sender:ident, $receiver:ident, $ty:ty, $service:literal) => {
        pub struct $sender {
            publisher: iceoryx2::port::publisher::Publisher<ipc::Service, $ty, ()>,
        }

        impl $sender {
            pub fn new(
                node: &IpcNode,
                run_id: &str,
                shape: &RunShape,
            ) -> Result<Self, TransportError> {
                let publisher = fixed_service::<$ty>(node, run_id, $service, shape)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| ipc_err(concat!($service, " publisher"))(&e))?;
                Ok(Self { publisher })
            }

            pub fn send(&self, message: $ty) -> Result<(), TransportError> {
                self.publisher
                    .send_copy(message)
                    .map_err(|e| ipc_err(concat!("send ", $service))(&e))?;
                Ok(())
            }

            /// Sends from a fresh publisher: waits `settle` for the subscribers
            /// to connect first (a new publisher's samples reach only connected
            /// subscribers). Returns how many received it.
            pub fn send_when_connected(
                &self,
                message: $ty,
                settle: Duration,
            ) -> Result<usize, TransportError> {
                let started = std::time::Instant::now();
                while started.elapsed() < settle {
                    self.publisher
                        .update_connections()
                        .map_err(|e| ipc_err("update connections")(&e))?;
                    std::thread::sleep(Duration::from_millis(20));
                }
                self.publisher
                    .send_copy(message)
                    .map_err(|e| ipc_err(concat!("send ", $service))(&e))
            }
        }

        pub struct $receiver {
            subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, $ty, ()>,
        }

        impl $receiver {
            pub fn new(
                node: &IpcNode,
                run_id: &str,
                shape: &RunShape,
            ) -> Result<Self, TransportError> {
                let subscriber = fixed_service::<$ty>(node, run_id, $service, shape)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| ipc_err(concat!($service, " subscriber"))(&e))?;
                Ok(Self { subscriber })
            }

            pub fn try_recv(&self) -> Result<Option<$ty>, TransportError> {
                let sample = self
                    .subscriber
                    .receive()
                    .map_err(|e| ipc_err(concat!("receive ", $service))(&e))?;
                Ok(sample.map(|s| *s.payload()))
            }
        }
    };
}

fixed_ports!(ControlSender, ControlReceiver, Control, "control");
fixed_ports!(HeartbeatSender, HeartbeatReceiver, Heartbeat, "health");
fixed_ports!(EpisodeSender, EpisodeReceiver, EpisodeSummary, "episodes");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_weight_subscriber_gets_the_current_policy() {
        let node = node("weights-test").unwrap();
        let run_id = format!("test{}", std::process::id());
        let shape = RunShape {
            actors: 1,
            obs_dim: 3,
            horizon: 2,
            act_dim: 2,
            policy_params: 4,
        };
        let sender = WeightsSender::new(&node, &run_id, &shape).unwrap();
        sender.send(7, &[1.0, 2.0, 3.0, 4.0]).unwrap();
        // Subscribes after the only send, as an actor that starts late does.
        let mut late = WeightsReceiver::new(&node, &run_id, &shape).unwrap();
        sender.connect_new_subscribers().unwrap();
        let weights = late.try_latest().unwrap().expect("the history reached it");
        assert_eq!(weights.version, 7);
        assert_eq!(weights.params, [1.0, 2.0, 3.0, 4.0]);
    }
}
