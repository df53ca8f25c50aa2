//! `himaq bench soak`: a door run for M minutes, sampling every process's
//! resident memory, open file descriptors and threads, and the machine's
//! iceoryx2 shared memory, every `--sample-every-s` seconds into `soak.csv`,
//! with a plot per quantity. It fails when any of them grows by more than 5%
//! from the first to the last quarter of the samples after warm-up (the first
//! tenth of the run), per process role (`learner`, `actor-<i>`, `launcher`), so
//! a process restarted by a kill is judged as its role. `--kill-actor-at` and
//! `--kill-learner-at` (minutes) `kill -9` one actor and the learner once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use himaq_common::plot::{LinePlot, Series};

use crate::cli::BenchSoakArgs;

/// Growth past this, first quarter to last, fails the benchmark.
const GROWTH_LIMIT: f64 = 0.05;
/// Counts (file descriptors, threads) must also grow by more than this many to
/// fail: 5% of a launcher's 30 descriptors is 1.5, and one file open for a
/// checkpoint write at the sampling instant is not a leak; a leak grows on.
const COUNT_SLACK: f64 = 3.0;

/// Whether `quantity` grew past the limit between the two quarters' means.
fn grew_too_much(quantity: &str, first: f64, last: f64) -> bool {
    let relative = last / first.max(1e-9) - 1.0 > GROWTH_LIMIT;
    match quantity {
        "fds" | "threads" => relative && last - first > COUNT_SLACK,
        _ => relative,
    }
}
/// The share of the run counted as warm-up (replay filling, allocators settling).
const WARMUP_SHARE: f64 = 0.1;
const QUANTITIES: [&str; 4] = ["rss_kb", "fds", "threads", "shm_kb"];

/// One process's figures at one sample.
struct ProcessSample {
    role: String,
    pid: i32,
    rss_kb: f64,
    fds: f64,
    threads: f64,
}

