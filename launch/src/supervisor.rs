//! Starts, watches and stops the learner and actor processes, on a tokio
//! current-thread runtime (the iceoryx2 ports stay on that one thread).
//!
//! Every 20 ms the supervisor checks the learner's exit (the budget is spent; it
//! stopped on an error; or it crashed: restarted from its last checkpoint, see
//! [`LearnerSlot`]), each actor's exit (a crash: restart with backoff) and each
//! actor's heartbeats (silent past `runtime.heartbeat_timeout_ms`: killed, then
//! restarted); Ctrl-C or SIGTERM stops the run. Stopping sends STOP to the
//! actors, waits for them, then SIGTERMs the learner, which checkpoints.

use std::collections::VecDeque;
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{ExitCode, ExitStatus};
use std::time::{Duration, Instant};

use tokio::process::{Child, Command};
use tokio::signal::unix::{signal as unix_signal, SignalKind};

use anyhow::Context;
use himaq_common::config::TrainConfig;
use himaq_common::messages::Control;
use himaq_common::transport::{self, RunShape};

const TICK: Duration = Duration::from_millis(20);
/// How long stopped processes get before they are killed.
const ACTOR_GRACE: Duration = Duration::from_secs(5);
const LEARNER_GRACE: Duration = Duration::from_secs(60);

struct ActorSlot {
    id: u32,
    child: Option<Child>,
    generation: u64,
    restart_at: Option<Instant>,
    backoff: Duration,
    last_heartbeat: Instant,
    started: Instant,
    /// Stopped on purpose: not restarted.
    finished: bool,
}

fn run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("{:x}{:x}", std::process::id(), nanos & 0xffff_ffff)
}

/// Children die with the launcher (even after `kill -9` of it) and can be pinned.
fn child_command(program: &Path, core: Option<usize>) -> Command {
    let mut cmd = Command::new(program);
    cmd.kill_on_drop(true);
    // SAFETY: only async-signal-safe calls (prctl, sched_setaffinity) run between
    // fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if let Some(core) = core {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(core, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            }
            Ok(())
        });
    }
    cmd
}

fn terminate(child: &Child) {
    if let Some(pid) = child.id() {
        // SAFETY: kill on a pid we own; at worst it no longer exists.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    }
}

/// Waits for `child` to exit after a SIGTERM, killing it once `grace` is over.
async fn stop_with_grace(child: &mut Child, grace: Duration) -> Option<std::process::ExitStatus> {
    terminate(child);
    match tokio::time::timeout(grace, child.wait()).await {
        Ok(status) => status.ok(),
        Err(_) => {
            let _ = child.kill().await;
            child.wait().await.ok()
        }
    }
}

/// `<run>/runtime.json`: how to reach a live run (`himaq control` reads it).
pub const RUNTIME_FILE: &str = "runtime.json";

/// Runs a training run to its end. `resume_generation`: continue from the run's
/// checkpoint, actors starting at that generation (their episode ids go on past
/// every earlier one).
pub fn supervise(
    cfg: &TrainConfig,
    run_dir: &Path,
    resume_generation: Option<u64>,
) -> anyhow::Result<ExitCode> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(supervise_async(cfg, run_dir, resume_generation))
}

