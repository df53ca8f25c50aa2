use std::fs;

use super::*;
use crate::Task;

#[test]
fn defaults_are_the_papers() {
    let cfg = TrainConfig::default();
    assert_eq!(cfg.codebook.levels, 2);
    assert_eq!(
        (cfg.codebook.horizon, cfg.codebook.k, cfg.codebook.alpha),
        (9, 16, 4)
    );
    assert_eq!(cfg.codebook.policy_codes(), 64);
    assert_eq!(cfg.train.algo, Algorithm::Rlpd);
    assert_eq!(cfg.run.task, Task::Door);
    cfg.validate().unwrap();
}

#[test]
fn each_algorithm_keeps_its_own_online_replay() {
    // MAQ's RLPD keeps the last 10,000 macro transitions, its IQL up to 500,000.
    let mut cfg = TrainConfig::default();
    assert_eq!(cfg.online_replay_capacity(), 10_000);
    cfg.train.algo = Algorithm::Sac;
    assert_eq!(cfg.online_replay_capacity(), 10_000);
    cfg.train.algo = Algorithm::Iql;
    assert_eq!(cfg.online_replay_capacity(), 500_000);
    let cfg: TrainConfig = resolve(
        None,
        &["train.algo=iql".into(), "iql.replay_capacity=20000".into()],
    )
    .unwrap();
    assert_eq!(cfg.online_replay_capacity(), 20_000);
    assert!(resolve::<TrainConfig>(None, &["iql.replay_capacity=0".into()]).is_err());
}

#[test]
fn toml_round_trip_is_exact() {
    let mut cfg = TrainConfig::default();
    cfg.data.demos = Some("/data/door.pickle".into());
    let text = to_toml(&cfg);
    let back: TrainConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn overrides_apply_after_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.toml");
    fs::write(
        &file,
        "[codebook]\nk = 8\nalpha = 2\n[run]\ntask = \"pen\"\n",
    )
    .unwrap();
    let cfg: PretrainConfig =
        resolve(Some(&file), &["codebook.k=32".into(), "run.seed=10".into()]).unwrap();
    assert_eq!(cfg.codebook.k, 32);
    assert_eq!(cfg.codebook.alpha, 2);
    assert_eq!(cfg.run.task, Task::Pen);
    assert_eq!(cfg.run.seed, 10);
}

#[test]
fn unquoted_strings_and_floats_parse() {
    let cfg: TrainConfig = resolve(
        None,
        &[
            "run.task=relocate".into(),
            "codebook.learning_rate=1e-3".into(),
            "train.algo=iql".into(),
        ],
    )
    .unwrap();
    assert_eq!(cfg.run.task, Task::Relocate);
    assert_eq!(cfg.codebook.learning_rate, 1e-3);
    assert_eq!(cfg.train.algo, Algorithm::Iql);
}

#[test]
fn out_of_range_names_key_and_range() {
    let err = resolve::<PretrainConfig>(None, &["codebook.levels=3".into()]).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("codebook.levels") && text.contains("1 to 2"),
        "{text}"
    );

    let err = resolve::<PretrainConfig>(None, &["codebook.learning_rate=nan".into()]).unwrap_err();
    assert!(err.to_string().contains("codebook.learning_rate"), "{err}");
}

#[test]
fn unknown_key_and_wrong_type_name_the_key() {
    let err = resolve::<PretrainConfig>(None, &["codebook.kk=3".into()]).unwrap_err();
    assert!(err.to_string().contains("kk"), "{err}");
    let err = resolve::<PretrainConfig>(None, &["codebook.k=many".into()]).unwrap_err();
    assert!(err.to_string().contains("codebook.k"), "{err}");
    let err = resolve::<PretrainConfig>(None, &["run.task=drawer".into()]).unwrap_err();
    assert!(err.to_string().contains("run.task"), "{err}");
}

