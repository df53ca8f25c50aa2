//! Hyperparameters of the RL algorithms, one struct each, defaults from the paper
//! and the MAQ authors' code (`rlglab/maq`); the reference-RLPD options
//! (ikostrikov/rlpd) are there but off by default.

use serde::{Deserialize, Serialize};

use super::validate::{in_range, open_interval, positive};
use super::{ConfigError, TimeLimitEnd};

/// Discrete SAC over subaction codes (section `[sac]`), used by both `rlpd` and
/// `sac`. The defaults are MAQ's; the reference-RLPD options (critic ensemble with
/// LayerNorm, random-subset targets, UTD ratio, learned temperature) are off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiscreteSacConfig {
    /// Transitions per gradient step (for RLPD, online + human).
    pub batch_size: usize,
    pub critic_learning_rate: f64,
    pub actor_learning_rate: f64,
    /// Polyak rate of the target critics.
    pub tau: f64,
    /// Target critics move every this many updates (MAQ: 2).
    pub target_update_every: u64,
    /// Entropy coefficient (fixed unless `learn_temperature`).
    pub temperature: f64,
    /// Tune the temperature towards `target_entropy_ratio * ln(codes)`.
    pub learn_temperature: bool,
    pub target_entropy_ratio: f64,
    pub temperature_learning_rate: f64,
    /// Critics in the ensemble (MAQ: 2; reference RLPD: 10).
    pub critics: usize,
    /// Critics drawn at random for each target's minimum (reference RLPD: 2 of 10).
    pub target_subset: usize,
    /// LayerNorm after each hidden layer of the critics (reference RLPD).
    pub critic_layer_norm: bool,
    /// Gradient steps per macro decision received (the UTD ratio). MAQ's code
    /// runs 8 steps every 8th round of its 8 envs: 8 per 64 decisions, 0.125;
    /// reference RLPD: 20.
    pub updates_per_decision: f64,
}

impl Default for DiscreteSacConfig {
    fn default() -> Self {
        Self {
            batch_size: 128,
            critic_learning_rate: 1e-3,
            actor_learning_rate: 3e-4,
            tau: 0.005,
            target_update_every: 2,
            temperature: 0.2,
            learn_temperature: false,
            target_entropy_ratio: 0.98,
            temperature_learning_rate: 3e-4,
            critics: 2,
            target_subset: 2,
            critic_layer_norm: false,
            updates_per_decision: 0.125,
        }
    }
}

impl DiscreteSacConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("sac.batch_size", self.batch_size, 2, 1 << 16)?;
        positive("sac.critic_learning_rate", self.critic_learning_rate)?;
        positive("sac.actor_learning_rate", self.actor_learning_rate)?;
        open_interval("sac.tau", self.tau, 0.0, 1.0 + 1e-12)?;
        in_range(
            "sac.target_update_every",
            self.target_update_every,
            1,
            1 << 20,
        )?;
        in_range("sac.temperature", self.temperature, 0.0, 1e6)?;
        open_interval(
            "sac.target_entropy_ratio",
            self.target_entropy_ratio,
            0.0,
            1.0 + 1e-12,
        )?;
        positive(
            "sac.temperature_learning_rate",
            self.temperature_learning_rate,
        )?;
        in_range("sac.critics", self.critics, 1, 64)?;
        in_range("sac.target_subset", self.target_subset, 1, self.critics)?;
        in_range(
            "sac.updates_per_decision",
            self.updates_per_decision,
            0.01,
            100.0,
        )
    }
}

/// SAC over primitive actions with a tanh-Gaussian actor and a learned
/// temperature (sections `[primitive_rlpd]` and `[primitive_sac]`, one struct
/// with each one's defaults). RLPD's are reference RLPD's as MAQ's authors ran it
/// for the paper's RLPD rows (`ikostrikov/rlpd` `configs/rlpd_config.py` and
/// `SACLearner.create`, flags from `rlglab/maq` `rlpd/MAQ_version_README.md`:
/// `--utd_ratio=20 --start_training 10000`); SAC's are stable-baselines3's SAC
/// defaults, which MAQ's `SAC/sac_train.py` trains with.
///
/// Every key is always present: `config::resolve` fills a section from its own
/// defaults before reading it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContinuousSacConfig {
    /// Transitions per critic step (for RLPD, online + human).
    pub batch_size: usize,
    pub actor_learning_rate: f64,
    pub critic_learning_rate: f64,
    pub temperature_learning_rate: f64,
    /// Polyak rate of the target critics, applied after every critic step.
    pub tau: f64,
    /// The temperature before it is learned.
    pub initial_temperature: f64,
    /// Target entropy per action dimension (reference RLPD: -1/2; SB3: -1).
    pub target_entropy_per_dim: f64,
    /// Critics in the ensemble (reference RLPD: 10 with LayerNorm; SAC: 2).
    pub critics: usize,
    /// Critics drawn at random for each target's minimum (RLPD: 2 of 10).
    pub target_subset: usize,
    pub critic_layer_norm: bool,
    /// Subtract alpha log pi(a'|s') in the target (reference RLPD's `backup_entropy`).
    pub backup_entropy: bool,
    /// Critic steps per env step (the UTD ratio; reference RLPD: 20, SB3: 1).
    /// The actor and temperature step once per whole env step's worth.
    pub updates_per_step: f64,
    /// Uniformly random actions before the policy acts (reference RLPD's
    /// `start_training`: 10,000; SB3's `learning_starts`: 100).
    pub random_steps: u64,
    /// Online replay capacity in env steps (both: 1e6).
    pub replay_capacity: usize,
    /// What a time-limit end is to the critics (both bootstrap from it).
    pub time_limit: TimeLimitEnd,
}