async fn supervise_async(
    cfg: &TrainConfig,
    run_dir: &Path,
    resume_generation: Option<u64>,
) -> anyhow::Result<ExitCode> {
    let (learner_bin, actor_bin) = binaries()?;
    let (mut interrupt, mut terminate_signal) = (
        unix_signal(SignalKind::interrupt())?,
        unix_signal(SignalKind::terminate())?,
    );
    let run_id = run_id();
    let shape = RunShape::for_run(cfg)?;
    let node = transport::node("launcher")?;
    let control = transport::ControlSender::new(&node, &run_id, &shape)?;
    himaq_common::run_dir::write_atomically(
        &run_dir.join(RUNTIME_FILE),
        serde_json::json!({ "run_id": run_id, "launcher_pid": std::process::id(), "actors": cfg.runtime.actors }).to_string(),
    )?;
    let health = transport::HeartbeatReceiver::new(&node, &run_id, &shape)?;

    let mut learner = LearnerSlot {
        binary: learner_bin,
        run_dir,
        run_id: &run_id,
        child: None,
        restart_at: None,
        backoff: LEARNER_FIRST_BACKOFF,
        restarts: VecDeque::new(),
        per_hour: cfg.runtime.learner_restarts_per_hour,
    };
    learner.spawn(resume_generation.is_some())?;
    let mut actors = ActorPool::new(cfg, actor_bin, run_dir, &run_id);
    actors.start(0..cfg.runtime.actors as u32, resume_generation.unwrap_or(0))?;
    // Actors on other hosts reach the run through this host's bridge.
    let mut bridge = match &cfg.cluster.listen {
        Some(_) => Some(spawn_learner_bridge(run_dir, &run_id)?),
        None => None,
    };

    let mut tick = tokio::time::interval(TICK);
    let learner_status = loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = interrupt.recv() => { tracing::info!("Ctrl-C: stopping the run"); break None; }
            _ = terminate_signal.recv() => { tracing::info!("SIGTERM: stopping the run"); break None; }
        }
        actors.take_heartbeats(&health)?;
        if let Some(status) = learner.poll(&node, &control)? {
            break Some(status);
        }
        if let Some(status) = bridge.as_mut().map(Child::try_wait).transpose()?.flatten() {
            tracing::error!("the bridge to other hosts stopped ({status}): their actors are cut off; training goes on with this host's");
            bridge = None;
        }
        if actors.slots.iter().all(|slot| slot.finished) {
            tracing::info!("every actor stopped: stopping the run");
            break None;
        }
        actors.restart_the_failed().await?;
    };

    // Stop: actors first, then the learner (which checkpoints).
    let _ = control.send(Control {
        command: Control::STOP,
        target: Control::ALL_ACTORS,
        ..Default::default()
    });
    for slot in &mut actors.slots {
        if let Some(child) = slot.child.as_mut() {
            stop_with_grace(child, ACTOR_GRACE).await;
        }
    }
    // The bridge tells the other hosts the run is over as it stops.
    if let Some(child) = bridge.as_mut() {
        stop_with_grace(child, ACTOR_GRACE).await;
    }
    // None: stopped while a crashed learner waited for its restart.
    let learner_status = match (learner_status, learner.child.as_mut()) {
        (Some(status), _) => Some(status),
        (None, Some(child)) => Some(
            stop_with_grace(child, LEARNER_GRACE)
                .await
                .context("waiting for the learner")?,
        ),
        (None, None) => None,
    };
    drop((control, health));
    node.try_cleanup_dead_nodes();
    drop(node);
    match learner_status {
        Some(status) if status.success() => {
            tracing::info!("run finished cleanly");
            Ok(ExitCode::SUCCESS)
        }
        Some(status) => {
            tracing::error!("the learner failed ({status})");
            Ok(ExitCode::FAILURE)
        }
        None => {
            tracing::warn!(
                "stopped while the learner was down: the run resumes from its last checkpoint"
            );
            Ok(ExitCode::FAILURE)
        }
    }
}

/// The first wait before a crashed learner is restarted; it doubles per restart.
const LEARNER_FIRST_BACKOFF: Duration = Duration::from_secs(1);
const LEARNER_MAX_BACKOFF: Duration = Duration::from_secs(30);
/// Rust's exit code after a panic.
const PANIC_EXIT_CODE: i32 = 101;

/// The learner process. When it crashes (killed by a signal, or a panic) it is
/// restarted from its last complete checkpoint (`--resume`; from scratch when it
/// had written none), after a backoff that doubles from 1 s to 30 s, at most
/// `runtime.learner_restarts_per_hour` times in any hour; past that the run
/// stops, resumable. An error the learner exits with on purpose (it logged why:
/// bad data, a diverged run) is not retried. Meanwhile the actors are paused
/// (the new learner resumes them once it is subscribed). What the checkpoint
/// holds is kept: networks, optimisers, the replay, the counters, the
/// evaluation history. What came after it is dropped: the transitions the dead
/// learner received since (and any in flight), its updates, its evaluation
/// round in progress. The counters go on from the checkpoint, so the dropped
/// decisions are made again and nothing is counted twice.
struct LearnerSlot<'a> {
    binary: std::path::PathBuf,
    run_dir: &'a Path,
    run_id: &'a str,
    child: Option<Child>,
    restart_at: Option<Instant>,
    backoff: Duration,
    /// When each restart of the last hour happened.
    restarts: VecDeque<Instant>,
    per_hour: u32,
}