pub fn run(args: &BenchSoakArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.minutes > 0.0, "--minutes must be positive");
    anyhow::ensure!(
        args.sample_every_s >= 1.0,
        "--sample-every-s must be at least 1"
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let run_dir = args.out.join("run");
    anyhow::ensure!(
        !run_dir.exists(),
        "{} exists: pass another --out",
        run_dir.display()
    );
    let mut launcher = start_run(args, &run_dir)?;
    let csv_path = args.out.join("soak.csv");
    let mut csv = String::from("elapsed_s,role,pid,rss_kb,fds,threads,shm_kb\n");
    let (start, total) = (Instant::now(), Duration::from_secs_f64(args.minutes * 60.0));
    let (mut actor_killed, mut learner_killed) = (false, false);
    let mut next_sample = Instant::now();
    while start.elapsed() < total {
        if let Some(status) = launcher.try_wait()? {
            anyhow::bail!(
                "the run ended early ({status}); see {}",
                args.out.join("train.log").display()
            );
        }
        let minutes = start.elapsed().as_secs_f64() / 60.0;
        if !actor_killed && args.kill_actor_at.is_some_and(|at| minutes >= at) {
            actor_killed = kill_role(&run_dir, "himaq-actor", "--actor-id 0");
        }
        if !learner_killed && args.kill_learner_at.is_some_and(|at| minutes >= at) {
            learner_killed = kill_role(&run_dir, "himaq-learner", "");
        }
        if Instant::now() >= next_sample {
            let elapsed = start.elapsed().as_secs_f64();
            let shm_kb = shared_memory_kb();
            for p in sample_processes(&run_dir, launcher.id() as i32) {
                csv += &format!(
                    "{elapsed:.1},{},{},{},{},{},{shm_kb}\n",
                    p.role, p.pid, p.rss_kb, p.fds, p.threads
                );
            }
            himaq_common::run_dir::write_atomically(&csv_path, &csv)?;
            eprintln!(
                "soak {:.1}/{} min: {} samples",
                minutes,
                args.minutes,
                csv.lines().count() - 1
            );
            next_sample += Duration::from_secs_f64(args.sample_every_s);
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    stop_run(&mut launcher);
    let rows = parse_csv(&csv);
    write_plots(&args.out, &rows)?;
    let verdicts = judge(&rows, args.minutes * 60.0);
    let mut failed = false;
    println!(
        "growth from the first to the last quarter after warm-up (limit {:.0}%; for descriptors and threads also more than {COUNT_SLACK:.0}):",
        100.0 * GROWTH_LIMIT
    );
    for (role, quantity, first, last) in &verdicts {
        let growth = last / first.max(1e-9) - 1.0;
        let bad = grew_too_much(quantity, *first, *last);
        failed |= bad;
        println!(
            "  {role:<10} {quantity:<8} {first:>12.0} -> {last:>12.0}  {:+6.1}%{}",
            100.0 * growth,
            if bad { "  FAIL" } else { "" }
        );
    }
    println!(
        "samples in {}; plots in {}",
        csv_path.display(),
        args.out.display()
    );
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn start_run(args: &BenchSoakArgs, run_dir: &Path) -> anyhow::Result<std::process::Child> {
    let log = std::fs::File::create(args.out.join("train.log"))?;
    let mut command = Command::new(std::env::current_exe()?);
    command
        .args(["train", "--task", "door", "--steps", "1000000000"])
        .args(["--actors", &args.actors.to_string()])
        .arg("--out")
        .arg(run_dir);
    if let Some(pretrained) = &args.pretrained {
        command.arg("--pretrained").arg(pretrained);
    }
    for set in &args.set {
        command.args(["--set", set]);
    }
    command
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting the run")
}

fn stop_run(launcher: &mut std::process::Child) {
    // SAFETY: our own child.
    unsafe { libc::kill(launcher.id() as i32, libc::SIGINT) };
    let deadline = Instant::now() + Duration::from_secs(120);
    while launcher.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(200));
    }
    let _ = launcher.kill();
    let _ = launcher.wait();
}

/// `kill -9` of the run's process whose command line holds `program` and
/// `extra`; whether one was found.
fn kill_role(run_dir: &Path, program: &str, extra: &str) -> bool {
    let found = run_processes(run_dir)
        .into_iter()
        .find(|(_, cmdline)| cmdline.contains(program) && cmdline.contains(extra));
    if let Some((pid, _)) = found {
        eprintln!("soak: kill -9 of {program} {extra} (pid {pid})");
        // SAFETY: a pid of this run's processes.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    found.is_some()
}

/// (pid, command line) of every process whose command line names `run_dir`.
fn run_processes(run_dir: &Path) -> Vec<(i32, String)> {
    let needle = run_dir.display().to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<i32>().ok())
        .filter_map(|pid| {
            let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
            let cmdline = String::from_utf8_lossy(&raw).replace('\0', " ");
            cmdline.contains(&needle).then_some((pid, cmdline))
        })
        .collect()
}

fn role_of(cmdline: &str) -> Option<String> {
    if cmdline.contains("himaq-learner") {
        return Some("learner".into());
    }
    if cmdline.contains("himaq-actor") {
        let id = cmdline.split("--actor-id ").nth(1)?.split(' ').next()?;
        return Some(format!("actor-{id}"));
    }
    None
}

fn sample_processes(run_dir: &Path, launcher: i32) -> Vec<ProcessSample> {
    let mut pids: Vec<(i32, String)> = run_processes(run_dir)
        .into_iter()
        .filter_map(|(pid, cmdline)| Some((pid, role_of(&cmdline)?)))
        .collect();
    pids.push((launcher, "launcher".into()));
    pids.into_iter()
        .filter_map(|(pid, role)| {
            let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
            let field = |name: &str| -> Option<f64> {
                status
                    .lines()
                    .find(|l| l.starts_with(name))?
                    .split_whitespace()
                    .nth(1)?
                    .parse()
                    .ok()
            };
            let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as f64;
            Some(ProcessSample {
                role,
                pid,
                rss_kb: field("VmRSS:")?,
                fds,
                threads: field("Threads:")?,
            })
        })
        .collect()
}

/// The iceoryx2 shared memory on the machine (every run's: a soak runs alone),
/// as allocated, in KiB.
fn shared_memory_kb() -> f64 {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return 0.0;
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .filter_map(|e| e.metadata().ok())
        .map(|m| (m.blocks() * 512) as f64 / 1024.0)
        .sum()
}

/// role -> quantity -> (elapsed_s, value); shared memory under the role `shm`.
type Rows = BTreeMap<String, BTreeMap<&'static str, Vec<(f64, f64)>>>;

fn parse_csv(csv: &str) -> Rows {
    let mut rows: Rows = BTreeMap::new();
    let mut shm_seen = std::collections::BTreeSet::new();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 7 {
            continue;
        }
        let (Ok(t), role) = (f[0].parse::<f64>(), f[1].to_string()) else {
            continue;
        };
        let value = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
        let by_role = rows.entry(role).or_default();
        for (i, q) in QUANTITIES[..3].iter().enumerate() {
            by_role.entry(q).or_default().push((t, value(3 + i)));
        }
        if shm_seen.insert(f[0].to_string()) {
            rows.entry("shm".into())
                .or_default()
                .entry("shm_kb")
                .or_default()
                .push((t, value(6)));
        }
    }
    rows
}