impl ContinuousSacConfig {
    /// Reference RLPD, as the paper's RLPD rows ran it.
    pub fn rlpd() -> Self {
        Self {
            batch_size: 256,
            actor_learning_rate: 3e-4,
            critic_learning_rate: 3e-4,
            temperature_learning_rate: 3e-4,
            tau: 0.005,
            initial_temperature: 1.0,
            target_entropy_per_dim: -0.5,
            critics: 10,
            target_subset: 2,
            critic_layer_norm: true,
            backup_entropy: true,
            updates_per_step: 20.0,
            random_steps: 10_000,
            replay_capacity: 1_000_000,
            time_limit: TimeLimitEnd::Bootstrap,
        }
    }

    /// Stable-baselines3's SAC, as the paper's SAC row ran it.
    pub fn sac() -> Self {
        Self {
            target_entropy_per_dim: -1.0,
            critics: 2,
            target_subset: 2,
            critic_layer_norm: false,
            updates_per_step: 1.0,
            random_steps: 100,
            ..Self::rlpd()
        }
    }

    pub(super) fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let key = |name: &str| format!("{section}.{name}");
        in_range(&key("batch_size"), self.batch_size, 2, 1 << 16)?;
        positive(&key("actor_learning_rate"), self.actor_learning_rate)?;
        positive(&key("critic_learning_rate"), self.critic_learning_rate)?;
        positive(
            &key("temperature_learning_rate"),
            self.temperature_learning_rate,
        )?;
        open_interval(&key("tau"), self.tau, 0.0, 1.0 + 1e-12)?;
        in_range(
            &key("initial_temperature"),
            self.initial_temperature,
            1e-8,
            1e6,
        )?;
        in_range(
            &key("target_entropy_per_dim"),
            self.target_entropy_per_dim,
            -100.0,
            100.0,
        )?;
        in_range(&key("critics"), self.critics, 1, 64)?;
        in_range(&key("target_subset"), self.target_subset, 1, self.critics)?;
        in_range(&key("updates_per_step"), self.updates_per_step, 0.01, 100.0)?;
        in_range(&key("random_steps"), self.random_steps, 0, 1 << 40)?;
        in_range(
            &key("replay_capacity"),
            self.replay_capacity,
            1,
            100_000_000,
        )
    }
}

/// Implicit Q-learning over primitive actions (section `[primitive_iql]`): the
/// paper's IQL row. The defaults are those of MAQ's own IQL baseline,
/// `rlglab/maq` `IQL/iql.py` (`TrainConfig` and `ImplicitQLearning`, CORL's
/// IQL): twin critics and a value network over states normalised by the human
/// data's moments, a Gaussian actor whose mean is tanh of an MLP and whose log
/// standard deviation is one learned vector, `offline_updates` steps on the
/// human data, then one update per env step on human and online data together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContinuousIqlConfig {
    /// Transitions per update, drawn uniformly over human and online data.
    pub batch_size: usize,
    pub actor_learning_rate: f64,
    pub critic_learning_rate: f64,
    pub value_learning_rate: f64,
    /// The actor's learning rate follows PyTorch's `CosineAnnealingLR` with
    /// `T_max = offline_updates` over all its updates, offline and online
    /// (iql.py's `actor_lr_schedule`, stepped every update: it reaches 0 at the
    /// end of the offline stage and climbs back over the online one).
    pub cosine_actor_schedule: bool,
    /// The value network's expectile (iql.py's `iql_tau`).
    pub expectile: f64,
    /// Inverse temperature of the advantage weights (iql.py's `beta`).
    pub temperature: f64,
    /// Clamp of exp(temperature * advantage) (iql.py's `EXP_ADV_MAX`).
    pub max_weight: f64,
    /// Polyak rate of the target critics, applied after every update.
    pub tau: f64,
    /// Updates on the human data alone before acting (iql.py: 1e6).
    pub offline_updates: u64,
    /// Updates per env step online (iql.py: one per step).
    pub updates_per_step: f64,
    /// Every network sees (s - mean) / (std + 1e-3), the moments of the train
    /// split's observations (iql.py's `normalize`, on by default).
    pub normalize_states: bool,
    /// LayerNorm after each hidden layer of the critics and value network (not
    /// in iql.py).
    pub critic_layer_norm: bool,
    /// Online replay capacity in env steps. iql.py keeps one 2,000,000 buffer
    /// holding the human data and every online step (none overwritten in 1e6
    /// steps); the human data is kept apart here, so 1e6 holds the same.
    pub replay_capacity: usize,
    /// What a time-limit end is to the critics (iql.py's `real_done` is false
    /// at the limit: it bootstraps).
    pub time_limit: TimeLimitEnd,
}

