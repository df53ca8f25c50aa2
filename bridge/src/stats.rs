//! What a bridge forwarded and what it dropped, and why: counted on the hot path
//! with atomics, written every second to `<run>/bridge.json` (read by tests and
//! by a person watching the run).

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

#[derive(Debug, Default)]
pub struct BridgeStats {
    pub transitions: AtomicU64,
    pub transition_bytes: AtomicU64,
    pub episodes: AtomicU64,
    pub heartbeats: AtomicU64,
    pub weights: AtomicU64,
    pub controls: AtomicU64,
    /// Failed its checksum or sizes, or did not parse.
    pub dropped_malformed: AtomicU64,
    /// From an actor id no host holds.
    pub dropped_unknown_actor: AtomicU64,
    /// Named another run.
    pub dropped_wrong_run: AtomicU64,
    /// The rest of an episode after a gap: transitions lost in flight when a
    /// link dropped make the episode's later ones unusable.
    pub dropped_after_gap: AtomicU64,
    /// Transitions a gap skipped (lost in flight).
    pub lost_in_flight: AtomicU64,
    /// CPU time of the bridge's forwarding threads, microseconds.
    pub forwarding_cpu_us: AtomicU64,
}

/// A snapshot of [`BridgeStats`] (the file's layout).
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct BridgeReport {
    pub role: String,
    pub transitions: u64,
    pub transition_bytes: u64,
    pub episodes: u64,
    pub heartbeats: u64,
    pub weights: u64,
    pub controls: u64,
    pub dropped_malformed: u64,
    pub dropped_unknown_actor: u64,
    pub dropped_wrong_run: u64,
    pub dropped_after_gap: u64,
    pub lost_in_flight: u64,
    pub forwarding_cpu_us: u64,
    /// The learner host's actor hosts (name, ids, whether heard from lately).
    #[serde(default)]
    pub hosts: Vec<HostReport>,
}

#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct HostReport {
    pub host: String,
    pub first_actor_id: u32,
    pub actors: u32,
    pub alive: bool,
}

impl BridgeStats {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    pub fn report(&self, role: &str, hosts: Vec<HostReport>) -> BridgeReport {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        BridgeReport {
            role: role.to_string(),
            transitions: get(&self.transitions),
            transition_bytes: get(&self.transition_bytes),
            episodes: get(&self.episodes),
            heartbeats: get(&self.heartbeats),
            weights: get(&self.weights),
            controls: get(&self.controls),
            dropped_malformed: get(&self.dropped_malformed),
            dropped_unknown_actor: get(&self.dropped_unknown_actor),
            dropped_wrong_run: get(&self.dropped_wrong_run),
            dropped_after_gap: get(&self.dropped_after_gap),
            lost_in_flight: get(&self.lost_in_flight),
            forwarding_cpu_us: get(&self.forwarding_cpu_us),
            hosts,
        }
    }
}

/// `<dir>/bridge.json`.
pub const REPORT_FILE: &str = "bridge.json";

pub fn write_report(dir: &Path, report: &BridgeReport) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(report).expect("a report serialises");
    himaq_common::run_dir::write_atomically(&dir.join(REPORT_FILE), text)
}

/// CPU time of the calling thread, microseconds.
pub fn thread_cpu_us() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to fill; CLOCK_THREAD_CPUTIME_ID always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000 + ts.tv_nsec as u64 / 1_000
}
