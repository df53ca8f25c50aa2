//! The learner process's loop. Top to bottom: resume from the checkpoint if asked;
//! run the algorithm's offline updates (IQL); then receive macro transitions from
//! every actor, check them (checksums, per-actor order), keep online replay, run
//! the algorithm's updates at its UTD ratio once the warm-up is over (the first
//! weights it publishes end the actors' random warm-up), broadcast weights every
//! `runtime.publish_weights_every` updates, ask the actors for evaluation rounds
//! and keep the best policy, write metrics and plots, and checkpoint every
//! `train.checkpoint_every_minutes` and on stop.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use himaq_common::config::{Algorithm as AlgorithmName, TrainConfig};
use himaq_common::messages::{Control, EpisodeId, EpisodeSummary};
use himaq_common::run_dir::{self, MetricsLog};
use himaq_common::transport::{self, RunShape, TransportError};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::algos::{Algorithm, Data};
use crate::checkpoint::{self, CheckpointError, LoopState, RngState};
use crate::evaluation::{self, Round};
use crate::replay::Replay;

mod stats;
mod stream;
mod value_watch;

use stats::{check_finite, format_duration, short, Interval, StatMeans};
use stream::{check_order, ActorStream};
use value_watch::ValueWatch;

/// Why the learner loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("writing the run folder: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("restoring the checkpoint: {0}")]
    Restore(#[from] tch::TchError),
    #[error("restoring the checkpoint's RNG position: {0}")]
    RngState(#[from] std::num::ParseIntError),
    #[error("the {what} update produced a non-finite {name} ({value}) at update {update}: stopping with the last checkpoint intact")]
    Diverged {
        what: &'static str,
        name: &'static str,
        value: f64,
        update: u64,
    },
    #[error("{0}")]
    NoData(String),
}

/// Counters the learner reports (metrics lines and the final report).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LearnerCounters {
    pub macro_decisions: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub weights_version: u64,
    pub episodes: u64,
    pub evaluation_episodes: u64,
    pub corrupt_transitions: u64,
    pub order_violations: u64,
    /// Episodes left unfinished by an actor that crashed or restarted.
    pub dropped_episodes: u64,
    /// Episodes this learner process first saw mid-way: an actor's episode in
    /// progress when the learner (re)started; their transitions are learnt from.
    #[serde(default)]
    pub joined_episodes: u64,
    pub transitions_per_actor: std::collections::BTreeMap<u32, u64>,
    /// The newest policy version each actor acted with: shows weights arriving.
    pub policy_version_per_actor: std::collections::BTreeMap<u32, u64>,
}

/// How far the updates may lag the UTD ratio before the learner stops taking
/// transitions (a few rounds of updates: the ratio holds to within 0.1% over 1e6).
const MAX_LAG_UPDATES: u64 = 256;

/// Everything the loop is given.
pub struct LearnerInputs<'a> {
    pub cfg: &'a TrainConfig,
    pub run_dir: &'a Path,
    pub run_id: &'a str,
    pub shape: RunShape,
    /// Relabelled human windows (empty for SAC).
    pub human: &'a Replay,
    /// Continue from `<run>/checkpoints/resume`.
    pub resume: bool,
}

