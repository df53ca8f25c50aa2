//! Typed run configuration.
//!
//! Each run kind ([`PretrainConfig`], [`TrainConfig`]) is a struct of sections with
//! the paper's defaults. A run's configuration is resolved in three layers: the
//! defaults, an optional TOML file, then `--set KEY=VALUE` overrides (dotted keys,
//! e.g. `codebook.k=32`); the result is validated before anything starts, and every
//! run writes it into its run folder as `config.toml`.
//!
//! ```
//! use himaq_common::config::{self, PretrainConfig};
//!
//! let cfg: PretrainConfig = config::resolve(None, &["codebook.k=32".into()]).unwrap();
//! assert_eq!(cfg.codebook.k, 32);
//! assert!(config::resolve::<PretrainConfig>(None, &["codebook.k=0".into()]).is_err());
//! ```

mod algorithms;
mod overrides;
mod protocol;
mod sections;
mod validate;

use std::fs;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use algorithms::*;
pub use protocol::{PresetRow, Protocol, PRESET_ROWS};
pub use sections::*;

/// A kind of run with its own configuration file.
pub trait RunKind: Serialize + DeserializeOwned + Default {
    /// The name used by `himaq config show --kind NAME`.
    const NAME: &'static str;

    /// Where the protocol preset is named (`train.protocol`; `protocol` for a
    /// pretraining run).
    const PROTOCOL_KEY: &'static [&'static str];

    /// Checks every value against its allowed range.
    fn validate(&self) -> Result<(), ConfigError>;
}

/// Configuration of `himaq pretrain`: learning the codebooks from demonstrations.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PretrainConfig {
    /// The preset the codebook keys start from (see [`Protocol`]).
    pub protocol: Protocol,
    pub run: RunSection,
    pub data: DataSection,
    pub codebook: CodebookSection,
    pub log: LogSection,
}

impl RunKind for PretrainConfig {
    const NAME: &'static str = "pretrain";
    const PROTOCOL_KEY: &'static [&'static str] = &["protocol"];

    fn validate(&self) -> Result<(), ConfigError> {
        self.run.validate()?;
        self.data.validate()?;
        self.codebook.validate()?;
        self.log.validate()
    }
}

/// Configuration of `himaq train`: online RL over the codebooks' subaction codes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub run: RunSection,
    pub data: DataSection,
    /// The codebooks to pretrain first when `train.pretrained` is not given.
    pub codebook: CodebookSection,
    pub train: TrainSection,
    /// Discrete SAC's hyperparameters (algorithms `rlpd` and `sac`).
    pub sac: DiscreteSacConfig,
    /// RLPD's symmetric sampling.
    pub rlpd: RlpdConfig,
    pub iql: IqlConfig,
    /// Behaviour cloning's hyperparameters (algorithm `bc`).
    pub bc: BcConfig,
    /// RLPD over primitive actions (`train.actions = "primitive"`).
    pub primitive_rlpd: ContinuousSacConfig,
    /// SAC over primitive actions.
    pub primitive_sac: ContinuousSacConfig,
    /// IQL over primitive actions.
    pub primitive_iql: ContinuousIqlConfig,
    pub runtime: RuntimeSection,
    /// Actors on other hosts.
    pub cluster: ClusterSection,
    pub log: LogSection,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            run: Default::default(),
            data: Default::default(),
            codebook: Default::default(),
            train: Default::default(),
            sac: Default::default(),
            rlpd: Default::default(),
            iql: Default::default(),
            bc: Default::default(),
            primitive_rlpd: ContinuousSacConfig::rlpd(),
            primitive_sac: ContinuousSacConfig::sac(),
            primitive_iql: Default::default(),
            runtime: Default::default(),
            cluster: Default::default(),
            log: Default::default(),
        }
    }
}

impl RunKind for TrainConfig {
    const NAME: &'static str = "train";
    const PROTOCOL_KEY: &'static [&'static str] = &["train", "protocol"];

    fn validate(&self) -> Result<(), ConfigError> {
        self.run.validate()?;
        self.data.validate()?;
        self.codebook.validate()?;
        self.train.validate()?;
        self.sac.validate()?;
        self.rlpd.validate()?;
        self.iql.validate()?;
        self.bc.validate()?;
        self.primitive_rlpd.validate("primitive_rlpd")?;
        self.primitive_sac.validate("primitive_sac")?;
        self.primitive_iql.validate()?;
        if self.train.policy_over == PolicyOver::Action
            && self.codebook.decoder_input != DecoderInput::Action
        {
            return Err(ConfigError::Invalid {
                key: "train.policy_over".into(),
                message: "a policy over action codes needs a decoder that reads action prototypes (codebook.decoder_input = \"action\")".into(),
            });
        }
        self.runtime.validate()?;
        self.cluster.validate()?;
        self.log.validate()
    }
}

