//! The sections a run configuration is made of, with the paper's defaults.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::validate::{in_range, open_interval, positive};
use super::ConfigError;
use crate::task::Task;

/// What is run, on which seed and device, and where its folder goes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    pub task: Task,
    /// The run seed; MAQ and HiMAQ report seeds 1, 10 and 100.
    pub seed: u64,
    /// The run folder; default `runs/<task>-<algo>-l<levels>-s<seed>-<time>/`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out: Option<PathBuf>,
    pub device: DeviceChoice,
    /// libtorch intra-op threads per process; 0: libtorch's default, except the
    /// learner of `himaq train`, which then takes the cores the actors leave (at
    /// least one).
    pub torch_threads: usize,
    /// The learner computes an update's independent networks (discrete SAC's
    /// actor, critic halves and target critics; IQL's policy beside its value and
    /// critics) on two threads at once: the same numbers, sooner when a core has
    /// time to spare.
    pub parallel_update: bool,
    /// The learner and codebook pretraining treat subnormal floats (below
    /// 1.2e-38) as zero, as `torch.set_flush_denormal(True)` does. Adam's second
    /// moments of dead units decay into them, and on Intel CPUs every operation
    /// on one takes a microcode assist: 5% subnormals made an Adam pass 11x
    /// slower there. Off: IEEE gradual underflow, libtorch's default.
    pub flush_denormals: bool,
    /// How fresh networks' linear layers are initialised (policy, critics, value,
    /// behaviour prior, the VQ-VAE's encoder and decoder).
    pub init: NetworkInit,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            task: Task::Door,
            seed: 1,
            out: None,
            device: DeviceChoice::Cpu,
            torch_threads: 0,
            parallel_update: true,
            flush_denormals: true,
            init: NetworkInit::Pytorch,
        }
    }
}

impl RunSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("run.torch_threads", self.torch_threads, 0, 1024)
    }
}

/// Initialisation of linear layers (biases are U(-1/sqrt(fan_in), 1/sqrt(fan_in))
/// under both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetworkInit {
    /// PyTorch's `nn.Linear` default, as MAQ's networks: weights
    /// U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    Pytorch,
    /// tch's default: Kaiming uniform for ReLU, weights
    /// U(-sqrt(6/fan_in), sqrt(6/fan_in)), 2.4x wider.
    Tch,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    Cpu,
    /// The first CUDA device; an error at start-up when there is none.
    Cuda,
    /// CUDA when available, else CPU.
    Auto,
}

/// Where demonstrations and models are found, and how demos are split and windowed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataSection {
    /// A demo file, or a folder holding files named by task. Else `HIMAQ_DEMOS`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub demos: Option<PathBuf>,
    /// The Adroit models folder. Else `HIMAQ_ASSETS`, else the set-up cache.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub assets: Option<PathBuf>,
    /// Fraction of trajectories in the train split (the rest is the test split).
    pub train_fraction: f64,
    /// The codebook's windows over the demos concatenated, so that some run
    /// across a demo's end, as MAQ's `VQVAE/dataset.py` builds them (off: windows
    /// stay inside one demo, the tail shorter than H dropped).
    pub cross_episode_windows: bool,
}

impl Default for DataSection {
    fn default() -> Self {
        Self {
            demos: None,
            assets: None,
            train_fraction: 0.9,
            cross_episode_windows: true,
        }
    }
}

impl DataSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        open_interval("data.train_fraction", self.train_fraction, 0.0, 1.0)
    }
}

