//! `<run>/provenance.jsonl`: one line per sitting of a run (a new run, each
//! resume, each pretraining): when, which command, the git revision of the
//! binary, the machine and how fast it was then, so that archived results say
//! what produced them and where (a resumed run may have sat on several machines).

use std::io::Write;
use std::path::Path;

use himaq_common::Task;

/// The git revision this binary was built from (`-dirty` with local changes).
pub const GIT_REVISION: &str = env!("HIMAQ_GIT_REVISION");

/// Env steps of the speed probe: five door episodes, about half a second.
const PROBE_STEPS: usize = 1_000;

/// Appends this sitting's line to `<run_dir>/provenance.jsonl`; `assets` is the
/// run's `data.assets` (the speed probe's models).
pub fn record(run_dir: &Path, command: &str, assets: Option<&Path>) -> std::io::Result<()> {
    let line = serde_json::json!({
        "started": himaq_common::run_dir::timestamp(),
        "command": command,
        "git_revision": GIT_REVISION,
        "machine": machine(),
        "speed_probe": speed_probe(assets),
    });
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join("provenance.jsonl"))?;
    writeln!(file, "{line}")
}

/// What the machine is: CPU model, cores this process may use, memory, host
/// and kernel (from /proc; absent fields are null).
pub fn machine() -> serde_json::Value {
    let read = |path: &str| std::fs::read_to_string(path).ok();
    let field = |text: &Option<String>, key: &str| {
        text.as_ref()?
            .lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let cpuinfo = read("/proc/cpuinfo");
    let meminfo = read("/proc/meminfo");
    let memory_gib = field(&meminfo, "MemTotal")
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map(|kib| (kib / (1024.0 * 1024.0) * 10.0).round() / 10.0);
    serde_json::json!({
        "cpu": field(&cpuinfo, "model name"),
        "cores": std::thread::available_parallelism().map(|n| n.get()).ok(),
        "memory_gib": memory_gib,
        "host": read("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()),
        "kernel": read("/proc/sys/kernel/osrelease").map(|k| k.trim().to_string()),
    })
}

/// How fast this machine steps physics now, before the sitting's processes
/// start: door's env under fixed random actions on one core, as `himaq bench
/// env` times it. The CPU model ("AMD EPYC") does not tell hosts apart, and a
/// shared machine's speed moves by tens of percent between sittings, so the
/// wall-clock figures of two sittings compare only beside their probes. A probe
/// that cannot run says why instead of stopping the sitting.
fn speed_probe(assets: Option<&Path>) -> serde_json::Value {
    let measured = himaq_actor::assets::locate(assets)
        .map_err(|err| err.to_string())
        .and_then(|dir| {
            himaq_actor::bench::run(Task::Door, &dir, PROBE_STEPS, 1, false)
                .map_err(|err| err.to_string())
        });
    match measured {
        Ok(row) => serde_json::json!({
            "door_env_steps_per_s": row.env_steps_per_s.round(),
            "steps": PROBE_STEPS,
        }),
        Err(why) => serde_json::json!({ "error": why }),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_sitting_appends_one_line() {
        let dir = tempfile::tempdir().unwrap();
        super::record(dir.path(), "train", None).unwrap();
        super::record(dir.path(), "resume", None).unwrap();
        let text = std::fs::read_to_string(dir.path().join("provenance.jsonl")).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[1]["command"], "resume");
        assert!(lines[0]["git_revision"]
            .as_str()
            .is_some_and(|r| !r.is_empty()));
        assert!(lines[0]["machine"]["cores"].as_u64().is_some());
        for line in &lines {
            let probe = &line["speed_probe"];
            assert!(
                probe["door_env_steps_per_s"]
                    .as_f64()
                    .is_some_and(|r| r > 0.0),
                "{probe}"
            );
        }
    }

    #[test]
    fn a_probe_without_models_says_why() {
        let empty = tempfile::tempdir().unwrap();
        let probe = super::speed_probe(Some(empty.path()));
        assert!(
            probe["error"].as_str().is_some_and(|e| e.contains("lacks")),
            "{probe}"
        );
    }
}