pub fn run(
    inputs: LearnerInputs<'_>,
    algo: &mut dyn Algorithm,
    stop: &AtomicBool,
) -> Result<LearnerCounters, LearnerError> {
    let LearnerInputs {
        cfg,
        run_dir,
        run_id,
        shape,
        human,
        resume,
    } = inputs;
    let act_dim = if cfg.acts_with_primitive_actions() {
        shape.act_dim
    } else {
        0
    };
    let mut online = Replay::with_actions(cfg.online_replay_capacity(), shape.obs_dim, act_dim);
    let checkpoints = run_dir.join("checkpoints");
    let (mut rng, mut st) = start_state(cfg, &checkpoints, algo, &mut online, resume)?;
    // The human half of RLPD's batches, or IQL's offline data, must exist.
    if human.is_empty() && cfg.train.algo != AlgorithmName::Sac {
        return Err(LearnerError::NoData(format!(
            "{} needs relabelled human data and none was given",
            cfg.train.algo.name()
        )));
    }
    let iql_over_codes = cfg.train.algo == AlgorithmName::Iql && cfg.primitive_agent().is_none();
    if iql_over_codes && cfg.iql.shared_replay && !resume {
        share_replay(&mut online, human)?;
    }
    let mut book = Bookkeeping::open(cfg, run_dir, checkpoints, &st)?;
    if resume {
        book.mark_resume(&st)?;
    }
    let node = transport::node("learner")?;
    let guard = format!("--set {}.critic_layer_norm=true", cfg.algorithm_section());
    let mut watch = ValueWatch::new(human, cfg.train.gamma, guard, algo.policy().vs.device());

    let data = Data {
        online: &online,
        human,
    };
    offline_stage(&mut book, &mut watch, algo, data, &mut rng, &mut st, stop)?;

    let mut stage = OnlineStage {
        transitions: transport::TransitionReceiver::new(&node, run_id, &shape)?,
        weights: transport::WeightsSender::new(&node, run_id, &shape)?,
        episodes: transport::EpisodeReceiver::new(&node, run_id, &shape)?,
        control: transport::ControlSender::new(&node, run_id, &shape)?,
        launcher: run_dir::ParentWatch::new(),
        // Until the warm-up is over no weights are published and the actors pick
        // uniformly random codes (or primitive actions); IQL has no warm-up.
        warmup: cfg.warmup_decisions(),
        utd: algo.updates_per_decision(),
        interval: Interval::new(&st.counters),
        cfg,
        algo,
        online,
        human,
        rng,
        st,
        book,
        watch,
        streams: HashMap::new(),
        round: None,
        published: false,
        starved: false,
        last_connect: Instant::now(),
        cpu_at_log: himaq_common::cpu::process_cpu_seconds(),
    };
    // Actors paused by the launcher while a crashed learner was restarted go on
    // now that this one is subscribed.
    stage.control.send(Control {
        command: Control::RESUME,
        target: Control::ALL_ACTORS,
        ..Default::default()
    })?;
    stage.run(stop)?;
    let OnlineStage {
        mut book,
        mut st,
        algo,
        online,
        rng,
        ..
    } = stage;
    book.save(&mut st, algo, &online, &rng)?;
    Ok(st.counters)
}

/// MAQ's IQL: one ring holds the human windows, then the online transitions,
/// which overwrite the windows once it is full.
fn share_replay(online: &mut Replay, human: &Replay) -> Result<(), LearnerError> {
    if human.len() >= online.capacity() {
        return Err(LearnerError::NoData(format!(
            "iql.replay_capacity = {} cannot hold the {} human windows and any online transition",
            online.capacity(),
            human.len()
        )));
    }
    online.extend_from(human);
    Ok(())
}

/// The online stage: receive, update, evaluate, log, checkpoint, until the
/// budget, a stop, or the launcher's end.
struct OnlineStage<'a> {
    cfg: &'a TrainConfig,
    algo: &'a mut dyn Algorithm,
    online: Replay,
    human: &'a Replay,
    rng: rand_chacha::ChaCha8Rng,
    st: LoopState,
    book: Bookkeeping<'a>,
    watch: ValueWatch,
    transitions: transport::TransitionReceiver,
    weights: transport::WeightsSender,
    episodes: transport::EpisodeReceiver,
    control: transport::ControlSender,
    launcher: run_dir::ParentWatch,
    streams: HashMap<u32, ActorStream>,
    round: Option<Round>,
    interval: Interval,
    warmup: u64,
    utd: f64,
    /// Whether weights went out yet (the end of the warm-up).
    published: bool,
    /// The last update found too little data to batch.
    starved: bool,
    last_connect: Instant,
    /// This process's CPU seconds at the last metrics line.
    cpu_at_log: f64,
}