/// The macro-action VQ-VAE and its training (HiMAQ paper; MAQ's code for the rest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CodebookSection {
    /// 2: HiMAQ (subaction codebook Z over action codebook A); 1: MAQ.
    pub levels: u8,
    /// H, primitive actions per macro action.
    pub horizon: usize,
    /// K, action prototypes (codebook A; MAQ's single codebook).
    pub k: usize,
    /// Subaction prototypes per action prototype: |Z| = alpha * K.
    pub alpha: usize,
    pub latent_dim: usize,
    pub hidden_dim: usize,
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// The learning rate is multiplied by 1/(n+1) after every this many epochs.
    pub lr_step_epochs: usize,
    /// Dead-code reinitialisation period in epochs.
    pub reinit_every_epochs: usize,
    /// A subaction prototype used fewer times than this in a period is resampled.
    pub reinit_min_uses_subaction: usize,
    /// An action prototype used fewer times than this in a period is resampled.
    pub reinit_min_uses_action: usize,
    /// Weight of the commitment terms (0.25).
    pub commitment_weight: f64,
    /// Weight of the codebook terms (1.0).
    pub codebook_weight: f64,
    pub decoder_input: DecoderInput,
    pub precision: Precision,
    /// Whose rules a single-level codebook (MAQ, `levels = 1`) follows: its
    /// initialisation and its dead-code reinitialisation. HiMAQ's two levels
    /// always follow the HiMAQ paper's.
    pub single_level_rules: SingleLevelRules,
}

/// The initialisation and reinitialisation of MAQ's one codebook.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SingleLevelRules {
    /// MAQ's code (`VQVAE/modules.py`, `VQVAE/vqvae_train.py`): codes drawn from
    /// U(-1/K, 1/K); every `reinit_every_epochs`, codes unused in the test
    /// split's usage (the first window of each test batch, as MAQ counts it)
    /// become copies of used ones, drawn by usage.
    Maq,
    /// The HiMAQ paper's level-1 rules applied to the one codebook: codes from a
    /// standard normal, under-used codes resampled from recent encoder outputs.
    Himaq,
}

impl Default for CodebookSection {
    fn default() -> Self {
        Self {
            levels: 2,
            horizon: 9,
            k: 16,
            alpha: 4,
            latent_dim: 256,
            hidden_dim: 256,
            epochs: 100,
            batch_size: 32,
            learning_rate: 3e-4,
            lr_step_epochs: 20,
            reinit_every_epochs: 5,
            reinit_min_uses_subaction: 3,
            reinit_min_uses_action: 1,
            commitment_weight: 0.25,
            codebook_weight: 1.0,
            decoder_input: DecoderInput::Action,
            precision: Precision::Float64,
            single_level_rules: SingleLevelRules::Maq,
        }
    }
}

impl CodebookSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("codebook.levels", self.levels, 1, 2)?;
        in_range("codebook.horizon", self.horizon, 1, 64)?;
        in_range("codebook.k", self.k, 1, 4096)?;
        in_range("codebook.alpha", self.alpha, 1, 64)?;
        in_range("codebook.latent_dim", self.latent_dim, 1, 8192)?;
        in_range("codebook.hidden_dim", self.hidden_dim, 1, 8192)?;
        in_range("codebook.epochs", self.epochs, 1, 100_000)?;
        in_range("codebook.batch_size", self.batch_size, 1, 1 << 20)?;
        positive("codebook.learning_rate", self.learning_rate)?;
        in_range("codebook.lr_step_epochs", self.lr_step_epochs, 1, 100_000)?;
        in_range(
            "codebook.reinit_every_epochs",
            self.reinit_every_epochs,
            1,
            100_000,
        )?;
        positive("codebook.commitment_weight", self.commitment_weight)?;
        positive("codebook.codebook_weight", self.codebook_weight)?;
        if self.levels == 1 && self.decoder_input != DecoderInput::Action {
            return Err(ConfigError::Invalid {
                key: "codebook.decoder_input".into(),
                message: "a single-level codebook (MAQ) has only `action` prototypes to decode"
                    .into(),
            });
        }
        Ok(())
    }

    /// Number of codes the policy chooses from: alpha*K for HiMAQ, K for MAQ.
    pub fn policy_codes(&self) -> usize {
        if self.levels == 2 {
            self.alpha * self.k
        } else {
            self.k
        }
    }
}

