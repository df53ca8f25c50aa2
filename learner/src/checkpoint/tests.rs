//! Storage faults: truncated and corrupted checkpoints fall back to the one
//! before; a write onto a full disk fails clearly and leaves both intact.

use himaq_common::config::{DiscreteSacConfig, NetworkInit};
use himaq_common::policy::PolicyNet;
use rand::SeedableRng;
use tch::Device;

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
