//! `<run>/provenance.jsonl`: one line per sitting of a run (a new run, each
//! resume, each pretraining): when, which command, the git revision of the
//! binary, and the machine, so that archived results say what produced them and
//! where (a resumed run may have sat on several machines).

use std::io::Write;
use std::path::Path;

/// The git revision this binary was built from (`-dirty` with local changes).
pub const GIT_REVISION: &str = env!("HIMAQ_GIT_REVISION");

/// Appends this sitting's line to `<run_dir>/provenance.jsonl`.
pub fn record(run_dir: &Path, command: &str) -> std::io::Result<()> {
    let line = serde_json::json!({
        "started": himaq_common::run_dir::timestamp(),
        "command": command,
        "git_revision": GIT_REVISION,
        "machine": machine(),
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

#[cfg(test)]
mod tests {
    #[test]
    fn a_sitting_appends_one_line() {
        let dir = tempfile::tempdir().unwrap();
        super::record(dir.path(), "train").unwrap();
        super::record(dir.path(), "resume").unwrap();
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
    }
}