impl OnlineStage<'_> {
    fn run(&mut self, stop: &AtomicBool) -> Result<(), LearnerError> {
        loop {
            // The last round drains what is waiting, writes the final metrics
            // line and checkpoints, so that a run always ends with both.
            let finishing = self.finishing(stop);
            let got = self.receive_transitions(finishing)?;
            if !self.published && self.st.counters.macro_decisions >= self.warmup {
                self.publish()?;
                self.published = true;
            }
            if self.published && !finishing {
                self.update_at_ratio()?;
            }
            self.receive_episodes()?;
            self.evaluate_if_due(finishing)?;
            if finishing || self.book.last_log.elapsed() >= self.book.log_every {
                self.log()?;
            }
            if finishing {
                return Ok(());
            }
            self.book
                .checkpoint_if_due(&mut self.st, self.algo, &self.online, &self.rng)?;
            if got == 0 {
                self.idle()?;
            }
        }
    }

    fn finishing(&self, stop: &AtomicBool) -> bool {
        if stop.load(Ordering::Relaxed)
            || self.st.counters.macro_decisions >= self.cfg.train.macro_decisions
        {
            return true;
        }
        let gone = !self.launcher.parent_alive();
        if gone {
            tracing::warn!("the launcher is gone: checkpointing and stopping");
        }
        gone
    }

    /// Updates the UTD ratio asks for by now.
    fn updates_due(&self) -> u64 {
        (self.st.counters.macro_decisions.saturating_sub(self.warmup) as f64 * self.utd) as u64
    }

    /// Takes what the actors sent (all of it when finishing). While the updates
    /// lag the decisions by more than a round's worth it takes none, so that the
    /// actors wait on backpressure instead of outrunning the learner.
    fn receive_transitions(&mut self, finishing: bool) -> Result<usize, LearnerError> {
        let behind = self.published
            && !self.starved
            && self.st.online_updates + MAX_LAG_UPDATES < self.updates_due();
        let take = if finishing {
            usize::MAX
        } else if behind {
            0
        } else {
            256
        };
        let mut got = 0;
        while got < take {
            let Some(received) = self.transitions.try_recv()? else {
                break;
            };
            got += 1;
            match received {
                Ok(t) => {
                    take_transition(&t, &mut self.st, &mut self.streams, &mut self.interval);
                    if !t.flags.unstable {
                        self.online.push(&t, self.cfg.time_limit());
                        self.watch.see_reward(t.reward);
                    }
                }
                Err(err) => {
                    self.st.counters.corrupt_transitions += 1;
                    tracing::warn!("dropping a transition: {err}");
                }
            }
        }
        Ok(got)
    }

    /// The updates that are due, at most 64 a round so that receiving keeps
    /// pace; weights go out every `runtime.publish_weights_every`.
    fn update_at_ratio(&mut self) -> Result<(), LearnerError> {
        let due = self.updates_due();
        let mut done = 0;
        while self.st.online_updates < due && done < 64 {
            let data = Data {
                online: &self.online,
                human: self.human,
            };
            let Some(stats) = self.algo.update(&data, &mut self.rng) else {
                // Too little data to batch yet: keep receiving meanwhile.
                self.starved = true;
                return Ok(());
            };
            self.starved = false;
            check_finite(&stats, "online", self.st.online_updates)?;
            self.book.means.add(&stats);
            self.st.online_updates += 1;
            self.st.counters.updates += 1;
            done += 1;
            if self.st.counters.updates % self.cfg.runtime.publish_weights_every == 0 {
                self.publish()?;
            }
        }
        Ok(())
    }

    fn publish(&mut self) -> Result<(), LearnerError> {
        self.st.counters.weights_version += 1;
        self.weights.send(
            self.st.counters.weights_version,
            &self.algo.policy().flat_params(),
        )?;
        Ok(())
    }

    /// Episode summaries: training episodes into the interval's figures,
    /// selection-round episodes into the open round.
    fn receive_episodes(&mut self) -> Result<(), LearnerError> {
        while let Some(summary) = self.episodes.try_recv()? {
            if summary.evaluation == 0 {
                self.st.counters.episodes += 1;
                self.interval.episodes.add(&summary);
                continue;
            }
            self.st.counters.evaluation_episodes += 1;
            // Only episodes of this round's policy (a late one of an earlier
            // round, or one of `himaq control evaluate`, is counted but not
            // scored).
            let selection = summary.evaluation == EpisodeSummary::SELECTION_EVALUATION;
            if let Some(r) = self
                .round
                .as_mut()
                .filter(|r| selection && summary.policy_version >= r.policy_version)
            {
                r.add(summary);
            }
        }
        Ok(())
    }

    /// Closes the round in progress when every episode came back, or, short of
    /// some (an actor restarted mid-round), when the next is due; opens the
    /// next with fresh weights.
    fn evaluate_if_due(&mut self, finishing: bool) -> Result<(), LearnerError> {
        let due = self.cfg.train.eval_episodes > 0
            && self.published
            && !finishing
            && self.st.counters.macro_decisions >= self.st.next_evaluation_at;
        if self.round.as_ref().is_some_and(|r| r.complete() || due) {
            let done = self.round.take().expect("a round in progress");
            let rule = self.cfg.train.select_by;
            if let Some(result) =
                close_round(done, rule, &self.book.checkpoints, self.algo, &mut self.st)?
            {
                self.interval.evaluation = Some(result);
            }
        }
        if due {
            self.publish()?;
            self.round = Some(open_round(
                self.cfg,
                self.algo,
                &self.control,
                &mut self.st,
            )?);
        }
        Ok(())
    }

    /// A metrics line and the progress line.
    fn log(&mut self) -> Result<(), LearnerError> {
        let book = &mut self.book;
        let mut record = self.interval.record(
            &self.st,
            self.published,
            &self.online,
            self.human,
            book.since_log(),
        );
        book.means.drain_into(&mut record);
        self.watch.annotate(&mut record, self.algo);
        record["elapsed_s"] = book.started.elapsed().as_secs_f64().into();
        // The share of one core the learner took over the interval.
        let cpu = himaq_common::cpu::process_cpu_seconds();
        record["learner_cpu_share"] = ((cpu - self.cpu_at_log) / book.since_log()).into();
        self.cpu_at_log = cpu;
        book.metrics.write(&record)?;
        progress_line(
            self.cfg,
            &self.st.counters,
            &record,
            &self.interval,
            book.since_log(),
        );
        self.interval = Interval::new(&self.st.counters);
        book.last_log = Instant::now();
        Ok(())
    }

    /// Nothing arrived: an actor that connected after the last publish gets the
    /// policy, and the loop yields the core for a moment.
    fn idle(&mut self) -> Result<(), LearnerError> {
        if self.published && self.last_connect.elapsed() >= Duration::from_millis(20) {
            self.weights.connect_new_subscribers()?;
            self.last_connect = Instant::now();
        }
        std::thread::sleep(Duration::from_micros(200));
        Ok(())
    }
}