impl LearnerSlot<'_> {
    fn spawn(&mut self, resume: bool) -> anyhow::Result<()> {
        let mut command = child_command(&self.binary, None);
        command
            .arg("--run-dir")
            .arg(self.run_dir)
            .args(["--run-id", self.run_id]);
        if resume {
            command.arg("--resume");
        }
        let child = command.spawn().context("starting the learner")?;
        tracing::info!(pid = child.id().unwrap_or(0), resume, "learner started");
        self.child = Some(child);
        Ok(())
    }

    /// The status the run ends with, once it must end; restarts a crashed
    /// learner when it may.
    fn poll(
        &mut self,
        node: &transport::IpcNode,
        control: &transport::ControlSender,
    ) -> anyhow::Result<Option<ExitStatus>> {
        if self.restart_at.is_some_and(|at| Instant::now() >= at) {
            self.restart_at = None;
            // A damaged checkpoint makes the new learner fail, saying why, rather
            // than start the run over.
            let resume = himaq_learner::checkpoint::exists(&self.run_dir.join("checkpoints"));
            self.spawn(resume)?;
            return Ok(None);
        }
        let Some(status) = self
            .child
            .as_mut()
            .map(Child::try_wait)
            .transpose()?
            .flatten()
        else {
            return Ok(None);
        };
        self.child = None;
        let crashed = status.signal().is_some() || status.code() == Some(PANIC_EXIT_CODE);
        if status.success() || !crashed {
            return Ok(Some(status));
        }
        let hour_ago = Instant::now() - Duration::from_secs(3600);
        self.restarts.retain(|&at| at > hour_ago);
        if self.restarts.len() >= self.per_hour as usize {
            tracing::error!(
                "the learner crashed ({status}) after {} restarts within the hour (runtime.learner_restarts_per_hour = {}): stopping the run; `himaq train --resume {}` goes on from its last checkpoint",
                self.restarts.len(),
                self.per_hour,
                self.run_dir.display()
            );
            return Ok(Some(status));
        }
        // Its iceoryx2 ports die with it: clean them so the actors' publishers
        // stop counting it as a subscriber; the actors wait for the next one.
        node.try_cleanup_dead_nodes();
        control.send(Control {
            command: Control::PAUSE,
            target: Control::ALL_ACTORS,
            ..Default::default()
        })?;
        self.restarts.push_back(Instant::now());
        tracing::error!(
            "the learner crashed ({status}): restarting it from its last checkpoint in {:?} (restart {} of at most {} an hour); the actors wait for it",
            self.backoff,
            self.restarts.len(),
            self.per_hour
        );
        self.restart_at = Some(Instant::now() + self.backoff);
        self.backoff = (self.backoff * 2).min(LEARNER_MAX_BACKOFF);
        Ok(None)
    }
}

/// The learner and actor binaries, beside this one.
fn binaries() -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf)> {
    let bin_dir = std::env::current_exe()?
        .parent()
        .context("binary folder")?
        .to_path_buf();
    let (learner_bin, actor_bin) = (bin_dir.join("himaq-learner"), bin_dir.join("himaq-actor"));
    for bin in [&learner_bin, &actor_bin] {
        anyhow::ensure!(
            bin.is_file(),
            "{} is missing: build the workspace (cargo build --release --workspace --bins)",
            bin.display()
        );
    }
    Ok((learner_bin, actor_bin))
}

/// The bridge binary, beside this one.
pub fn bridge_binary() -> anyhow::Result<std::path::PathBuf> {
    let bin = std::env::current_exe()?
        .parent()
        .context("binary folder")?
        .join("himaq-bridge");
    anyhow::ensure!(
        bin.is_file(),
        "{} is missing: build the workspace (cargo build --release --workspace --bins)",
        bin.display()
    );
    Ok(bin)
}

fn spawn_learner_bridge(run_dir: &Path, run_id: &str) -> anyhow::Result<Child> {
    let child = child_command(&bridge_binary()?, None)
        .arg("learner")
        .arg("--run-dir")
        .arg(run_dir)
        .args(["--run-id", run_id])
        .spawn()
        .context("starting the bridge to other hosts")?;
    tracing::info!(
        pid = child.id().unwrap_or(0),
        "bridge to other hosts started"
    );
    Ok(child)
}