/// What the decoder reads besides the state (the paper's ablation; `action` is best).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecoderInput {
    /// q^A, the action prototype.
    Action,
    /// q^Z, the subaction prototype.
    Subaction,
    /// Both, concatenated.
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    Float32,
    /// MAQ trains its VQ-VAE in float64.
    Float64,
}

/// The online RL stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSection {
    /// The preset the other keys start from (see [`super::Protocol`]).
    pub protocol: super::Protocol,
    pub algo: Algorithm,
    /// What the policy chooses: codes decoded into macro actions (MAQ, HiMAQ) or
    /// one primitive action per decision (the paper's RLPD, SAC and IQL rows).
    pub actions: ActionSpace,
    /// Budget in macro decisions (MAQ counts these: 1e6).
    pub macro_decisions: u64,
    /// A pretraining run folder; when absent the codebooks are pretrained first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pretrained: Option<PathBuf>,
    /// Discount per macro decision.
    pub gamma: f64,
    /// Wall-clock minutes between checkpoints (also written on stop).
    pub checkpoint_every_minutes: f64,
    /// Macro decisions between checkpoints, whichever of the two comes first:
    /// bounds the work a crash loses (a restarted learner goes on from the last).
    pub checkpoint_every_decisions: u64,
    /// Macro decisions between evaluation rounds (MAQ: 10,000).
    pub eval_every_decisions: u64,
    /// Deterministic episodes per evaluation round (MAQ: 10).
    pub eval_episodes: usize,
    /// What makes a round's policy the best checkpoint.
    pub select_by: Selection,
    /// The start states of evaluation rounds.
    pub eval_seeds: EvalSeeds,
    /// What a time-limit end is to the critics.
    pub time_limit: TimeLimitEnd,
    /// Uniformly random codes before the policy acts (RLPD's warm-up: 8,000).
    pub warmup_decisions: u64,
    /// Online replay capacity of RLPD and SAC in macro transitions (MAQ's RLPD:
    /// 10,000); IQL's is `iql.replay_capacity`.
    pub replay_capacity: usize,
    /// Hidden width of the policy (and critic) MLPs.
    pub hidden_dim: usize,
    /// The codes the policy chooses among: the alpha*K subaction codes (HiMAQ's
    /// coarse-to-fine path) or, the paper's ablation, the K action codes.
    pub policy_over: PolicyOver,
}

/// The rule that picks the best round (ties go to the earlier round).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// The highest mean return (MAQ's `human_similarity/utils.py`).
    Return,
    /// The highest success by D4RL's rule, then return.
    SuccessD4rl,
    /// The highest success at the final step, then return.
    SuccessFinal,
}

/// Which episodes an evaluation round plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalSeeds {
    /// New start states every round, as MAQ's unseeded evaluation env gives.
    Fresh,
    /// The same start states every round.
    Fixed,
}

/// What a transition that ends at the time limit (200 steps; pen 100) stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeLimitEnd {
    /// A terminal: no bootstrap past it (gym's `done`, as MAQ stores it).
    Terminal,
    /// Not a terminal: targets bootstrap through it.
    Bootstrap,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyOver {
    /// z_j, then its nearest a_i: the paper's method.
    Subaction,
    /// a_i directly (the ablation; for MAQ the two are the same).
    Action,
}

impl Default for TrainSection {
    fn default() -> Self {
        Self {
            protocol: super::Protocol::Paper,
            algo: Algorithm::Rlpd,
            actions: ActionSpace::Codes,
            macro_decisions: 1_000_000,
            pretrained: None,
            gamma: 0.99,
            checkpoint_every_minutes: 10.0,
            checkpoint_every_decisions: 50_000,
            eval_every_decisions: 10_000,
            eval_episodes: 10,
            select_by: Selection::Return,
            eval_seeds: EvalSeeds::Fresh,
            time_limit: TimeLimitEnd::Terminal,
            warmup_decisions: 8_000,
            replay_capacity: 10_000,
            hidden_dim: 256,
            policy_over: PolicyOver::Subaction,
        }
    }
}

