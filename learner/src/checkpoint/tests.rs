//! Storage faults: truncated and corrupted checkpoints fall back to the one
//! before; a write onto a full disk fails clearly and leaves both intact.

use himaq_common::config::{DiscreteSacConfig, NetworkInit};
use himaq_common::policy::PolicyNet;
use rand::SeedableRng;
use tch::{Device, Kind};

use super::*;
use crate::algos::discrete_sac::DiscreteSac;

fn algo() -> DiscreteSac {
    let policy = PolicyNet::new(2, 4, 16, Device::Cpu);
    DiscreteSac::new(
        &DiscreteSacConfig::default(),
        0.0,
        0.99,
        policy,
        NetworkInit::Pytorch,
        Device::Cpu,
    )
}

fn state(decisions: u64) -> LoopState {
    LoopState {
        counters: LearnerCounters {
            macro_decisions: decisions,
            ..Default::default()
        },
        rng: RngState::of(&ChaCha8Rng::seed_from_u64(1)),
        offline_updates_done: 0,
        online_updates: 0,
        next_evaluation_at: 0,
        best: None,
        evaluations: Vec::new(),
        rounds_opened: 0,
        next_generation: 0,
        elapsed_s: 0.0,
    }
}

/// Three checkpoints, at 100, 200 and 300 decisions: the last two are kept.
fn three_checkpoints(checkpoints: &Path) {
    let (sac, replay) = (algo(), Replay::new(8, 2));
    for decisions in [100, 200, 300] {
        save(checkpoints, &sac, &replay, &state(decisions)).unwrap();
    }
}

fn decisions_loaded(checkpoints: &Path) -> u64 {
    load(checkpoints).unwrap().state.counters.macro_decisions
}

#[test]
fn the_last_two_checkpoints_are_kept_and_the_newest_loaded() {
    let dir = tempfile::tempdir().unwrap();
    three_checkpoints(dir.path());
    assert!(dir.path().join("resume/manifest.json").is_file());
    assert_eq!(decisions_loaded(dir.path()), 300);
    assert_eq!(
        read_state(&dir.path().join("resume.previous"))
            .unwrap()
            .counters
            .macro_decisions,
        200
    );
    assert!(!dir.path().join("resume.new").exists());
}

#[test]
fn a_truncated_or_corrupted_checkpoint_falls_back_to_the_previous() {
    let dir = tempfile::tempdir().unwrap();
    three_checkpoints(dir.path());
    let learner = dir.path().join("resume/learner.safetensors");
    let bytes = std::fs::read(&learner).unwrap();
    std::fs::write(&learner, &bytes[..bytes.len() / 2]).unwrap();
    assert_eq!(decisions_loaded(dir.path()), 200);
    assert_eq!(
        load_state(dir.path()).unwrap().counters.macro_decisions,
        200
    );
    let err = verify(&dir.path().join("resume")).unwrap_err().to_string();
    assert!(err.contains("truncated"), "{err}");

    // One flipped byte in the previous one's replay as well: nothing loads,
    // and the error says why for each.
    let replay = dir.path().join("resume.previous/replay.safetensors");
    let mut bytes = std::fs::read(&replay).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&replay, &bytes).unwrap();
    let err = load(dir.path()).err().unwrap().to_string();
    assert!(err.contains("no loadable checkpoint"), "{err}");
    assert!(
        err.contains("truncated") && err.contains("corrupted"),
        "{err}"
    );
}

#[test]
fn a_write_interrupted_before_its_manifest_is_not_loaded() {
    let dir = tempfile::tempdir().unwrap();
    three_checkpoints(dir.path());
    // As if the learner died after the swap's first rename and with the new
    // folder unfinished: resume/ lacks its manifest.
    std::fs::remove_file(dir.path().join("resume/manifest.json")).unwrap();
    std::fs::remove_file(dir.path().join("resume/state.json")).unwrap();
    assert_eq!(decisions_loaded(dir.path()), 200);
}