/// The loop state to start from: the checkpoint's (with the networks, optimiser
/// moments and online replay restored into `algo` and `online`), or a fresh one.
fn start_state(
    cfg: &TrainConfig,
    checkpoints: &Path,
    algo: &mut dyn Algorithm,
    online: &mut Replay,
    resume: bool,
) -> Result<(rand_chacha::ChaCha8Rng, LoopState), LearnerError> {
    if !resume {
        let rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.run.seed);
        let state = LoopState {
            counters: LearnerCounters::default(),
            rng: RngState::of(&rng),
            offline_updates_done: 0,
            online_updates: 0,
            next_evaluation_at: cfg.train.eval_every_decisions,
            best: None,
            evaluations: Vec::new(),
            rounds_opened: 0,
            next_generation: 0,
            elapsed_s: 0.0,
        };
        return Ok((rng, state));
    }
    let saved = checkpoint::load(checkpoints)?;
    algo.load_state(&saved.learner)?;
    online.load_state(&saved.replay, "online")?;
    tracing::info!(
        "resumed at {} macro decisions, {} updates, {} episodes, {} online transitions in replay",
        saved.state.counters.macro_decisions,
        saved.state.counters.updates,
        saved.state.counters.episodes,
        online.len()
    );
    Ok((saved.state.rng.restore()?, saved.state))
}