impl Default for ContinuousIqlConfig {
    fn default() -> Self {
        Self {
            batch_size: 256,
            actor_learning_rate: 3e-4,
            critic_learning_rate: 3e-4,
            value_learning_rate: 3e-4,
            cosine_actor_schedule: true,
            expectile: 0.7,
            temperature: 3.0,
            max_weight: 100.0,
            tau: 0.005,
            offline_updates: 1_000_000,
            updates_per_step: 1.0,
            normalize_states: true,
            critic_layer_norm: false,
            replay_capacity: 1_000_000,
            time_limit: TimeLimitEnd::Bootstrap,
        }
    }
}

impl ContinuousIqlConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let key = |name: &str| format!("primitive_iql.{name}");
        in_range(&key("batch_size"), self.batch_size, 1, 1 << 16)?;
        positive(&key("actor_learning_rate"), self.actor_learning_rate)?;
        positive(&key("critic_learning_rate"), self.critic_learning_rate)?;
        positive(&key("value_learning_rate"), self.value_learning_rate)?;
        open_interval(&key("expectile"), self.expectile, 0.0, 1.0)?;
        positive(&key("temperature"), self.temperature)?;
        positive(&key("max_weight"), self.max_weight)?;
        open_interval(&key("tau"), self.tau, 0.0, 1.0 + 1e-12)?;
        in_range(
            &key("offline_updates"),
            self.offline_updates,
            0,
            1_000_000_000,
        )?;
        in_range(&key("updates_per_step"), self.updates_per_step, 0.0, 100.0)?;
        in_range(
            &key("replay_capacity"),
            self.replay_capacity,
            1,
            100_000_000,
        )
    }
}

/// What RLPD adds to discrete SAC (section `[rlpd]`): symmetric sampling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RlpdConfig {
    /// Share of each batch drawn from the relabelled human windows (MAQ: half).
    pub human_fraction: f64,
    /// What a relabelled human window stores besides s_t and its code.
    pub human_transitions: HumanTransitions,
}

impl Default for RlpdConfig {
    fn default() -> Self {
        Self {
            human_fraction: 0.5,
            human_transitions: HumanTransitions::Maq,
        }
    }
}

/// The semantics of the relabelled human windows, (s_t, code, reward, next
/// state, done).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HumanTransitions {
    /// As MAQ's code pairs them, over the train demos concatenated (each without
    /// its last step, as D4RL's `qlearning_dataset` gives them), so windows may
    /// cross a demo's end. RLPD (`replay_buffer.py`): the one-step reward r_t,
    /// s_{t+1}, done at a demo's last step. IQL (`iql_MAQ_trainer.py`): r_t + ...
    /// + r_{t+H-1}, the next window's first state s_{t+1}, never done but the last.
    Maq,
    /// An online macro transition's: r_t + ... + r_{t+H-1}, s_{t+H}, never done,
    /// windows inside one demo.
    Macro,
}

/// How IQL's four networks are optimised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IqlOptimizer {
    /// MAQ's: one loss V + (Q1 + Q2)/2 + policy + KL from the same parameters,
    /// one Adam over all of them, one gradient-norm clip over all of them.
    Joint,
    /// An Adam per network, each clipped apart, the critics' target from the
    /// value network after its step.
    Separate,
}

impl RlpdConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        open_interval("rlpd.human_fraction", self.human_fraction, 0.0, 1.0)
    }
}