/// A full disk: a tmpfs of 1 MiB, mounted by the test where it may mount
/// (root); elsewhere it says it cannot and checks the same on a read-only
/// folder, which a non-root user cannot write.
#[test]
fn a_failed_write_is_a_clear_error_and_leaves_the_earlier_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small");
    std::fs::create_dir(&small).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
        .arg(&small)
        .output()
        .is_ok_and(|o| o.status.success());
    let (sac, replay) = (algo(), Replay::new(8, 2));
    save(&small, &sac, &replay, &state(100)).unwrap();
    let mut big = Replay::new(20_000, 39); // ~6 MB of states: past the tmpfs
    let obs = [0.5f32; 39];
    for _ in 0..20_000 {
        big.push_row(crate::replay::Row {
            state: &obs,
            code: 1,
            reward: 0.0,
            next_state: &obs,
            terminal: false,
        });
    }
    eprintln!("tmpfs mounted: {mounted}");
    let result = if mounted {
        save(&small, &sac, &big, &state(200))
    } else {
        eprintln!("cannot mount a tmpfs here (not root): checking a read-only folder instead");
        let mut perms = std::fs::metadata(&small).unwrap().permissions();
        perms.set_readonly(true);
        std::fs::set_permissions(&small, perms).unwrap();
        save(&small, &sac, &replay, &state(200))
    };
    let err = result.unwrap_err().to_string();
    eprintln!("{err}");
    let loaded = load(&small).map(|s| s.state.counters.macro_decisions);
    let leftover = small.join("resume.new").exists();
    if mounted {
        let _ = std::process::Command::new("umount").arg(&small).status();
    }
    assert!(
        err.contains("writing the checkpoint in") || err.contains("checkpoint tensors in"),
        "{err}"
    );
    assert_eq!(
        loaded.unwrap(),
        100,
        "the earlier checkpoint is still loadable"
    );
    assert!(!leftover, "the partial folder was removed");
}

/// A run folder made read-only: a tmpfs remounted read-only where the test may
/// mount (root, whom file permissions do not stop); elsewhere a folder without
/// write permission. The write fails naming the folder, and the checkpoint
/// already there still loads.
#[test]
fn a_read_only_run_folder_is_a_clear_error_and_keeps_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("run");
    std::fs::create_dir(&folder).unwrap();
    let mount = |args: &[&str]| {
        std::process::Command::new("mount")
            .args(args)
            .arg(&folder)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let mounted = mount(&["-t", "tmpfs", "-o", "size=4m", "tmpfs"]);
    let (sac, replay) = (algo(), Replay::new(8, 2));
    save(&folder, &sac, &replay, &state(100)).unwrap();
    let read_only = if mounted {
        mount(&["-o", "remount,ro"])
    } else {
        let mut perms = std::fs::metadata(&folder).unwrap().permissions();
        perms.set_readonly(true);
        std::fs::set_permissions(&folder, perms).is_ok()
    };
    eprintln!("tmpfs: {mounted}, made read-only: {read_only}");
    let result = save(&folder, &sac, &replay, &state(200));
    let loaded = load(&folder).map(|s| s.state.counters.macro_decisions);
    if mounted {
        let _ = std::process::Command::new("umount").arg(&folder).status();
    } else {
        let mut perms = std::fs::metadata(&folder).unwrap().permissions();
        #[allow(clippy::permissions_set_readonly_false)]
        perms.set_readonly(false);
        let _ = std::fs::set_permissions(&folder, perms);
    }
    assert!(read_only, "could not make the folder read-only");
    let err = result.unwrap_err().to_string();
    assert!(err.contains(&folder.display().to_string()), "{err}");
    assert_eq!(loaded.unwrap(), 100, "the earlier checkpoint still loads");
}

/// What the property tests below found: a counter of several values and
/// replay fields of different lengths panicked; each is refused by name now.
#[test]
fn a_counter_of_many_values_and_ragged_replay_fields_are_refused() {
    let _guard = crate::torch_rng_lock();
    let mut sac = algo();
    let mut saved: HashMap<String, Tensor> = sac.state_tensors().into_iter().collect();
    saved.insert("actor_opt.steps".into(), Tensor::from_slice(&[1i64; 10]));
    let err = sac.load_state(&saved).unwrap_err().to_string();
    assert!(
        err.contains("actor_opt.steps") && err.contains("one value"),
        "{err}"
    );

    let mut replay = Replay::new(8, 2);
    let fields = |rewards: &[f32], cursor: &[i64]| -> HashMap<String, Tensor> {
        HashMap::from([
            ("online.states".into(), Tensor::from_slice(&[0f32; 4])),
            ("online.next_states".into(), Tensor::from_slice(&[0f32; 4])),
            ("online.codes".into(), Tensor::from_slice(&[1i64, 2])),
            ("online.rewards".into(), Tensor::from_slice(rewards)),
            ("online.terminals".into(), Tensor::from_slice(&[0f32; 2])),
            ("online.cursor".into(), Tensor::from_slice(cursor)),
        ])
    };
    let err = replay
        .load_state(&fields(&[1.0], &[2, 2]), "online")
        .unwrap_err();
    assert!(err.to_string().contains("1 rewards"), "{err}");
    let err = replay
        .load_state(&fields(&[1.0, 2.0], &[2]), "online")
        .unwrap_err();
    assert!(err.to_string().contains("cursor"), "{err}");
    replay
        .load_state(&fields(&[1.0, 2.0], &[2, 2]), "online")
        .unwrap();
    assert_eq!(replay.len(), 2);
}

