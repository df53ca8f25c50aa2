//! The two protocols a run can follow, as presets of ordinary configuration keys.
//!
//! `paper` is what MAQ's released code (`rlglab/maq`) does, which the HiMAQ paper
//! says it builds on and shares hyperparameters with; it is the default, and the
//! struct defaults of every section are its values. `ours` is this project's
//! reading where MAQ's code makes choices we would not (bootstrapping through
//! time limits, human windows with an online transition's semantics, ...). Each
//! row below is its own key, so any one can be switched alone with `--set`; a run
//! folder's `config.toml` records the protocol and every key.
//!
//! Resolution order: struct defaults (= `paper`), then the `ours` column when the
//! protocol is `ours`, then the config file, then `--set` overrides.

use serde::{Deserialize, Serialize};

/// Which preset a run starts from (`train.protocol`, or `protocol` for
/// `himaq pretrain`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// As MAQ's released code does: the paper's numbers.
    #[default]
    Paper,
    /// This project's semantics where MAQ's code differs.
    Ours,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Paper => "paper",
            Protocol::Ours => "ours",
        }
    }
}

/// One difference between MAQ's code and this project's semantics.
#[derive(Debug, Clone, Copy)]
pub struct PresetRow {
    /// The row of the comparison in `docs/protocol.md`.
    pub row: u8,
    /// The dotted configuration key.
    pub key: &'static str,
    /// Its value under `paper` (the struct default), as TOML.
    pub paper: &'static str,
    /// Its value under `ours`, as TOML.
    pub ours: &'static str,
    /// Where MAQ's code does it.
    pub source: &'static str,
}

/// Every key the two protocols set differently.
pub const PRESET_ROWS: &[PresetRow] = &[
    PresetRow {
        row: 1,
        key: "sac.updates_per_decision",
        paper: "0.125",
        ours: "1.0",
        source: "RLPD_MAQ/main.py (8 envs, update_freq 8); RLPDMAQ.py train(): update() every 8th iteration, 8 steps",
    },
    PresetRow {
        row: 2,
        key: "train.time_limit",
        paper: "\"terminal\"",
        ours: "\"bootstrap\"",
        source: "RLPD_MAQ/env_wrapper/macro_action_wrapper.py step() returns gym's done; RLPDMAQ.py stores int(terminates)",
    },
    PresetRow {
        row: 3,
        key: "rlpd.human_transitions",
        paper: "\"maq\"",
        ours: "\"macro\"",
        source: "RLPD_MAQ/replay_buffer/replay_buffer.py D4RLGameDataset.__getitem__",
    },
    PresetRow {
        row: 4,
        key: "run.init",
        paper: "\"pytorch\"",
        ours: "\"tch\"",
        source: "nn.Linear's default in base_agent.py Actor/Critic, VQVAE/modules.py, IQL/iql_MAQ_trainer.py",
    },
    PresetRow {
        row: 5,
        key: "train.eval_every_decisions",
        paper: "10000",
        ours: "50000",
        source: "RLPD_MAQ/main.py eval_interval 10000; IQL/iql_MAQ_trainer.py eval_freq 1e4",
    },
    PresetRow {
        row: 5,
        key: "train.select_by",
        paper: "\"return\"",
        ours: "\"success_d4rl\"",
        source: "human_similarity/utils.py find_best_checkpoints (max episode_reward)",
    },
    PresetRow {
        row: 5,
        key: "train.eval_seeds",
        paper: "\"fresh\"",
        ours: "\"fixed\"",
        source: "RLPDMAQ.py evaluate(): test_env never re-seeded, each round from new random resets",
    },
    PresetRow {
        row: 7,
        key: "codebook.single_level_rules",
        paper: "\"maq\"",
        ours: "\"himaq\"",
        source: "VQVAE/modules.py VQEmbedding (U(-1/K, 1/K)), reinit_unused_codes; VQVAE/vqvae_train.py usage",
    },
    PresetRow {
        row: 7,
        key: "data.cross_episode_windows",
        paper: "true",
        ours: "false",
        source: "VQVAE/dataset.py D4RLGameDataset: the demos concatenated",
    },
    PresetRow {
        row: 8,
        key: "iql.human_transitions",
        paper: "\"maq\"",
        ours: "\"macro\"",
        source: "IQL/iql_MAQ_trainer.py ReplayBuffer.load_d4rl_dataset",
    },
    PresetRow {
        row: 8,
        key: "iql.optimizer",
        paper: "\"joint\"",
        ours: "\"separate\"",
        source: "IQL/iql_MAQ_trainer.py MAQImplicitQLearning._update: one loss, one Adam, one clip",
    },
    PresetRow {
        row: 8,
        key: "iql.shared_replay",
        paper: "true",
        ours: "false",
        source: "IQL/iql_MAQ_trainer.py train(): one 500,000-slot buffer holds the human windows and the online transitions",
    },
];

/// The overrides `protocol` puts on top of the struct defaults, limited to the
/// keys whose section `defaults` has (a pretraining run has no `[train]`).
pub(super) fn preset_table(protocol: Protocol, defaults: &toml::Table) -> toml::Table {
    let mut table = toml::Table::new();
    if protocol == Protocol::Paper {
        return table;
    }
    for row in PRESET_ROWS {
        let (section, name) = row.key.split_once('.').expect("dotted preset key");
        if !defaults.get(section).is_some_and(|s| s.is_table()) {
            continue;
        }
        let value = parse_toml_value(row.ours);
        table
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("a section is a table")
            .insert(name.to_string(), value);
    }
    table
}

pub(super) fn parse_toml_value(text: &str) -> toml::Value {
    format!("v = {text}")
        .parse::<toml::Table>()
        .expect("preset values are TOML")
        .remove("v")
        .expect("the value just parsed")
}

/// `over` merged into `base`, keys of `over` winning, tables merged key by key.
pub(super) fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}