impl TrainConfig {
    /// Capacity of the learner's online replay: each algorithm's own (MAQ's RLPD
    /// keeps the last 10,000 macro transitions, its IQL up to 500,000).
    pub fn online_replay_capacity(&self) -> usize {
        match self.primitive_agent() {
            Some(PrimitiveAgent::Sac(primitive)) => return primitive.replay_capacity,
            Some(PrimitiveAgent::Iql(primitive)) => return primitive.replay_capacity,
            None => {}
        }
        match self.train.algo {
            Algorithm::Iql => self.iql.replay_capacity,
            Algorithm::Rlpd | Algorithm::Sac => self.train.replay_capacity,
            Algorithm::Bc => 0,
        }
    }

    /// The section of an RL agent over primitive actions (RLPD's, SAC's or
    /// IQL's); None for agents over codes and for BC.
    pub fn primitive_agent(&self) -> Option<PrimitiveAgent<'_>> {
        if self.train.actions != ActionSpace::Primitive {
            return None;
        }
        match self.train.algo {
            Algorithm::Rlpd => Some(PrimitiveAgent::Sac(&self.primitive_rlpd)),
            Algorithm::Sac => Some(PrimitiveAgent::Sac(&self.primitive_sac)),
            Algorithm::Iql => Some(PrimitiveAgent::Iql(&self.primitive_iql)),
            Algorithm::Bc => None,
        }
    }

    /// The continuous-SAC section of an agent over primitive actions (RLPD's or
    /// SAC's); None otherwise.
    pub fn primitive_sac_config(&self) -> Option<&ContinuousSacConfig> {
        match self.primitive_agent() {
            Some(PrimitiveAgent::Sac(primitive)) => Some(primitive),
            _ => None,
        }
    }

    /// The algorithm's name as run folders carry it: `rlpd`, or `rlpd-primitive`
    /// over primitive actions.
    pub fn agent_kind(&self) -> String {
        match self.primitive_agent() {
            Some(_) => format!("{}-primitive", self.train.algo.name()),
            None => self.train.algo.name().to_string(),
        }
    }

    /// Whether each decision is one primitive action (BC, and RL over
    /// primitive actions) rather than a code.
    pub fn acts_with_primitive_actions(&self) -> bool {
        self.train.actions == ActionSpace::Primitive || self.train.algo == Algorithm::Bc
    }

    /// Decisions before the policy acts, in which actors act uniformly at
    /// random (codes, or primitive actions); IQL has none.
    pub fn warmup_decisions(&self) -> u64 {
        if let Some(primitive) = self.primitive_sac_config() {
            return primitive.random_steps;
        }
        match self.train.algo {
            Algorithm::Iql => 0,
            _ => self.train.warmup_decisions,
        }
    }

    /// The config section of the algorithm's hyperparameters: `sac` (RLPD and
    /// SAC over codes), `iql`, `bc`, or `primitive_rlpd` / `primitive_sac` /
    /// `primitive_iql`.
    pub fn algorithm_section(&self) -> &'static str {
        match (self.train.algo, self.train.actions) {
            (Algorithm::Bc, _) => "bc",
            (Algorithm::Rlpd, ActionSpace::Primitive) => "primitive_rlpd",
            (Algorithm::Sac, ActionSpace::Primitive) => "primitive_sac",
            (Algorithm::Iql, ActionSpace::Primitive) => "primitive_iql",
            (Algorithm::Rlpd | Algorithm::Sac, ActionSpace::Codes) => "sac",
            (Algorithm::Iql, ActionSpace::Codes) => "iql",
        }
    }

    /// What a time-limit end is to the critics.
    pub fn time_limit(&self) -> TimeLimitEnd {
        match self.primitive_agent() {
            Some(PrimitiveAgent::Sac(primitive)) => primitive.time_limit,
            Some(PrimitiveAgent::Iql(primitive)) => primitive.time_limit,
            None => self.train.time_limit,
        }
    }
}