#[test]
fn malformed_overrides_are_refused() {
    for bad in ["codebook.k", "=3", "codebook..k=3"] {
        assert!(matches!(
            resolve::<PretrainConfig>(None, &[bad.into()]),
            Err(ConfigError::MalformedOverride(_))
        ));
    }
    assert!(matches!(
        resolve::<PretrainConfig>(None, &["codebook.k=3".into(), "codebook.k.x=3".into()]),
        Err(ConfigError::NotATable { .. })
    ));
    // A key below a value that is not a table in the schema is a type error on that key.
    let err = resolve::<PretrainConfig>(None, &["codebook.k.x=3".into()]).unwrap_err();
    assert!(err.to_string().contains("codebook.k"), "{err}");
}

#[test]
fn bad_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("absent.toml");
    let err = resolve::<PretrainConfig>(Some(&missing), &[]).unwrap_err();
    assert!(err.to_string().contains("absent.toml"), "{err}");
    let broken = dir.path().join("broken.toml");
    fs::write(&broken, "[codebook\nk = 1").unwrap();
    let err = resolve::<PretrainConfig>(Some(&broken), &[]).unwrap_err();
    assert!(matches!(err, ConfigError::Parse { .. }), "{err}");
}

#[test]
fn shipped_config_files_hold_the_defaults() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let pretrain: PretrainConfig = resolve(Some(&root.join("pretrain.toml")), &[]).unwrap();
    assert_eq!(pretrain, PretrainConfig::default());
    let train: TrainConfig = resolve(Some(&root.join("train.toml")), &[]).unwrap();
    assert_eq!(train, TrainConfig::default());
}

/// A preset row's value in a resolved configuration, as TOML.
fn value_of<C: RunKind>(cfg: &C, key: &str) -> Option<toml::Value> {
    let table = toml::Table::try_from(cfg).unwrap();
    let (section, name) = key.split_once('.').unwrap();
    table.get(section)?.get(name).cloned()
}

fn same(a: &toml::Value, preset: &str) -> bool {
    let b = protocol::parse_toml_value(preset);
    match (a.as_float(), b.as_float()) {
        (Some(x), Some(y)) => x == y,
        _ => a == &b,
    }
}

#[test]
fn the_defaults_are_the_paper_protocol_and_ours_sets_every_row() {
    let paper = TrainConfig::default();
    assert_eq!(paper.train.protocol, Protocol::Paper);
    let ours: TrainConfig = resolve(None, &["train.protocol=ours".into()]).unwrap();
    for row in PRESET_ROWS {
        let (p, o) = (
            value_of(&paper, row.key).unwrap(),
            value_of(&ours, row.key).unwrap(),
        );
        assert!(
            same(&p, row.paper),
            "{}: default {p}, paper {}",
            row.key,
            row.paper
        );
        assert!(
            same(&o, row.ours),
            "{}: ours gives {o}, not {}",
            row.key,
            row.ours
        );
    }
    assert_eq!(ours.sac.updates_per_decision, 1.0);
    assert_eq!(paper.sac.updates_per_decision, 0.125);
    // A pretraining run takes the rows it has.
    let pretrain: PretrainConfig = resolve(None, &["protocol=ours".into()]).unwrap();
    assert_eq!(pretrain.run.init, NetworkInit::Tch);
    assert!(!pretrain.data.cross_episode_windows);
    assert_eq!(
        pretrain.codebook.single_level_rules,
        SingleLevelRules::Himaq
    );
}

#[test]
fn a_row_switched_alone_wins_over_the_preset_and_round_trips() {
    let cfg: TrainConfig = resolve(
        None,
        &[
            "train.time_limit=bootstrap".into(),
            "sac.critic_layer_norm=true".into(),
        ],
    )
    .unwrap();
    assert_eq!(cfg.train.protocol, Protocol::Paper);
    assert_eq!(cfg.train.time_limit, TimeLimitEnd::Bootstrap);
    assert_eq!(cfg.sac.updates_per_decision, 0.125);
    let ours: TrainConfig = resolve(
        None,
        &[
            "train.protocol=ours".into(),
            "train.select_by=return".into(),
        ],
    )
    .unwrap();
    assert_eq!(ours.train.select_by, Selection::Return);
    assert_eq!(ours.train.time_limit, TimeLimitEnd::Bootstrap);
    // A run folder's config.toml resolves to the same configuration.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("config.toml");
    for c in [&cfg, &ours] {
        fs::write(&file, to_toml(c)).unwrap();
        let back: TrainConfig = resolve(Some(&file), &[]).unwrap();
        assert_eq!(&back, c);
    }
}