/// The loader behind the manifest, on damaged files that still match it (a
/// crafted or re-sealed checkpoint): every file of a real checkpoint mutated
/// (bytes flipped or overwritten, cut short, or lengthened) and the manifest
/// written again. Loading, then restoring the algorithm and the replay from
/// what loaded, returns a value or an error: never a panic. PROPTEST_CASES
/// sets the number of cases (`scripts/fuzz.sh` runs many).
mod damaged_but_sealed {
    use proptest::prelude::*;

    use super::*;

    #[derive(Debug, Clone)]
    enum Damage {
        Flip { at: usize, mask: u8 },
        Overwrite { at: usize, bytes: Vec<u8> },
        Cut { keep: usize },
        Extend { bytes: Vec<u8> },
    }

    fn damage() -> impl Strategy<Value = Damage> {
        prop_oneof![
            (any::<usize>(), 1..=255u8).prop_map(|(at, mask)| Damage::Flip { at, mask }),
            (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
                .prop_map(|(at, bytes)| Damage::Overwrite { at, bytes }),
            any::<usize>().prop_map(|keep| Damage::Cut { keep }),
            prop::collection::vec(any::<u8>(), 1..64).prop_map(|bytes| Damage::Extend { bytes }),
        ]
    }

    fn apply(bytes: &mut Vec<u8>, damage: &Damage) {
        let len = bytes.len().max(1);
        match damage {
            Damage::Flip { at, mask } => {
                if let Some(b) = bytes.get_mut(at % len) {
                    *b ^= mask;
                }
            }
            Damage::Overwrite { at, bytes: new } => {
                let at = at % len;
                for (i, b) in new.iter().enumerate() {
                    if let Some(old) = bytes.get_mut(at + i) {
                        *old = *b;
                    }
                }
            }
            Damage::Cut { keep } => bytes.truncate(keep % len),
            Damage::Extend { bytes: more } => bytes.extend_from_slice(more),
        }
    }

    /// A replay whose every field has rows, so the damage lands in real data.
    fn filled_replay() -> Replay {
        let mut replay = Replay::new(8, 2);
        for v in 0..5 {
            replay.push_row(crate::replay::Row {
                state: &[v as f32, 1.0],
                code: v,
                reward: 0.5,
                next_state: &[1.0, v as f32],
                terminal: v == 4,
            });
        }
        replay
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: himaq_common::testing::property_cases(48),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn a_resealed_damaged_checkpoint_loads_or_is_refused(
            file in prop::sample::select(vec!["learner.safetensors", "replay.safetensors", "state.json"]),
            damages in prop::collection::vec(damage(), 1..4),
        ) {
            let _guard = crate::torch_rng_lock();
            let dir = tempfile::tempdir().unwrap();
            let (mut sac, mut replay) = (algo(), filled_replay());
            save(dir.path(), &sac, &replay, &state(100)).unwrap();
            let resume = dir.path().join(RESUME_DIR);
            let path = resume.join(file);
            let mut bytes = std::fs::read(&path).unwrap();
            for d in &damages {
                apply(&mut bytes, d);
            }
            std::fs::write(&path, &bytes).unwrap();
            write_manifest(&resume).unwrap();
            if let Ok(saved) = load(dir.path()) {
                let _ = sac.load_state(&saved.learner);
                let _ = replay.load_state(&saved.replay, "online");
            }
        }

        /// Well-formed files whose tensors have any length and kind: the
        /// replay and the algorithm check what they are given.
        #[test]
        fn tensors_of_any_size_and_kind_are_restored_or_refused(
            lengths in prop::collection::vec(0..12i64, 6),
            kinds in prop::collection::vec(prop::sample::select(vec![Kind::Float, Kind::Double, Kind::Int64, Kind::Uint8]), 6),
            values in prop::collection::vec(-3..20i64, 12),
        ) {
            let _guard = crate::torch_rng_lock();
            let fields = ["states", "next_states", "codes", "rewards", "terminals", "cursor"];
            let mut saved = HashMap::new();
            for (i, field) in fields.iter().enumerate() {
                let data: Vec<i64> = (0..lengths[i]).map(|j| values[j as usize % values.len()]).collect();
                saved.insert(format!("online.{field}"), Tensor::from_slice(&data).to_kind(kinds[i]));
            }
            let mut replay = Replay::new(8, 2);
            if replay.load_state(&saved, "online").is_ok() {
                // What loaded is usable: a batch of every row.
                let rows: Vec<usize> = (0..replay.len()).collect();
                let _ = replay.batch(&rows, Device::Cpu);
            }
            let mut sac = algo();
            let mut learner: HashMap<String, Tensor> = sac.state_tensors().into_iter().collect();
            let name = learner.keys().nth(values[0].unsigned_abs() as usize % learner.len()).unwrap().clone();
            learner.insert(name, Tensor::from_slice(&values[..lengths[0] as usize]).to_kind(kinds[0]));
            let _ = sac.load_state(&learner);
        }
    }
}
