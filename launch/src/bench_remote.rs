//! `himaq bench transport --remote`: the bridge between hosts next to local
//! shared memory, measured side by side in one run.
//!
//! Two "hosts" on this machine: iceoryx2 prefixes A (the learner's) and B (an
//! actor host's), joined by the two real bridge processes over Zenoh on the
//! loopback address, authenticated as in a run. This process stands on both: it
//! publishes transitions on B and drains them on A, and publishes weights on A
//! and takes them on B. The same measurements on A alone are the local figures.
//!
//! - transitions/s and MB/s, a producer sending as fast as backpressure lets it;
//! - the bridges' CPU (both processes, Zenoh's threads included) per transition,
//!   next to the CPU one actor spends stepping door for one macro transition;
//! - weight broadcast latency, publish on A -> taken on B, p50 and p99.

use std::path::Path;
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use anyhow::Context;
use himaq_bridge::actor_host::{Joined, JOINED_FILE};
use himaq_common::codebook::{CodebookMeta, CodebookShape, MacroVqVae};
use himaq_common::config::{self, CodebookSection, TrainConfig};
use himaq_common::messages::{EpisodeId, Transition, TransitionFlags};
use himaq_common::transport::{self, RunShape};
use himaq_common::Task;
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct RemoteReport {
    pub transition_bytes: usize,
    pub local_transitions_per_s: f64,
    pub local_mb_per_s: f64,
    pub remote_transitions_per_s: f64,
    pub remote_mb_per_s: f64,
    /// Both bridge processes' CPU per forwarded transition.
    pub bridge_cpu_us_per_transition: f64,
    /// One actor's CPU per macro transition of door (H env steps and its policy).
    pub env_cpu_us_per_transition: f64,
    pub bridge_over_env: f64,
    pub weights_bytes: usize,
    pub local_weights_p50_us: f64,
    pub local_weights_p99_us: f64,
    pub remote_weights_p50_us: f64,
    pub remote_weights_p99_us: f64,
}

const PREFIX_A: &str = "iox2_bench_a_";
const PREFIX_B: &str = "iox2_bench_b_";

/// The two bridge processes of a run on hosts A and B; killed on drop.
struct Bridges {
    learner: Child,
    actors: Child,
    shape: RunShape,
    run_id: String,
    first_actor_id: u32,
    _dir: tempfile::TempDir,
}