#[test]
fn an_unknown_protocol_names_the_key() {
    let err = resolve::<TrainConfig>(None, &["train.protocol=faithful".into()]).unwrap_err();
    assert!(err.to_string().contains("train.protocol"), "{err}");
    assert!(err.to_string().contains("\"ours\""), "{err}");
    let err = resolve::<PretrainConfig>(None, &["protocol=3".into()]).unwrap_err();
    assert!(err.to_string().contains("`protocol`"), "{err}");
    let err = resolve::<TrainConfig>(None, &["train.select_by=success".into()]).unwrap_err();
    assert!(err.to_string().contains("train.select_by"), "{err}");
}

/// The config loader on files and `--set` items it never saw: every key of
/// the defaults (and some that do not exist) with values of every TOML type,
/// extreme numbers included, plus arbitrary text. Each resolves to a valid
/// configuration or an error, never a panic; what resolves writes out as TOML
/// that resolves to the same configuration. PROPTEST_CASES sets the number of
/// cases (`scripts/fuzz.sh` runs many).
mod any_input {
    use proptest::prelude::*;

    use super::*;

    /// `section.key` of every default key, and three that are not keys.
    fn keys() -> Vec<String> {
        let defaults = toml::Table::try_from(TrainConfig::default()).unwrap();
        let mut keys: Vec<String> = defaults
            .iter()
            .filter_map(|(section, table)| Some((section, table.as_table()?)))
            .flat_map(|(section, table)| table.keys().map(move |key| format!("{section}.{key}")))
            .collect();
        keys.extend([
            "run.nonsense".into(),
            "nosection.key".into(),
            "train".into(),
        ]);
        keys
    }

    fn value() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<i64>().prop_map(|v| v.to_string()),
            prop::sample::select(vec![0i64, -1, 1, 2, 1 << 31, 1 << 53, i64::MAX])
                .prop_map(|v| v.to_string()),
            any::<f64>().prop_map(|v| format!("{v:?}")),
            prop::sample::select(vec!["nan", "inf", "-inf", "1e308", "-0.0", "1e-320"])
                .prop_map(String::from),
            any::<bool>().prop_map(|v| v.to_string()),
            "[a-z_]{0,12}".prop_map(|v| format!("\"{v}\"")),
            prop::sample::select(vec![
                "door",
                "pen",
                "rlpd",
                "iql",
                "cuda",
                "paper",
                "ours",
                "bootstrap"
            ])
            .prop_map(|v| format!("\"{v}\"")),
            Just("[1, 2]".to_string()),
            Just("{ a = 1 }".to_string()),
        ]
    }

    fn entry() -> impl Strategy<Value = (String, String)> {
        (prop::sample::select(keys()), value())
    }

    /// Entries as a TOML file, grouped by section.
    fn file_text(entries: &[(String, String)]) -> String {
        let mut text = String::new();
        for (key, value) in entries {
            match key.split_once('.') {
                Some((section, name)) => text.push_str(&format!("[{section}]\n{name} = {value}\n")),
                None => text.push_str(&format!("{key} = {value}\n")),
            }
        }
        text
    }

    fn check(text: &str, overrides: &[String]) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        fs::write(&path, text).unwrap();
        if let Ok(cfg) = resolve::<TrainConfig>(Some(&path), overrides) {
            let written = dir.path().join("written.toml");
            fs::write(&written, to_toml(&cfg)).unwrap();
            let again: TrainConfig = resolve(Some(&written), &[]).unwrap_or_else(|err| {
                panic!("a resolved configuration does not resolve again: {err}\n{text}")
            });
            assert_eq!(again, cfg, "{text}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: crate::testing::property_cases(64),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn structured_files_and_overrides_resolve_or_are_refused(
            file in prop::collection::vec(entry(), 0..6),
            sets in prop::collection::vec(entry(), 0..4),
        ) {
            let overrides: Vec<String> = sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
            check(&file_text(&file), &overrides);
        }

        #[test]
        fn arbitrary_text_resolves_or_is_refused(text in ".{0,200}", set in ".{0,40}") {
            check(&text, &[set]);
        }
    }
}