impl TrainSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range(
            "train.macro_decisions",
            self.macro_decisions,
            1,
            1_000_000_000,
        )?;
        open_interval("train.gamma", self.gamma, 0.0, 1.0)?;
        positive(
            "train.checkpoint_every_minutes",
            self.checkpoint_every_minutes,
        )?;
        in_range(
            "train.checkpoint_every_decisions",
            self.checkpoint_every_decisions,
            1,
            u64::MAX,
        )?;
        in_range(
            "train.eval_every_decisions",
            self.eval_every_decisions,
            1,
            u64::MAX,
        )?;
        in_range("train.eval_episodes", self.eval_episodes, 0, 100_000)?;
        in_range(
            "train.replay_capacity",
            self.replay_capacity,
            1,
            100_000_000,
        )?;
        in_range("train.hidden_dim", self.hidden_dim, 1, 8192)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Discrete SAC with symmetric sampling of online and human data (MAQ's "RLPD").
    Rlpd,
    /// Discrete SAC on online data only.
    Sac,
    /// Implicit Q-learning: offline on human data, then online fine-tuning.
    Iql,
    /// Behaviour cloning on the train split's primitive actions: no codebook,
    /// no actors, trained within `himaq train` itself.
    Bc,
}

/// What an agent's decisions are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSpace {
    /// A code of the pretrained codebooks, decoded into H primitive actions.
    #[default]
    Codes,
    /// One primitive action (one env step) from a Gaussian policy; no
    /// codebook. Sections `[primitive_rlpd]`, `[primitive_sac]` and
    /// `[primitive_iql]` hold each algorithm's settings.
    Primitive,
}

impl ActionSpace {
    pub fn name(self) -> &'static str {
        match self {
            ActionSpace::Codes => "codes",
            ActionSpace::Primitive => "primitive",
        }
    }
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Rlpd => "rlpd",
            Algorithm::Sac => "sac",
            Algorithm::Iql => "iql",
            Algorithm::Bc => "bc",
        }
    }
}

/// The actor processes and their supervision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeSection {
    /// Actor processes; 0 means one per core.
    pub actors: usize,
    /// Pin actor i to core i mod cores.
    pub pin_cores: bool,
    pub heartbeat_ms: u64,
    /// An actor silent for this long is restarted.
    pub heartbeat_timeout_ms: u64,
    /// Weights are broadcast after every this many updates. MAQ's actors act
    /// with the policy of the last `update()` call, at most 8 gradient steps old
    /// (`RLPD_MAQ/RLPDMAQ.py`); 8 keeps the actors' policy as fresh.
    pub publish_weights_every: u64,
    /// A crashed learner (killed by a signal, or a panic) is restarted from its
    /// last checkpoint at most this many times in any hour; 0: never.
    pub learner_restarts_per_hour: u32,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        Self {
            actors: 0,
            pin_cores: false,
            heartbeat_ms: 200,
            heartbeat_timeout_ms: 5_000,
            publish_weights_every: 8,
            learner_restarts_per_hour: 3,
        }
    }
}

impl RuntimeSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("runtime.actors", self.actors, 0, 256)?;
        in_range("runtime.heartbeat_ms", self.heartbeat_ms, 10, 60_000)?;
        in_range(
            "runtime.heartbeat_timeout_ms",
            self.heartbeat_timeout_ms,
            2 * self.heartbeat_ms,
            600_000,
        )?;
        in_range(
            "runtime.publish_weights_every",
            self.publish_weights_every,
            1,
            1_000_000,
        )?;
        in_range(
            "runtime.learner_restarts_per_hour",
            self.learner_restarts_per_hour,
            0,
            60,
        )
    }
}