/// The run folder's metrics, checkpoints and clocks.
struct Bookkeeping<'a> {
    run_dir: &'a Path,
    checkpoints: std::path::PathBuf,
    metrics: MetricsLog,
    means: StatMeans,
    started: Instant,
    log_every: Duration,
    last_log: Instant,
    checkpoint_every: Duration,
    last_checkpoint: Instant,
    checkpoint_every_decisions: u64,
    /// Macro decisions at the last checkpoint (or where this process started).
    decisions_at_checkpoint: u64,
}

impl<'a> Bookkeeping<'a> {
    /// From `st`, where this process starts: a resumed run's clock and its
    /// work since the last checkpoint go on.
    fn open(
        cfg: &TrainConfig,
        run_dir: &'a Path,
        checkpoints: std::path::PathBuf,
        st: &LoopState,
    ) -> Result<Self, LearnerError> {
        Ok(Self {
            run_dir,
            checkpoints,
            metrics: MetricsLog::open(&run_dir.join("metrics.jsonl"))?,
            means: StatMeans::default(),
            started: Instant::now() - Duration::from_secs_f64(st.elapsed_s),
            log_every: Duration::from_secs_f64(cfg.log.interval_s),
            last_log: Instant::now(),
            checkpoint_every: Duration::from_secs_f64(cfg.train.checkpoint_every_minutes * 60.0),
            last_checkpoint: Instant::now(),
            checkpoint_every_decisions: cfg.train.checkpoint_every_decisions,
            decisions_at_checkpoint: st.counters.macro_decisions,
        })
    }

    /// Writes the line that says where this sitting took over: the lines an
    /// earlier sitting wrote after its last checkpoint describe work that was
    /// lost with it, and readers drop them (`crate::curves::read_metrics`).
    fn mark_resume(&mut self, st: &LoopState) -> Result<(), LearnerError> {
        let c = &st.counters;
        self.metrics.write(&serde_json::json!({
            "phase": crate::curves::RESUMED_PHASE,
            "step": c.macro_decisions, "macro_decisions": c.macro_decisions,
            "updates": c.updates, "elapsed_s": st.elapsed_s,
        }))?;
        Ok(())
    }

    /// Seconds since the last metrics line (at least 0.5: a final line right
    /// after the last one would show meaningless rates).
    fn since_log(&self) -> f64 {
        self.last_log.elapsed().as_secs_f64().max(0.5)
    }

    fn save(
        &mut self,
        st: &mut LoopState,
        algo: &dyn Algorithm,
        online: &Replay,
        rng: &rand_chacha::ChaCha8Rng,
    ) -> Result<(), LearnerError> {
        st.rng = RngState::of(rng);
        st.elapsed_s = self.started.elapsed().as_secs_f64();
        checkpoint::save(&self.checkpoints, algo, online, st)?;
        if let Err(err) = crate::curves::write(self.run_dir) {
            tracing::warn!("plots not written: {err}");
        }
        tracing::info!(
            "checkpoint written ({} macro decisions, {} updates)",
            st.counters.macro_decisions,
            st.counters.updates
        );
        self.last_checkpoint = Instant::now();
        self.decisions_at_checkpoint = st.counters.macro_decisions;
        Ok(())
    }