/// Implicit Q-learning over codes (MAQ's IQL settings): offline updates on the
/// relabelled human data, then online fine-tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IqlConfig {
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Expectile of the value regression.
    pub expectile: f64,
    /// Inverse temperature of the advantage weights.
    pub temperature: f64,
    /// Advantage weights are clamped at this.
    pub max_weight: f64,
    /// Gradient-norm clip: over all four networks at once (`optimizer = "joint"`)
    /// or of each network apart (`"separate"`).
    pub gradient_clip: f64,
    pub tau: f64,
    /// Updates on human data before any acting (MAQ: 1e6).
    pub offline_updates: u64,
    /// Gradient steps per macro decision during fine-tuning.
    pub updates_per_decision: f64,
    /// LayerNorm after each hidden layer of the critics and the value network
    /// (as reference RLPD's critics; not in MAQ).
    pub critic_layer_norm: bool,
    /// Weight of KL(prior || policy) in the policy loss, the prior being a
    /// classifier of the human windows' codes fitted before the first update
    /// (MAQ's `bm_loss_coefficient`: 0.5; 0 leaves the prior out).
    pub prior_kl_coefficient: f64,
    /// The prior's fit (MAQ's `prior_train.py`): passes over the human windows,
    /// batch size and Adam's learning rate, divided by 1 + (epoch / 5).
    pub prior_epochs: usize,
    pub prior_batch_size: usize,
    pub prior_learning_rate: f64,
    /// Online replay capacity in macro transitions during fine-tuning. MAQ's IQL
    /// keeps one 500,000-transition buffer that also holds the human windows;
    /// with `shared_replay` so does this one, else those are kept apart and all
    /// of it is online. (RLPD's and SAC's replay is `train.replay_capacity`:
    /// MAQ's RLPD keeps only 10,000.)
    pub replay_capacity: usize,
    /// The human windows and the online transitions in one ring of
    /// `replay_capacity`, sampled uniformly, the oldest overwritten first (MAQ's:
    /// after 494k online decisions no human window is left); off: the human
    /// windows are kept apart and never overwritten.
    pub shared_replay: bool,
    /// What a relabelled human window stores.
    pub human_transitions: HumanTransitions,
    pub optimizer: IqlOptimizer,
}

impl Default for IqlConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            learning_rate: 3e-4,
            expectile: 0.7,
            temperature: 3.0,
            max_weight: 100.0,
            gradient_clip: 1.0,
            tau: 0.005,
            offline_updates: 1_000_000,
            updates_per_decision: 1.0,
            critic_layer_norm: false,
            prior_kl_coefficient: 0.5,
            prior_epochs: 100,
            prior_batch_size: 32,
            prior_learning_rate: 1e-3,
            replay_capacity: 500_000,
            shared_replay: true,
            human_transitions: HumanTransitions::Maq,
            optimizer: IqlOptimizer::Joint,
        }
    }
}

impl IqlConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("iql.batch_size", self.batch_size, 1, 1 << 16)?;
        positive("iql.learning_rate", self.learning_rate)?;
        open_interval("iql.expectile", self.expectile, 0.0, 1.0)?;
        positive("iql.temperature", self.temperature)?;
        positive("iql.max_weight", self.max_weight)?;
        positive("iql.gradient_clip", self.gradient_clip)?;
        open_interval("iql.tau", self.tau, 0.0, 1.0 + 1e-12)?;
        in_range(
            "iql.offline_updates",
            self.offline_updates,
            0,
            1_000_000_000,
        )?;
        in_range(
            "iql.updates_per_decision",
            self.updates_per_decision,
            0.0,
            100.0,
        )?;
        in_range(
            "iql.prior_kl_coefficient",
            self.prior_kl_coefficient,
            0.0,
            1e6,
        )?;
        in_range("iql.prior_epochs", self.prior_epochs, 1, 100_000)?;
        in_range("iql.prior_batch_size", self.prior_batch_size, 1, 1 << 16)?;
        positive("iql.prior_learning_rate", self.prior_learning_rate)?;
        in_range("iql.replay_capacity", self.replay_capacity, 1, 100_000_000)
    }
}

/// Behaviour cloning on the train split's primitive actions (section `[bc]`,
/// algorithm `bc`): the imitation reference of the papers' tables. Neither
/// MAQ's code nor the papers give its settings; these are the usual ones for
/// Adroit BC (an MLP obs -> 256 -> 256 -> actions, Adam, mean squared error).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    pub hidden_dim: usize,
    pub learning_rate: f64,
    pub batch_size: usize,
    /// Passes over the train split's (observation, action) pairs.
    pub epochs: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden_dim: 256,
            learning_rate: 1e-3,
            batch_size: 256,
            epochs: 100,
        }
    }
}

impl BcConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        in_range("bc.hidden_dim", self.hidden_dim, 1, 1 << 16)?;
        positive("bc.learning_rate", self.learning_rate)?;
        in_range("bc.batch_size", self.batch_size, 1, 1 << 20)?;
        in_range("bc.epochs", self.epochs, 1, 1 << 20)
    }
}