#[test]
fn the_primitive_sections_keep_their_own_defaults_under_overrides() {
    let cfg: TrainConfig = resolve(
        None,
        &[
            "primitive_sac.updates_per_step=2".into(),
            "primitive_rlpd.random_steps=5".into(),
        ],
    )
    .unwrap();
    assert_eq!(cfg.primitive_sac.updates_per_step, 2.0);
    assert_eq!(
        cfg.primitive_sac.critics, 2,
        "SAC's own default, not RLPD's"
    );
    assert_eq!(cfg.primitive_rlpd.random_steps, 5);
    assert_eq!(cfg.primitive_rlpd.critics, 10);
    assert!(
        cfg.primitive_sac_config().is_none(),
        "agents over codes by default"
    );
    let primitive: TrainConfig = resolve(
        None,
        &[
            "train.actions=\"primitive\"".into(),
            "train.algo=\"sac\"".into(),
        ],
    )
    .unwrap();
    assert_eq!(
        primitive.primitive_sac_config(),
        Some(&primitive.primitive_sac)
    );
    assert_eq!(primitive.warmup_decisions(), 100);
    assert_eq!(primitive.online_replay_capacity(), 1_000_000);
    assert_eq!(primitive.agent_kind(), "sac-primitive");
    let iql: TrainConfig = resolve(
        None,
        &[
            "train.actions=\"primitive\"".into(),
            "train.algo=\"iql\"".into(),
            "primitive_iql.offline_updates=5".into(),
        ],
    )
    .unwrap();
    assert_eq!(
        iql.primitive_agent(),
        Some(PrimitiveAgent::Iql(&iql.primitive_iql))
    );
    assert_eq!(iql.primitive_iql.offline_updates, 5);
    assert_eq!(iql.primitive_iql.temperature, 3.0, "iql.py's beta");
    assert_eq!(iql.warmup_decisions(), 0);
    assert_eq!(iql.online_replay_capacity(), 1_000_000);
    assert_eq!(iql.time_limit(), TimeLimitEnd::Bootstrap);
    assert_eq!(iql.agent_kind(), "iql-primitive");
    assert_eq!(iql.algorithm_section(), "primitive_iql");
    assert_eq!(TrainConfig::default().algorithm_section(), "sac");
    assert!(iql.primitive_sac_config().is_none());
    let err = resolve::<TrainConfig>(None, &["primitive_iql.expectile=1.5".into()]).unwrap_err();
    assert!(err.to_string().contains("primitive_iql.expectile"), "{err}");
    let err =
        resolve::<TrainConfig>(None, &["primitive_rlpd.target_subset=11".into()]).unwrap_err();
    assert!(
        err.to_string().contains("primitive_rlpd.target_subset"),
        "{err}"
    );
}

#[test]
fn a_listening_run_needs_credentials_and_matching_tls_files() {
    let err = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        resolve::<TrainConfig>(None, &sets).unwrap_err().to_string()
    };
    assert!(err(&["cluster.listen=\"tcp/0.0.0.0:7447\""]).contains("cluster.secret_file"));
    assert!(err(&[
        "cluster.listen=\"udp/0.0.0.0:7447\"",
        "cluster.allow_unauthenticated=true"
    ])
    .contains("cluster.listen"));
    assert!(err(&[
        "cluster.listen=\"tls/0.0.0.0:7447\"",
        "cluster.secret_file=\"s\""
    ])
    .contains("cluster.tls_certificate"));
    assert!(err(&[
        "cluster.listen=\"tcp/0.0.0.0:7447\"",
        "cluster.secret_file=\"s\"",
        "cluster.tls_ca=\"ca.pem\""
    ])
    .contains("use tls/"));
    let ok = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        resolve::<TrainConfig>(None, &sets).unwrap()
    };
    let tls = ok(&[
        "cluster.listen=\"tls/0.0.0.0:7447\"",
        "cluster.tls_certificate=\"c.pem\"",
        "cluster.tls_private_key=\"c.key\"",
        "cluster.tls_ca=\"ca.pem\"",
    ]);
    assert_eq!(tls.cluster.remote_actors, 8);
    // A run without [cluster] (every run before it existed) reads as one host.
    assert_eq!(TrainConfig::default().cluster.listen, None);
}