/// `himaq actors`: this host's share of a run on another host. The bridge
/// (started with `bridge_args`) joins the run and lays out `run_dir`; the
/// actors it was given are then started, watched and restarted as `himaq
/// train` does, until the bridge ends (the run is over, or the learner host
/// was lost) or Ctrl-C.
pub fn supervise_actor_host(
    bridge_args: &[std::ffi::OsString],
    run_dir: &Path,
) -> anyhow::Result<ExitCode> {
    use himaq_bridge::actor_host::{Joined, JOINED_FILE};
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(async move {
            let (_, actor_bin) = binaries()?;
            let (mut interrupt, mut terminate_signal) = (
                unix_signal(SignalKind::interrupt())?,
                unix_signal(SignalKind::terminate())?,
            );
            let joined_file = run_dir.join(JOINED_FILE);
            let _ = std::fs::remove_file(&joined_file);
            let mut bridge = child_command(&bridge_binary()?, None)
                .args(bridge_args)
                .spawn()
                .context("starting the bridge")?;
            // Joined once the bridge has written the run folder.
            while !joined_file.is_file() {
                if let Some(status) = bridge.try_wait()? {
                    anyhow::bail!("could not join the run ({status}): see the bridge's error above");
                }
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_millis(50)) => {}
                    _ = interrupt.recv() => { stop_with_grace(&mut bridge, ACTOR_GRACE).await; return Ok(ExitCode::FAILURE); }
                }
            }
            let joined: Joined = serde_json::from_str(&std::fs::read_to_string(&joined_file)?)
                .with_context(|| format!("reading {}", joined_file.display()))?;
            let cfg: &TrainConfig =
                &himaq_common::config::resolve(Some(&run_dir.join("config.toml")), &[])?;
            let shape = RunShape::for_run(cfg)?;
            let node = transport::node("actor-host")?;
            let health = transport::HeartbeatReceiver::new(&node, &joined.run_id, &shape)?;
            let mut actors = ActorPool::new(cfg, actor_bin, run_dir, &joined.run_id);
            let first = joined.first_actor_id;
            actors.start(first..first + joined.actors, joined.generation)?;
            let mut tick = tokio::time::interval(TICK);
            let bridge_status = loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = interrupt.recv() => { tracing::info!("Ctrl-C: stopping this host's actors"); break None; }
                    _ = terminate_signal.recv() => { tracing::info!("SIGTERM: stopping this host's actors"); break None; }
                }
                actors.take_heartbeats(&health)?;
                if let Some(status) = bridge.try_wait()? {
                    break Some(status);
                }
                actors.restart_the_failed().await?;
            };
            for slot in &mut actors.slots {
                if let Some(child) = slot.child.as_mut() {
                    stop_with_grace(child, ACTOR_GRACE).await;
                }
            }
            let status = match bridge_status {
                Some(status) => status,
                None => stop_with_grace(&mut bridge, ACTOR_GRACE)
                    .await
                    .context("waiting for the bridge")?,
            };
            drop(health);
            node.try_cleanup_dead_nodes();
            match status.code() {
                Some(0) => {
                    tracing::info!("this host's share of the run is over");
                    Ok(ExitCode::SUCCESS)
                }
                Some(3) => {
                    tracing::error!("the learner host was lost: this host's actors stopped");
                    Ok(ExitCode::FAILURE)
                }
                _ => {
                    tracing::error!("the bridge failed ({status})");
                    Ok(ExitCode::FAILURE)
                }
            }
        })
}

/// The run's actor processes, one slot per actor id.
struct ActorPool<'a> {
    launch: ActorLaunch<'a>,
    timeout: Duration,
    startup_grace: Duration,
    slots: Vec<ActorSlot>,
}

/// What starting an actor process takes.
struct ActorLaunch<'a> {
    cfg: &'a TrainConfig,
    binary: std::path::PathBuf,
    run_dir: &'a Path,
    run_id: &'a str,
    cores: usize,
}