    fn checkpoint_if_due(
        &mut self,
        st: &mut LoopState,
        algo: &dyn Algorithm,
        online: &Replay,
        rng: &rand_chacha::ChaCha8Rng,
    ) -> Result<(), LearnerError> {
        let work_due = st.counters.macro_decisions - self.decisions_at_checkpoint
            >= self.checkpoint_every_decisions;
        if work_due || self.last_checkpoint.elapsed() >= self.checkpoint_every {
            self.save(st, algo, online, rng)?;
        }
        Ok(())
    }
}

/// Offline stage (IQL): updates on the human data alone, before any acting.
fn offline_stage(
    book: &mut Bookkeeping<'_>,
    watch: &mut ValueWatch,
    algo: &mut dyn Algorithm,
    data: Data<'_>,
    rng: &mut rand_chacha::ChaCha8Rng,
    st: &mut LoopState,
    stop: &AtomicBool,
) -> Result<(), LearnerError> {
    let total = algo.offline_updates();
    let mut last_count = st.offline_updates_done;
    while st.offline_updates_done < total && !stop.load(Ordering::Relaxed) {
        let stats = algo.update(&data, rng).ok_or_else(|| {
            LearnerError::NoData(format!(
                "{} human transitions are fewer than one batch",
                data.human.len()
            ))
        })?;
        check_finite(&stats, "offline", st.offline_updates_done)?;
        book.means.add(&stats);
        st.offline_updates_done += 1;
        st.counters.updates += 1;
        if book.last_log.elapsed() >= book.log_every || st.offline_updates_done == total {
            let dt = book.last_log.elapsed().as_secs_f64().max(1e-3);
            let mut record = serde_json::json!({
                "phase": "offline", "step": 0, "macro_decisions": 0, "offline_updates": st.offline_updates_done,
                "updates": st.counters.updates, "elapsed_s": book.started.elapsed().as_secs_f64(),
            });
            book.means.drain_into(&mut record);
            watch.annotate(&mut record, algo);
            book.metrics.write(&record)?;
            tracing::info!(
                "offline updates {}/{} ({:.1}%) | critic loss {:.4} | policy loss {:.4} | Q on human windows {:.0}..{:.0} (bound {:.0}) | {:.0} updates/s",
                st.offline_updates_done,
                total,
                100.0 * st.offline_updates_done as f64 / total as f64,
                record["critic_loss"].as_f64().unwrap_or(f64::NAN),
                record["policy_loss"].as_f64().unwrap_or(f64::NAN),
                record["human_q_min"].as_f64().unwrap_or(f64::NAN),
                record["human_q_max"].as_f64().unwrap_or(f64::NAN),
                record["q_bound"].as_f64().unwrap_or(f64::NAN),
                (st.offline_updates_done - last_count) as f64 / dt,
            );
            book.last_log = Instant::now();
            last_count = st.offline_updates_done;
        }
        book.checkpoint_if_due(st, algo, data.online, rng)?;
        if st.offline_updates_done == total {
            // The end of a long stage: checkpoint, and keep it apart (online
            // updates change the latest) for `himaq eval --checkpoint offline`
            // and for new online stages from it (`himaq train --from-offline`).
            book.save(st, algo, data.online, rng)?;
            checkpoint::save_offline(&book.checkpoints, algo, data.online, st)?;
            tracing::info!(
                "offline stage done: its checkpoint and policy are in checkpoints/{}/",
                checkpoint::OFFLINE_DIR
            );
        }
    }
    Ok(())
}

/// Counts one intact transition: per-actor order, generations, counters, lag.
fn take_transition(
    t: &himaq_common::messages::Transition,
    st: &mut LoopState,
    streams: &mut HashMap<u32, ActorStream>,
    interval: &mut Interval,
) {
    check_order(streams, &mut st.counters, t);
    let generation = EpisodeId(t.episode_id).generation();
    st.next_generation = st.next_generation.max(generation + 1);
    *st.counters
        .transitions_per_actor
        .entry(t.actor_id)
        .or_default() += 1;
    let seen = st
        .counters
        .policy_version_per_actor
        .entry(t.actor_id)
        .or_default();
    *seen = (*seen).max(t.policy_version);
    st.counters.macro_decisions += 1;
    st.counters.env_steps += u64::from(t.executed);
    if t.policy_version > 0 {
        interval.lag_sum += st.counters.weights_version.saturating_sub(t.policy_version);
        interval.lag_count += 1;
    }
}