impl Drop for Bridges {
    fn drop(&mut self) {
        for child in [&mut self.learner, &mut self.actors] {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn bridge_command(prefix: &str) -> anyhow::Result<Command> {
    let mut command = Command::new(crate::supervisor::bridge_binary()?);
    command.env(transport::IPC_PREFIX_ENV, prefix);
    Ok(command)
}

impl Bridges {
    /// A run folder on A (a random codebook, a 1.2 MB policy), both bridges
    /// started, B joined.
    fn start() -> anyhow::Result<Self> {
        let dir = tempfile::tempdir()?;
        let cfg = bench_config(dir.path())?;
        let run_id = format!("benchremote{:x}", std::process::id());
        let run_dir = dir.path().join("run");
        std::fs::create_dir_all(&run_dir)?;
        std::fs::write(run_dir.join("config.toml"), config::to_toml(&cfg))?;
        let endpoint = cfg.cluster.listen.clone().expect("set above");
        let learner = bridge_command(PREFIX_A)?
            .args(["learner", "--run-dir"])
            .arg(&run_dir)
            .args(["--run-id", &run_id])
            .spawn()?;
        let remote = dir.path().join("remote");
        let actors = bridge_command(PREFIX_B)?
            .args(["actors", "--connect", &endpoint, "--run", &run_id])
            .args(["--actors", "1", "--host", "bench", "--secret-file"])
            .arg(dir.path().join("secret"))
            .arg("--out")
            .arg(&remote)
            .spawn()?;
        let mut bridges = Self {
            learner,
            actors,
            shape: RunShape::for_run(&cfg)?,
            run_id,
            first_actor_id: 0,
            _dir: dir,
        };
        let joined_file = remote.join(JOINED_FILE);
        let started = Instant::now();
        while !joined_file.is_file() {
            anyhow::ensure!(
                bridges.actors.try_wait()?.is_none() && started.elapsed() < Duration::from_secs(60),
                "the actor host's bridge did not join (see its error above)"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let joined: Joined = serde_json::from_str(&std::fs::read_to_string(&joined_file)?)?;
        bridges.first_actor_id = joined.first_actor_id;
        Ok(bridges)
    }

    /// CPU seconds both bridge processes have used.
    fn cpu_s(&self) -> anyhow::Result<f64> {
        Ok(process_cpu_s(self.learner.id())? + process_cpu_s(self.actors.id())?)
    }
}

fn bench_config(dir: &Path) -> anyhow::Result<TrainConfig> {
    let task = Task::Door;
    let pretrained = dir.join("codebook");
    let checkpoints = pretrained.join("checkpoints");
    std::fs::create_dir_all(&checkpoints)?;
    let shape = CodebookShape::new(task.obs_dim(), task.act_dim(), &CodebookSection::default());
    MacroVqVae::new(shape.clone(), tch::Device::Cpu)
        .save(&checkpoints, &CodebookMeta::describe("door", 1, 0, &shape))?;
    let secret = dir.join("secret");
    std::fs::write(&secret, format!("bench:{:032x}\n", rand::random::<u128>()))?;
    std::fs::set_permissions(&secret, std::os::unix::fs::PermissionsExt::from_mode(0o600))?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let mut cfg = TrainConfig::default();
    cfg.train.pretrained = Some(pretrained);
    // 512 hidden units: a policy of about 1.2 MB, the size the aim names.
    cfg.train.hidden_dim = 512;
    cfg.runtime.actors = 1;
    cfg.cluster.listen = Some(format!("tcp/127.0.0.1:{port}"));
    cfg.cluster.secret_file = Some(secret);
    Ok(cfg)
}

/// utime + stime of process `pid`, seconds.
fn process_cpu_s(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .with_context(|| format!("process {pid} is gone"))?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let fields: Vec<&str> = stat[stat.rfind(')').context("/proc stat")? + 2..]
        .split(' ')
        .collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    // SAFETY: sysconf has no preconditions.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Ok(ticks / per_s)
}

/// One episode's transitions in order from `actor`, as an actor makes them.
fn transition(shape: &RunShape, actor: u32, n: u64) -> Transition {
    let (episode, step) = (n / 200, (n % 200) as u32);
    Transition {
        actor_id: actor,
        episode_id: EpisodeId::new(actor, 0, episode).0,
        step,
        code: 3,
        policy_version: 0,
        reward: 0.25,
        flags: TransitionFlags::default(),
        executed: shape.horizon as u32,
        horizon: shape.horizon as u32,
        state: vec![0.5; shape.obs_dim],
        next_state: vec![0.25; shape.obs_dim],
        actions: vec![0.1; shape.horizon * shape.act_dim],
    }
}

/// Transitions/s from a producer on `from` to a consumer on `to`, over
/// `seconds` after a warm-up; with `cpu`, the CPU seconds it reads over the
/// same window.
fn throughput(
    (from, to): (&str, &str),
    run_id: &str,
    shape: RunShape,
    actor: u32,
    seconds: f64,
    cpu: Option<&dyn Fn() -> anyhow::Result<f64>>,
) -> anyhow::Result<(f64, f64)> {
    let stop = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let consumer = {
        let (to, run_id, stop, received) = (
            to.to_string(),
            run_id.to_string(),
            stop.clone(),
            received.clone(),
        );
        std::thread::spawn(move || -> anyhow::Result<()> {
            let node = transport::node_with_prefix("bench-consumer", Some(&to))?;
            let receiver = transport::TransitionReceiver::new(&node, &run_id, &shape)?;
            while !stop.load(Ordering::Relaxed) {
                match receiver.try_recv()? {
                    Some(t) => {
                        t?;
                        received.fetch_add(1, Ordering::Relaxed);
                    }
                    None => std::thread::sleep(Duration::from_micros(50)),
                }
            }
            Ok(())
        })
    };
    let stop_producer = Arc::new(AtomicBool::new(false));
    let producer = {
        let (from, run_id, stop) = (from.to_string(), run_id.to_string(), stop_producer.clone());
        std::thread::spawn(move || -> anyhow::Result<()> {
            let node = transport::node_with_prefix("bench-producer", Some(&from))?;
            let sender = transport::TransitionSender::new(&node, &run_id, &shape, stop.clone())?;
            let mut n = 0;
            while !stop.load(Ordering::Relaxed) {
                if sender.send(&transition(&shape, actor, n)).is_err() {
                    break; // stopping
                }
                n += 1;
            }
            Ok(())
        })
    };
    std::thread::sleep(Duration::from_secs(1)); // connections, then a steady flow
    let (count0, cpu0, t0) = (
        received.load(Ordering::Relaxed),
        cpu.map(|f| f()).transpose()?,
        Instant::now(),
    );
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (count1, cpu1, elapsed) = (
        received.load(Ordering::Relaxed),
        cpu.map(|f| f()).transpose()?,
        t0.elapsed().as_secs_f64(),
    );
    // The producer first; the consumer then drains what is still in flight,
    // so that no bridge is left holding transitions nobody takes.
    stop_producer.store(true, Ordering::Relaxed);
    producer.join().expect("producer")?;
    let mut last = received.load(Ordering::Relaxed);
    loop {
        std::thread::sleep(Duration::from_millis(300));
        let now = received.load(Ordering::Relaxed);
        if now == last {
            break;
        }
        last = now;
    }
    stop.store(true, Ordering::Relaxed);
    consumer.join().expect("consumer")?;
    let moved = (count1 - count0) as f64;
    anyhow::ensure!(moved > 0.0, "no transition arrived from {from} on {to}");
    let cpu_per = match (cpu0, cpu1) {
        (Some(a), Some(b)) => (b - a) * 1e6 / moved,
        _ => 0.0,
    };
    Ok((moved / elapsed, cpu_per))
}

/// Latencies (us, sorted) of `samples` weight broadcasts published on `from`
/// and taken on `to`, one every 20 ms.
fn weights_latency(
    (from, to): (&str, &str),
    run_id: &str,
    shape: RunShape,
    samples: u64,
) -> anyhow::Result<Vec<f64>> {
    let epoch = Instant::now();
    let sent_at = Arc::new((0..=samples).map(|_| AtomicU64::new(0)).collect::<Vec<_>>());
    let ready = Arc::new(Barrier::new(2));
    let receiver = {
        let (to, run_id, sent_at, ready) = (
            to.to_string(),
            run_id.to_string(),
            sent_at.clone(),
            ready.clone(),
        );
        std::thread::spawn(move || -> anyhow::Result<Vec<f64>> {
            let node = transport::node_with_prefix("bench-weights-actor", Some(&to))?;
            let mut weights = transport::WeightsReceiver::new(&node, &run_id, &shape)?;
            ready.wait();
            let mut latencies = Vec::new();
            let deadline = Instant::now() + Duration::from_secs(samples / 25 + 30);
            while (latencies.len() as u64) < samples * 9 / 10 && Instant::now() < deadline {
                match weights.try_latest()? {
                    Some(w) if w.version <= samples => {
                        let now = epoch.elapsed().as_nanos() as u64;
                        let sent = sent_at[w.version as usize].load(Ordering::Acquire);
                        latencies.push((now - sent) as f64 / 1e3);
                        if w.version == samples {
                            break;
                        }
                    }
                    _ => std::hint::spin_loop(),
                }
            }
            Ok(latencies)
        })
    };
    let node = transport::node_with_prefix("bench-weights-learner", Some(from))?;
    let sender = transport::WeightsSender::new(&node, run_id, &shape)?;
    let params = vec![0.5f32; shape.policy_params];
    ready.wait();
    std::thread::sleep(Duration::from_millis(500));
    for version in 1..=samples {
        sent_at[version as usize].store(epoch.elapsed().as_nanos() as u64, Ordering::Release);
        sender.send(version, &params)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut latencies = receiver.join().expect("receiver")?;
    anyhow::ensure!(
        !latencies.is_empty(),
        "no weights arrived from {from} on {to}"
    );
    latencies.sort_by(f64::total_cmp);
    Ok(latencies)
}

/// One actor's CPU per macro transition of door, on this thread.
fn env_cpu_us_per_transition(steps: u64) -> anyhow::Result<f64> {
    let mut actor = crate::bench_transport::make_actor(0)?;
    actor.start_generation(0);
    let before = himaq_bridge::stats::thread_cpu_us();
    for _ in 0..steps {
        actor.step(false, true)?;
    }
    Ok((himaq_bridge::stats::thread_cpu_us() - before) as f64 / steps as f64)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

pub fn run(seconds: f64) -> anyhow::Result<RemoteReport> {
    tch::set_num_threads(1);
    let bridges = Bridges::start()?;
    let shape = bridges.shape;
    let local_run = format!("benchlocal{:x}", std::process::id());
    let actor = bridges.first_actor_id;
    let (local_tps, _) = throughput(
        (PREFIX_A, PREFIX_A),
        &local_run,
        shape,
        actor,
        seconds,
        None,
    )?;
    let cpu = || bridges.cpu_s();
    let (remote_tps, bridge_cpu) = throughput(
        (PREFIX_B, PREFIX_A),
        &bridges.run_id,
        shape,
        actor,
        seconds,
        Some(&cpu),
    )?;
    let local_weights = weights_latency((PREFIX_A, PREFIX_A), &local_run, shape, 200)?;
    let remote_weights = weights_latency((PREFIX_A, PREFIX_B), &bridges.run_id, shape, 200)?;
    let env_cpu = env_cpu_us_per_transition(300)?;
    let bytes = Transition::wire_len(shape.obs_dim, shape.horizon, shape.act_dim);
    Ok(RemoteReport {
        transition_bytes: bytes,
        local_transitions_per_s: local_tps,
        local_mb_per_s: local_tps * bytes as f64 / 1e6,
        remote_transitions_per_s: remote_tps,
        remote_mb_per_s: remote_tps * bytes as f64 / 1e6,
        bridge_cpu_us_per_transition: bridge_cpu,
        env_cpu_us_per_transition: env_cpu,
        bridge_over_env: bridge_cpu / env_cpu,
        weights_bytes: himaq_common::messages::Weights::wire_len(shape.policy_params),
        local_weights_p50_us: percentile(&local_weights, 0.5),
        local_weights_p99_us: percentile(&local_weights, 0.99),
        remote_weights_p50_us: percentile(&remote_weights, 0.5),
        remote_weights_p99_us: percentile(&remote_weights, 0.99),
    })
}

/// The report as a person reads it.
pub fn print(r: &RemoteReport) {
    println!(
        "transitions ({} bytes each; producer -> consumer as fast as backpressure allows):",
        r.transition_bytes
    );
    println!(
        "  local shared memory {:.0}/s ({:.1} MB/s); across the bridge (Zenoh, loopback) {:.0}/s ({:.1} MB/s): {:.2}x",
        r.local_transitions_per_s, r.local_mb_per_s, r.remote_transitions_per_s, r.remote_mb_per_s,
        r.remote_transitions_per_s / r.local_transitions_per_s
    );
    println!(
        "  bridge CPU (both hosts' bridge processes) {:.1} us per transition; stepping door {:.0} us per macro transition: {:.1}% (target < 5%)",
        r.bridge_cpu_us_per_transition, r.env_cpu_us_per_transition, 100.0 * r.bridge_over_env
    );
    println!(
        "weight broadcast ({:.2} MB, publish -> taken by an actor), 200 samples:",
        r.weights_bytes as f64 / 1e6
    );
    println!(
        "  local p50 {:.0} us, p99 {:.0} us; remote p50 {:.0} us, p99 {:.0} us (target remote p99 < 5000 us)",
        r.local_weights_p50_us, r.local_weights_p99_us, r.remote_weights_p50_us, r.remote_weights_p99_us
    );
}