/// Actors on other hosts (`himaq train --listen`, `himaq actors --connect`): a
/// bridge process on each host carries the run's services over Zenoh, so actor
/// and learner keep speaking iceoryx2 on their own host (docs/remote-actors.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterSection {
    /// The Zenoh endpoint the learner host listens on for actor hosts:
    /// `tcp/0.0.0.0:7447`, or `tls/0.0.0.0:7447` (encrypted, with the `tls_*`
    /// files); none: this host only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    /// Actor slots offered to other hosts, over all of them. Their ids follow
    /// the local actors'; a host that comes back gets its own slots again.
    pub remote_actors: usize,
    /// A file of `user:password` lines: a peer is accepted only with one of them
    /// (Zenoh's user-password authentication, a challenge: the password never
    /// crosses the wire). Readable by its owner only. Never on the command line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub secret_file: Option<PathBuf>,
    /// Accept peers without credentials: for a network where every host is
    /// trusted. Off, a listening learner without `secret_file` refuses to start.
    pub allow_unauthenticated: bool,
    /// A remote actor host silent this long is reported gone; the run trains on.
    pub host_timeout_ms: u64,
    /// With a `tls/` endpoint: this host's certificate (PEM), naming the
    /// address the actor hosts connect to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_certificate: Option<PathBuf>,
    /// Its private key (PEM, readable by its owner only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_private_key: Option<PathBuf>,
    /// A CA (PEM): given, TLS is mutual, and only actor hosts presenting a
    /// certificate it signed are accepted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_ca: Option<PathBuf>,
}

impl Default for ClusterSection {
    fn default() -> Self {
        Self {
            listen: None,
            remote_actors: 8,
            secret_file: None,
            allow_unauthenticated: false,
            host_timeout_ms: 10_000,
            tls_certificate: None,
            tls_private_key: None,
            tls_ca: None,
        }
    }
}

impl ClusterSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("cluster.remote_actors", self.remote_actors, 1, 1024)?;
        in_range(
            "cluster.host_timeout_ms",
            self.host_timeout_ms,
            100,
            600_000,
        )?;
        let Some(listen) = &self.listen else {
            return Ok(());
        };
        let tls = listen.starts_with("tls/");
        if !tls && !listen.starts_with("tcp/") {
            return Err(ConfigError::Invalid {
                key: "cluster.listen".into(),
                message: format!("`{listen}` is not a Zenoh endpoint such as tcp/0.0.0.0:7447 or tls/0.0.0.0:7447"),
            });
        }
        let has_tls_files = self.tls_certificate.is_some()
            || self.tls_private_key.is_some()
            || self.tls_ca.is_some();
        if tls && (self.tls_certificate.is_none() || self.tls_private_key.is_none()) {
            return Err(ConfigError::Invalid {
                key: "cluster.tls_certificate".into(),
                message: format!("listening on `{listen}` needs cluster.tls_certificate and cluster.tls_private_key"),
            });
        }
        if !tls && has_tls_files {
            return Err(ConfigError::Invalid {
                key: "cluster.listen".into(),
                message: format!("cluster.tls_* files are set but `{listen}` is not encrypted: use tls/ in its place"),
            });
        }
        if self.secret_file.is_none() && self.tls_ca.is_none() && !self.allow_unauthenticated {
            return Err(ConfigError::Invalid {
                key: "cluster.secret_file".into(),
                message: "a listening learner needs credentials for its peers (a file of user:password lines, or a CA for mutual TLS), or cluster.allow_unauthenticated = true on a trusted network".into(),
            });
        }
        Ok(())
    }
}

/// Logs and metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogSection {
    /// A tracing filter (`info`, `himaq_learner=debug,info`); `RUST_LOG` wins.
    pub filter: String,
    pub format: LogFormat,
    /// Seconds between metrics lines and progress updates.
    pub interval_s: f64,
}

impl Default for LogSection {
    fn default() -> Self {
        Self {
            filter: "info".into(),
            format: LogFormat::Human,
            interval_s: 10.0,
        }
    }
}

impl LogSection {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        tracing_subscriber::EnvFilter::try_new(&self.filter).map_err(|err| {
            ConfigError::Invalid {
                key: "log.filter".into(),
                message: format!("not a tracing filter: {err}"),
            }
        })?;
        positive("log.interval_s", self.interval_s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    Human,
    /// One JSON object per line.
    Json,
}