/// The hyperparameters of an RL agent over primitive actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PrimitiveAgent<'a> {
    /// RLPD or SAC (`[primitive_rlpd]`, `[primitive_sac]`).
    Sac(&'a ContinuousSacConfig),
    /// IQL (`[primitive_iql]`).
    Iql(&'a ContinuousIqlConfig),
}

/// Why a configuration could not be resolved. Each variant names the file or key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path} is not valid TOML: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("override `{0}` is not of the form KEY=VALUE (example: --set codebook.k=16)")]
    MalformedOverride(String),
    #[error("override `{key}`: `{prefix}` holds a value, not a table of keys")]
    NotATable { key: String, prefix: String },
    #[error("`{key}`: {message}")]
    Invalid { key: String, message: String },
    #[error("`{key}` = {value} is out of range: allowed {allowed}")]
    OutOfRange {
        key: String,
        value: String,
        allowed: String,
    },
}

/// Resolves defaults, then the protocol's preset, then `file`, then `overrides`,
/// and validates the result.
pub fn resolve<C: RunKind>(file: Option<&Path>, overrides: &[String]) -> Result<C, ConfigError> {
    let from_file = match file {
        Some(path) => read_table(path)?,
        None => toml::Table::new(),
    };
    let mut user = from_file.clone();
    for item in overrides {
        overrides::apply(&mut user, item)?;
    }
    let protocol = protocol_of::<C>(&user)?;
    warn_of_pinned_preset_keys::<C>(&from_file, protocol)?;
    let defaults = toml::Table::try_from(C::default()).expect("defaults serialise to TOML");
    // Every key starts from its default, so that a section whose defaults
    // depend on where it sits (`primitive_rlpd`, `primitive_sac`) is read whole.
    let mut table = defaults.clone();
    protocol::merge(&mut table, protocol::preset_table(protocol, &defaults));
    protocol::merge(&mut table, user);
    let config: C = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|err| {
        let key = err.path().to_string();
        ConfigError::Invalid {
            key: if key == "." {
                "(top level)".into()
            } else {
                key
            },
            message: err.into_inner().to_string(),
        }
    })?;
    config.validate()?;
    Ok(config)
}

/// The resolved configuration as TOML, the form written into run folders.
pub fn to_toml<C: RunKind>(config: &C) -> String {
    toml::to_string_pretty(config).expect("configuration serialises to TOML")
}

/// A config file written under one protocol pins every preset key; run under the
/// other protocol (`--protocol`, `--set`), the file's values still win, which is
/// said, key by key.
fn warn_of_pinned_preset_keys<C: RunKind>(
    file: &toml::Table,
    protocol: Protocol,
) -> Result<(), ConfigError> {
    if protocol_of::<C>(file)? == protocol {
        return Ok(());
    }
    let pinned: Vec<&str> = PRESET_ROWS
        .iter()
        .map(|row| row.key)
        .filter(|key| {
            let (section, name) = key.split_once('.').expect("dotted preset key");
            file.get(section).and_then(|t| t.get(name)).is_some()
        })
        .collect();
    if !pinned.is_empty() {
        tracing::warn!(
            "the config file sets {}: under the {} protocol they keep the file's values (docs/protocol.md)",
            pinned.join(", "),
            protocol.name()
        );
    }
    Ok(())
}

/// The protocol a user table names (the default when it names none).
fn protocol_of<C: RunKind>(user: &toml::Table) -> Result<Protocol, ConfigError> {
    let (last, parents) = C::PROTOCOL_KEY.split_last().expect("a key");
    let mut table = user;
    for part in parents {
        match table.get(*part).and_then(|v| v.as_table()) {
            Some(inner) => table = inner,
            None => return Ok(Protocol::default()),
        }
    }
    match table.get(*last) {
        None => Ok(Protocol::default()),
        Some(value) => Protocol::deserialize(value.clone()).map_err(|_| ConfigError::Invalid {
            key: C::PROTOCOL_KEY.join("."),
            message: format!(
                "{value} is not a protocol: \"paper\" (MAQ's code, the default) or \"ours\""
            ),
        }),
    }
}

fn read_table(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    text.parse::<toml::Table>()
        .map_err(|err| ConfigError::Parse {
            path: path.to_path_buf(),
            message: err.to_string(),
        })
}

#[cfg(test)]
mod tests;