impl ActorLaunch<'_> {
    fn spawn(&self, slot: &mut ActorSlot) -> anyhow::Result<()> {
        let core = self
            .cfg
            .runtime
            .pin_cores
            .then_some(slot.id as usize % self.cores);
        let child = child_command(&self.binary, core)
            .arg("--run-dir")
            .arg(self.run_dir)
            .args([
                "--run-id",
                self.run_id,
                "--actor-id",
                &slot.id.to_string(),
                "--generation",
                &slot.generation.to_string(),
            ])
            .spawn()
            .with_context(|| format!("starting actor {}", slot.id))?;
        tracing::info!(
            actor = slot.id,
            generation = slot.generation,
            pid = child.id().unwrap_or(0),
            "actor started"
        );
        slot.child = Some(child);
        slot.started = Instant::now();
        slot.last_heartbeat = Instant::now();
        Ok(())
    }
}

impl<'a> ActorPool<'a> {
    fn new(
        cfg: &'a TrainConfig,
        binary: std::path::PathBuf,
        run_dir: &'a Path,
        run_id: &'a str,
    ) -> Self {
        Self {
            launch: ActorLaunch {
                cfg,
                binary,
                run_dir,
                run_id,
                cores: std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1),
            },
            timeout: Duration::from_millis(cfg.runtime.heartbeat_timeout_ms),
            // A starting actor loads MuJoCo and its networks before its first heartbeat.
            startup_grace: Duration::from_millis(cfg.runtime.heartbeat_timeout_ms)
                .max(Duration::from_secs(20)),
            slots: Vec::new(),
        }
    }

    /// One actor per id, all of `generation`.
    fn start(&mut self, ids: std::ops::Range<u32>, generation: u64) -> anyhow::Result<()> {
        for id in ids {
            let mut slot = ActorSlot {
                id,
                child: None,
                generation,
                restart_at: None,
                backoff: Duration::from_millis(500),
                last_heartbeat: Instant::now(),
                started: Instant::now(),
                finished: false,
            };
            self.launch.spawn(&mut slot)?;
            self.slots.push(slot);
        }
        Ok(())
    }

    /// Heartbeats from the actors' current processes (a dead predecessor's
    /// late ones do not count).
    fn take_heartbeats(&mut self, health: &transport::HeartbeatReceiver) -> anyhow::Result<()> {
        while let Some(beat) = health.try_recv()? {
            if let Some(slot) = self.slots.iter_mut().find(|s| s.id == beat.actor_id) {
                if slot
                    .child
                    .as_ref()
                    .is_some_and(|c| c.id() == Some(beat.pid))
                {
                    slot.last_heartbeat = Instant::now();
                }
            }
        }
        Ok(())
    }

    /// A crashed actor, or one silent past the heartbeat timeout (killed), is
    /// restarted as the slot's next generation after a backoff that doubles up
    /// to 10 s and resets after a minute of running; a clean exit is an actor
    /// told to stop (`himaq control RUN stop`) and is not restarted.
    async fn restart_the_failed(&mut self) -> anyhow::Result<()> {
        for slot in &mut self.slots {
            let exited = match slot.child.as_mut() {
                Some(child) => child.try_wait()?,
                None => None,
            };
            if exited.is_some_and(|status| status.success()) {
                tracing::info!(actor = slot.id, "actor stopped");
                slot.child = None;
                slot.finished = true;
                continue;
            }
            let silent = slot.child.is_some()
                && slot.last_heartbeat.elapsed() > self.timeout
                && slot.started.elapsed() > self.startup_grace;
            if let Some(status) = exited {
                tracing::warn!(
                    actor = slot.id,
                    "actor exited ({status}); restarting in {:?}",
                    slot.backoff
                );
            } else if silent {
                tracing::warn!(
                    actor = slot.id,
                    "no heartbeat for {:?}: killing and restarting",
                    slot.last_heartbeat.elapsed()
                );
                if let Some(mut child) = slot.child.take() {
                    let _ = child.kill().await;
                }
            } else {
                if slot.restart_at.is_some_and(|at| Instant::now() >= at) {
                    slot.restart_at = None;
                    slot.generation += 1;
                    self.launch.spawn(slot)?;
                } else if slot.child.is_some() && slot.started.elapsed() > Duration::from_secs(60) {
                    slot.backoff = Duration::from_millis(500);
                }
                continue;
            }
            slot.child = None;
            slot.restart_at = Some(Instant::now() + slot.backoff);
            slot.backoff = (slot.backoff * 2).min(Duration::from_secs(10));
        }
        Ok(())
    }
}