/// Scores a finished (or cut short) evaluation round and keeps the best policy.
fn close_round(
    done: Round,
    rule: himaq_common::config::Selection,
    checkpoints: &Path,
    algo: &dyn Algorithm,
    st: &mut LoopState,
) -> Result<Option<evaluation::EvaluationResult>, LearnerError> {
    if !done.complete() {
        tracing::warn!("an evaluation round ended short of its episodes (an actor restarted?)");
    }
    let Some(result) = done.result() else {
        return Ok(None);
    };
    tracing::info!(
        "evaluation at {} decisions: success {:.2} (D4RL), {:.2} (final step), return {:.1} over {} episodes",
        result.macro_decisions, result.success_d4rl, result.success_final, result.mean_return, result.episodes
    );
    if st.best.as_ref().is_none_or(|best| result.beats(best, rule)) {
        checkpoint::save_best(checkpoints, algo.policy(), &done.params, &result)?;
        st.best = Some(result.clone());
    }
    st.evaluations.push(result.clone());
    Ok(Some(result))
}

/// Asks each actor for its share of a round's episodes with the weights just
/// published, and schedules the next round.
fn open_round(
    cfg: &TrainConfig,
    algo: &dyn Algorithm,
    control: &transport::ControlSender,
    st: &mut LoopState,
) -> Result<Round, LearnerError> {
    let params = algo.policy().flat_params();
    let seeds = himaq_common::seeds::selection_round(
        cfg.run.seed,
        st.rounds_opened,
        cfg.train.eval_episodes as u64,
        cfg.train.eval_seeds == himaq_common::config::EvalSeeds::Fresh,
    );
    st.rounds_opened += 1;
    let shares = evaluation::shares(cfg.train.eval_episodes, cfg.runtime.actors);
    for (actor, &n) in shares.iter().enumerate() {
        if n > 0 {
            control.send(Control {
                command: Control::EVALUATE,
                target: actor as u32,
                argument: n,
                first_seed: seeds.first,
                nonce: 0,
            })?;
        }
    }
    let round = Round::new(
        st.counters.macro_decisions,
        st.counters.weights_version,
        params,
        seeds,
    );
    while st.next_evaluation_at <= st.counters.macro_decisions {
        st.next_evaluation_at += cfg.train.eval_every_decisions;
    }
    Ok(round)
}

/// The progress line a person watches.
fn progress_line(
    cfg: &TrainConfig,
    c: &LearnerCounters,
    record: &serde_json::Value,
    interval: &Interval,
    dt: f64,
) {
    let rate = (c.macro_decisions - interval.decisions_at_start) as f64 / dt;
    let left = cfg.train.macro_decisions.saturating_sub(c.macro_decisions) as f64;
    tracing::info!(
        "decisions {}/{} ({:.1}%) | env steps {} ({:.0}/s) | episodes {} | success {} | return {} | updates {:.0}/s | lag {:.2} | eta {}",
        c.macro_decisions,
        cfg.train.macro_decisions,
        100.0 * c.macro_decisions as f64 / cfg.train.macro_decisions as f64,
        c.env_steps,
        (c.env_steps - interval.env_steps_at_start) as f64 / dt,
        c.episodes,
        short(&record["success_d4rl"]),
        short(&record["return"]),
        (c.updates - interval.updates_at_start) as f64 / dt,
        record["policy_lag"].as_f64().unwrap_or(0.0),
        if rate > 0.0 { format_duration(left / rate) } else { "-".into() },
    );
}