/// (role, quantity, mean of the first quarter, mean of the last quarter) of the
/// samples after warm-up. A role's samples are summed per time (two processes of
/// one role at once, during a restart, count as one).
fn judge(rows: &Rows, run_s: f64) -> Vec<(String, &'static str, f64, f64)> {
    let mut verdicts = Vec::new();
    for (role, quantities) in rows {
        for (quantity, points) in quantities {
            let mut per_time: BTreeMap<i64, f64> = BTreeMap::new();
            for (t, v) in points.iter().filter(|(t, _)| *t >= WARMUP_SHARE * run_s) {
                *per_time.entry((*t * 10.0) as i64).or_default() += v;
            }
            let values: Vec<f64> = per_time.into_values().collect();
            let quarter = values.len() / 4;
            if quarter == 0 {
                continue;
            }
            let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
            verdicts.push((
                role.clone(),
                *quantity,
                mean(&values[..quarter]),
                mean(&values[values.len() - quarter..]),
            ));
        }
    }
    verdicts
}

fn write_plots(out: &Path, rows: &Rows) -> anyhow::Result<()> {
    for quantity in QUANTITIES {
        let series: Vec<Series> = rows
            .iter()
            .filter_map(|(role, q)| {
                Some(Series {
                    name: role.clone(),
                    points: q
                        .get(quantity)?
                        .iter()
                        .map(|&(t, v)| (t / 60.0, v))
                        .collect(),
                    band: Vec::new(),
                })
            })
            .collect();
        let plot = LinePlot {
            title: format!("soak: {quantity}"),
            x_label: "minutes".into(),
            y_label: quantity.into(),
            series,
            log_y: false,
        };
        let path: PathBuf = out.join(format!("soak-{quantity}.svg"));
        himaq_common::run_dir::write_atomically(&path, plot.to_svg())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::grew_too_much;

    #[test]
    fn small_counts_need_more_than_jitter_to_fail() {
        assert!(
            !grew_too_much("fds", 29.0, 31.0),
            "two descriptors are jitter"
        );
        assert!(grew_too_much("fds", 29.0, 40.0));
        assert!(grew_too_much("threads", 100.0, 110.0));
        assert!(grew_too_much("rss_kb", 100_000.0, 106_000.0));
        assert!(!grew_too_much("rss_kb", 100_000.0, 104_000.0));
    }
}
