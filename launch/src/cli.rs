//! The command-line interface (`../shared/spec/cli.md` is the contract).

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use himaq_common::config::{LogFormat, LogSection};
use himaq_common::Task;

#[derive(Debug, Parser)]
#[command(
    name = "himaq",
    version,
    about = "HiMAQ: human-like RL agents through hierarchical macro-action codebooks, on the Adroit tasks",
    after_help = "Examples:\n  himaq doctor\n  himaq config show --kind pretrain --set codebook.k=32"
)]
pub struct Cli {
    /// Log filter (tracing syntax, e.g. `info` or `himaq_learner=debug`); RUST_LOG wins.
    #[arg(long, global = true, default_value = "info")]
    pub log: String,
    /// Log line format.
    #[arg(long, global = true, value_enum, default_value = "human")]
    pub log_format: LogFormatArg,
    #[command(subcommand)]
    pub command: Command,
}

impl Cli {
    pub fn log_section(&self) -> LogSection {
        LogSection {
            filter: self.log.clone(),
            format: match self.log_format {
                LogFormatArg::Human => LogFormat::Human,
                LogFormatArg::Json => LogFormat::Json,
            },
            ..LogSection::default()
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum LogFormatArg {
    Human,
    Json,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check libtorch, MuJoCo, the Adroit models, iceoryx2, /dev/shm and the demos.
    #[command(
        after_help = "Example:\n  himaq doctor --json\n\nExits non-zero when a check fails, naming the fix."
    )]
    Doctor(DoctorArgs),
    /// Inspect the configuration.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Inspect and re-simulate human demonstrations.
    #[command(subcommand)]
    Demos(DemosCommand),
    /// The main job: online RL over the codebook's codes with actor processes and a learner.
    #[command(
        after_help = "Examples:\n  himaq train                                   # HiMAQ+RLPD on door, one actor per core\n  himaq train --actors 2 --steps 20000 --pretrained runs/door-pretrain-l2-s1-...\n  himaq train --algo iql --levels 2 --seed 10\n  himaq train --algo rlpd --actions primitive --set primitive_rlpd.updates_per_step=1  # RLPD on primitive actions\n  himaq train --resume runs/door-rlpd-l2-s1-...   # continue a stopped run\n  himaq train --from-offline runs/door-iql-l2-s1-... --set iql.temperature=1\n  himaq train --protocol ours                   # this project's semantics, not MAQ's code's\n  himaq train --set train.time_limit=bootstrap  # the paper protocol with one row switched\n\nCtrl-C stops the actors, lets the learner checkpoint, and exits 0; --resume goes on from there."
    )]
    Train(TrainArgs),
    /// This host's actors for a run whose learner is on another host (`himaq
    /// train --listen` there).
    #[command(
        after_help = "Example:\n  himaq actors --connect tcp/learner-host:7447 --run 1a2b3c --actors 8 --secret-file ~/.himaq/secret\n\nThe run id is in the learner's <run>/runtime.json and its log; the secret file holds one user:password line (chmod 600). See docs/remote-actors.md."
    )]
    Actors(ActorsArgs),
    /// Send a control command to the actors of a live run.
    #[command(
        after_help = "Examples:\n  himaq control runs/door-rlpd-l2-s1-... pause\n  himaq control runs/door-rlpd-l2-s1-... evaluate --episodes 10"
    )]
    Control(ControlArgs),
    /// Deterministic evaluation of a run's best checkpoint: success, D4RL score and
    /// the human-likeness distances (raw and normalised); writes <run>/eval/.
    #[command(
        after_help = "Examples:\n  himaq eval runs/door-rlpd-l2-s1-... --episodes 100\n  himaq eval runs/door-rlpd-l2-s1-... --json --dtw fast    # MAQ's fastdtw\n\nD_random and D_human are computed on first use and cached in <run>/eval/reference.json."
    )]
    Eval(EvalArgs),
    /// Videos of a run's deterministic episodes (MP4 and GIF), beside the
    /// test-split human demos re-simulated; writes <run>/render/.
    #[command(
        after_help = "Examples:\n  himaq render runs/door-rlpd-l2-s1-... --episodes 3 --human\n  himaq render runs/door-rlpd-l2-s1-... --size 640x480 --camera fixed --out clips/\n\nThe episodes are the first of `himaq eval`'s final seeds; rendering is offscreen (EGL), on a GPU or Mesa's software renderer."
    )]
    Render(RenderArgs),
    /// A human-judgment study of blind clips: Turing and ranking trials in the
    /// browser, votes in SQLite, results with intervals.
    #[command(subcommand)]
    Study(StudyCommand),
    /// The paper's tables (markdown + CSV) and plots for a set of evaluated runs.
    #[command(
        after_help = "Example:\n  himaq report runs/door-rlpd-l2-s1-... runs/door-rlpd-l2-s10-... --out reports/door\n\nRuns are grouped into agents by task, algorithm and levels; each needs `himaq eval` first."
    )]
    Report(ReportArgs),
    /// Redraw a run's learning-curve plots (<run>/plots/) from its metrics.jsonl.
    #[command(
        after_help = "Example:\n  himaq plots results/hammer/1e6-ln-row4/maq-rlpd-s1\n\nThe learner draws them at each checkpoint; this redraws them after a run stopped between checkpoints, or one archived before its reader changed."
    )]
    Plots(PlotsArgs),
    /// Train the macro-action codebooks from demonstrations; writes a run folder.
    #[command(
        after_help = "Examples:\n  himaq pretrain --task door --levels 2 --seed 1\n  himaq pretrain --task door --levels 1 --seed 10 --out runs/maq-door-s10\n  himaq pretrain --task pen --set codebook.horizon=8 --set codebook.alpha=2"
    )]
    Pretrain(PretrainArgs),
    /// Benchmarks that print figures and ratios measured side by side in one run.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Args)]
pub struct PretrainArgs {
    #[arg(long, value_parser = parse_task)]
    pub task: Option<Task>,
    /// 2: HiMAQ's hierarchical codebook; 1: MAQ's single codebook.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub levels: Option<u8>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// A demo file, or a folder of files named by task (else data.demos, HIMAQ_DEMOS, ~/.local/share/himaq/demos, the shipped data/demos/).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// The run folder (default runs/<task>-pretrain-l<levels>-s<seed>-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub epochs: Option<usize>,
    /// `paper` (MAQ's code: windows across demos, PyTorch's initialisation,
    /// MAQ's codebook rules for --levels 1; the default) or `ours`.
    #[arg(long, value_parser = ["paper", "ours"])]
    pub protocol: Option<String>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

impl PretrainArgs {
    /// The flags as configuration overrides, applied after `--config` and before `--set`.
    pub fn overrides(&self) -> Vec<String> {
        let mut sets = Vec::new();
        if let Some(protocol) = &self.protocol {
            sets.push(format!("protocol={protocol}"));
        }
        if let Some(task) = self.task {
            sets.push(format!("run.task={task}"));
        }
        if let Some(levels) = self.levels {
            sets.push(format!("codebook.levels={levels}"));
        }
        if let Some(seed) = self.seed {
            sets.push(format!("run.seed={seed}"));
        }
        if let Some(epochs) = self.epochs {
            sets.push(format!("codebook.epochs={epochs}"));
        }
        if let Some(out) = &self.out {
            sets.push(format!(
                "run.out={}",
                toml_string(&out.display().to_string())
            ));
        }
        if let Some(demos) = &self.demos {
            sets.push(format!(
                "data.demos={}",
                toml_string(&demos.display().to_string())
            ));
        }
        sets.extend(self.config.set.iter().cloned());
        sets
    }
}

/// A TOML string literal (paths may hold characters TOML would misread).
fn toml_string(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

#[derive(Debug, Args)]
pub struct ActorsArgs {
    /// The learner host's Zenoh endpoint (its `--listen`, with its address).
    #[arg(long)]
    pub connect: String,
    /// The run id (the learner's <run>/runtime.json).
    #[arg(long)]
    pub run: String,
    /// Actor processes on this host (default: one per core).
    #[arg(long)]
    pub actors: Option<u32>,
    /// A file with one `user:password` line the learner host accepts (mode 600).
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    #[command(flatten)]
    pub tls: TlsArgs,
    /// The name this host joins under; joining again under it gets its actor
    /// ids back (default: the hostname).
    #[arg(long)]
    pub host: Option<String>,
    /// The local folder for this host's actors (default runs/remote-<run>-<host>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seconds to wait for the learner host at the start.
    #[arg(long, default_value_t = 30)]
    pub connect_timeout_s: u64,
    /// Seconds without the learner host after which this host stops.
    #[arg(long, default_value_t = 120)]
    pub learner_timeout_s: u64,
}

#[derive(Debug, Args)]
pub struct ControlArgs {
    /// The live run's folder.
    pub run: PathBuf,
    #[arg(value_enum)]
    pub command: ControlVerb,
    /// Episodes per actor, for `evaluate` (deterministic policy, not used for
    /// learning nor for picking the best checkpoint; 2 actors play 2 x N).
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// One actor's id (default: all actors).
    #[arg(long)]
    pub actor: Option<u32>,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A training run's folder.
    pub run: PathBuf,
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// One JSON object on stdout instead of the markdown table.
    #[arg(long)]
    pub json: bool,
    /// Exact DTW (default) or the `fastdtw` package's approximation at radius 1 (MAQ's).
    #[arg(long, value_enum, default_value_t = DtwChoice::Exact)]
    pub dtw: DtwChoice,
    /// Episodes of uniformly random primitive actions for D_random.
    #[arg(long, default_value_t = 100)]
    pub random_episodes: usize,
    /// Which policy: the best of the evaluation rounds by `train.select_by`
    /// (default, results in eval/eval.*), the latest (eval/latest.*) or IQL's
    /// offline one (eval/offline.*).
    #[arg(long, value_enum, default_value_t = CheckpointChoice::Best)]
    pub checkpoint: CheckpointChoice,
    /// No policy: each decision a code drawn uniformly at random (as the warm-up
    /// draws them), decoded by the run's codebook; what the codebook does without
    /// RL, a floor for the run's own scores (eval/random-codes.*).
    #[arg(long, conflicts_with = "checkpoint")]
    pub random_codes: bool,
    /// Threads for rollouts and distances (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// A demo file or folder (default: the run's data.demos, HIMAQ_DEMOS, ...).
    #[arg(long)]
    pub demos: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A training run's folder.
    pub run: PathBuf,
    /// Which policy: the best of the evaluation rounds, the latest, or IQL's
    /// offline one.
    #[arg(long, value_enum, default_value_t = CheckpointChoice::Best)]
    pub checkpoint: CheckpointChoice,
    /// Agent episodes, on the first of the final evaluation's seeds.
    #[arg(long, default_value_t = 2)]
    pub episodes: usize,
    /// Also the test-split demos re-simulated from their initial states, and
    /// each agent episode beside one of them.
    #[arg(long)]
    pub human: bool,
    /// Where the clips go (default <run>/render/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frame size, WIDTHxHEIGHT, both even (H.264 needs it).
    #[arg(long, default_value = "480x360", value_parser = parse_size)]
    pub size: (usize, usize),
    /// Frames per second of the videos (one frame per env step; door's step is
    /// 0.01 s of simulated time, so 25 plays at a quarter of real time).
    #[arg(long, default_value_t = 25, value_parser = clap::value_parser!(u32).range(1..=240))]
    pub fps: u32,
    /// A camera the task's model defines (the Adroit models: `vil_camera`,
    /// the whole table, and `fixed`, closer).
    #[arg(long, default_value = "vil_camera")]
    pub camera: String,
    /// A demo file or folder (default: the run's data.demos, HIMAQ_DEMOS, ...).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Start agent episode i from demo i's initial state (the run's test
    /// split, or --demo-indices) instead of an evaluation seed, so agents and
    /// humans share starts (a study's ranking trials compare clips of one
    /// start).
    #[arg(long)]
    pub from_demos: bool,
    /// The demos (indices in the demo file, comma-separated) to render with
    /// --human and start from with --from-demos, instead of the run's first
    /// test-split demos: give every run of a study the same list, since runs
    /// of other seeds have other splits.
    #[arg(long, value_delimiter = ',')]
    pub demo_indices: Option<Vec<usize>>,
    /// No caption on the frames: clips for a human-judgment study, where the
    /// caption would give the answer away (`himaq study serve` takes only
    /// these).
    #[arg(long)]
    pub blind: bool,
}

fn parse_size(text: &str) -> Result<(usize, usize), String> {
    let (w, h) = text
        .split_once('x')
        .ok_or_else(|| format!("`{text}` is not WIDTHxHEIGHT, e.g. 480x360"))?;
    let parse = |v: &str| -> Result<usize, String> {
        v.parse()
            .map_err(|_| format!("`{v}` in `{text}` is not a whole number"))
    };
    let (w, h) = (parse(w)?, parse(h)?);
    if w % 2 == 1 || h % 2 == 1 || !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        return Err(format!(
            "{w}x{h}: width and height must be even and within 16..4096"
        ));
    }
    Ok((w, h))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DtwChoice {
    Exact,
    Fast,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CheckpointChoice {
    Best,
    Latest,
    /// IQL's policy at the end of its offline stage.
    Offline,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Evaluated training runs.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Where the tables and plots go (default: reports/report-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PlotsArgs {
    /// Run folders, each holding a metrics.jsonl.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ControlVerb {
    Pause,
    Resume,
    Stop,
    Evaluate,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[arg(long, value_parser = parse_task)]
    pub task: Option<Task>,
    /// `rlpd`, `sac` and `iql` act through the codebooks (or, with `--actions
    /// primitive`, `rlpd` and `sac` act with primitive actions); `bc` clones the
    /// train split's primitive actions.
    #[arg(long, value_parser = ["rlpd", "sac", "iql", "bc"])]
    pub algo: Option<String>,
    /// `codes` (HiMAQ, MAQ: the default) or `primitive`: one env step per
    /// decision from a tanh-Gaussian policy, no codebook (the paper's RLPD and
    /// SAC rows; sections `[primitive_rlpd]`, `[primitive_sac]`).
    #[arg(long, value_parser = ["codes", "primitive"])]
    pub actions: Option<String>,
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub levels: Option<u8>,
    /// `paper` (as MAQ's released code does: the default) or `ours` (this
    /// project's semantics); each of the keys it sets can be changed with --set
    /// (see docs/protocol.md).
    #[arg(long, value_parser = ["paper", "ours"])]
    pub protocol: Option<String>,
    /// Actor processes (default: one per core).
    #[arg(long)]
    pub actors: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// A pretraining run folder (else the codebooks are pretrained first, into <run>/pretrain).
    #[arg(long)]
    pub pretrained: Option<PathBuf>,
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// The run folder (default runs/<task>-<algo>-l<levels>-s<seed>-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Budget in macro decisions (with --resume: the new total budget).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Continue a stopped run from its checkpoint: same folder, same configuration
    /// (--steps, --actors and --set may change it), no transition, update or
    /// episode counted twice.
    #[arg(long, conflicts_with_all = ["task", "algo", "actions", "levels", "seed", "pretrained", "out", "demos", "protocol", "config"])]
    pub resume: Option<PathBuf>,
    /// Start a new run (into --out, or runs/) whose online stage begins from the
    /// offline-stage checkpoint of an IQL run: its configuration, changed by
    /// --steps, --actors and --set, without repeating the offline updates.
    #[arg(long, conflicts_with_all = ["task", "algo", "actions", "levels", "seed", "pretrained", "demos", "resume", "protocol", "config"])]
    pub from_offline: Option<PathBuf>,
    /// Also accept actors from other hosts on this Zenoh endpoint
    /// (`tcp/0.0.0.0:7447`); needs `cluster.secret_file` (see docs/remote-actors.md).
    #[arg(long)]
    pub listen: Option<String>,
    /// With --listen: the file of `user:password` lines peers must present
    /// (mode 600; `cluster.secret_file`).
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

impl TrainArgs {
    pub fn overrides(&self) -> Vec<String> {
        let mut sets = Vec::new();
        let mut push = |key: &str, value: Option<String>| {
            if let Some(v) = value {
                sets.push(format!("{key}={v}"));
            }
        };
        push("run.task", self.task.map(|t| t.to_string()));
        push("train.protocol", self.protocol.clone());
        push("train.algo", self.algo.clone());
        push("train.actions", self.actions.clone());
        push("codebook.levels", self.levels.map(|l| l.to_string()));
        push("runtime.actors", self.actors.map(|a| a.to_string()));
        push("run.seed", self.seed.map(|s| s.to_string()));
        push("cluster.listen", self.listen.as_deref().map(toml_string));
        push(
            "cluster.secret_file",
            self.secret_file
                .as_ref()
                .map(|p| toml_string(&p.display().to_string())),
        );
        push("train.macro_decisions", self.steps.map(|s| s.to_string()));
        push(
            "train.pretrained",
            self.pretrained
                .as_ref()
                .map(|p| toml_string(&p.display().to_string())),
        );
        push(
            "data.demos",
            self.demos
                .as_ref()
                .map(|p| toml_string(&p.display().to_string())),
        );
        push(
            "run.out",
            self.out
                .as_ref()
                .map(|p| toml_string(&p.display().to_string())),
        );
        sets.extend(self.config.set.iter().cloned());
        sets
    }
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Env steps/s on one core: raw MuJoCo loop vs the env vs the Python env.
    #[command(after_help = "Example:\n  himaq bench env --steps 20000 --tasks door,pen")]
    Env(BenchEnvArgs),
    /// Seconds per codebook training epoch: Rust (tch) vs the same model in PyTorch.
    #[command(
        after_help = "Example:\n  himaq bench codebook --threads 2 --epochs 3\n\nThe PyTorch side needs `scripts/setup.sh --with-torch-reference` (4.7 GB)."
    )]
    Codebook(BenchCodebookArgs),
    /// The runtime's cost: publishing overhead, weight-broadcast latency, actor
    /// scaling; with --remote, the bridge between hosts next to shared memory.
    #[command(
        after_help = "Examples:\n  himaq bench transport --seconds 5\n  himaq bench transport --remote --seconds 5"
    )]
    Transport(BenchTransportArgs),
    /// Gradient updates per second of each RL algorithm (the learner without actors).
    #[command(after_help = "Example:\n  himaq bench learner --threads 1 --seconds 5")]
    Learner(BenchLearnerArgs),
    /// Human-likeness distances: Rust vs the Python `fastdtw` on the same inputs.
    #[command(after_help = "Example:\n  himaq bench metrics --pairs 6 --demos data/demos")]
    Metrics(BenchMetricsArgs),
    /// A door run for M minutes, sampling every process's memory, file descriptors,
    /// threads and the shared memory; fails if any grows past 5%.
    #[command(
        after_help = "Example:\n  himaq bench soak --minutes 60 --kill-actor-at 20 --kill-learner-at 40 --out runs/soak\n\nRun it alone on the machine: it measures the machine's iceoryx2 shared memory."
    )]
    Soak(BenchSoakArgs),
}

#[derive(Debug, Args)]
pub struct BenchSoakArgs {
    /// Minutes to run.
    #[arg(long, default_value_t = 60.0)]
    pub minutes: f64,
    /// Seconds between samples.
    #[arg(long, default_value_t = 30.0)]
    pub sample_every_s: f64,
    /// Folder for the run, soak.csv and the plots.
    #[arg(long, default_value = "runs/soak")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Codebooks to train with (else the run pretrains its own first).
    #[arg(long)]
    pub pretrained: Option<PathBuf>,
    /// `kill -9` actor 0 once, this many minutes in.
    #[arg(long)]
    pub kill_actor_at: Option<f64>,
    /// `kill -9` the learner once, this many minutes in (it is restarted from its checkpoint).
    #[arg(long)]
    pub kill_learner_at: Option<f64>,
    /// Configuration overrides for the run (KEY=VALUE, repeatable).
    #[arg(long)]
    pub set: Vec<String>,
}

#[derive(Debug, Args)]
pub struct BenchMetricsArgs {
    /// Trajectory pairs (agent episode of 200 steps vs a 270-step demo, 39 dims).
    #[arg(long, default_value_t = 6)]
    pub pairs: usize,
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Door demos (file or folder): also time WD on real trajectories, each
    /// demo's states against the next three demos'.
    #[arg(long)]
    pub demos: Option<std::path::PathBuf>,
}

/// `run.device`'s choices on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    Cpu,
    Cuda,
    Auto,
}

impl From<DeviceArg> for himaq_common::config::DeviceChoice {
    fn from(arg: DeviceArg) -> Self {
        match arg {
            DeviceArg::Cpu => Self::Cpu,
            DeviceArg::Cuda => Self::Cuda,
            DeviceArg::Auto => Self::Auto,
        }
    }
}

#[derive(Debug, Args)]
pub struct BenchLearnerArgs {
    /// Seconds per variant.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// libtorch intra-op threads (a training run with as many actors as cores
    /// gives the learner 1).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// `cuda`: each algorithm on the CPU and on the first GPU, side by side
    /// (an error where this build or machine has none); `auto`: the GPU where
    /// there is one.
    #[arg(long, value_enum, default_value_t = DeviceArg::Cpu)]
    pub device: DeviceArg,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchTransportArgs {
    /// Seconds per measured phase.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Interleaved repetitions of the overhead measurement (the best is kept).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Across hosts instead: the Zenoh bridge (two bridge processes on the
    /// loopback address) next to local shared memory.
    #[arg(long)]
    pub remote: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchCodebookArgs {
    /// Timed epochs per side (after one warm-up epoch).
    #[arg(long, default_value_t = 3)]
    pub epochs: usize,
    /// libtorch / PyTorch intra-op threads, the same on both sides.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Training windows per epoch (default: the door train split's count at H 9).
    #[arg(long, default_value_t = 5_698)]
    pub windows: usize,
    /// Skip the PyTorch side.
    #[arg(long)]
    pub no_python: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchEnvArgs {
    /// Env steps per measurement.
    #[arg(long, default_value_t = 20_000)]
    pub steps: usize,
    /// Interleaved repetitions of the Rust loops (the best is kept).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Tasks to measure, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_task, default_values = ["door", "hammer", "pen", "relocate"])]
    pub tasks: Vec<Task>,
    /// Skip the Python gymnasium-robotics env.
    #[arg(long)]
    pub no_python: bool,
    /// A pretraining run folder: also measure the actor's loop under its macro
    /// actions (random codes decoded into H actions) on its task, the physics
    /// rate that bounds training.
    #[arg(long, value_name = "RUN")]
    pub codebooks: Option<PathBuf>,
    /// The core to pin to.
    #[arg(long, default_value_t = 0)]
    pub core: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// Serve the study: participant links, trials, votes and the admin page.
    #[command(
        after_help = "Example:\n  himaq render runs/door-rlpd-l2-s1-... --blind --from-demos --episodes 3 --human --out clips/himaq-s1\n  himaq render runs/door-rlpd-l1-s1-... --blind --from-demos --episodes 3 --out clips/maq-s1\n  himaq study serve --clips clips/\n\nPrints the admin page's address (with its secret); make participant links there. Ctrl-C stops it; serving again with the same --db goes on where it stopped."
    )]
    Serve(StudyServeArgs),
    /// Write a study's results (CSV, SVG, JSON and every vote) without a server.
    #[command(
        after_help = "Example:\n  himaq study export --db clips/study.sqlite --out study-results/"
    )]
    Export(StudyExportArgs),
}

#[derive(Debug, Args)]
pub struct StudyServeArgs {
    /// The folder of clips: every render.json under it (written by `himaq render --blind`).
    #[arg(long)]
    pub clips: PathBuf,
    /// The study's database (default <clips>/study.sqlite); made on first use.
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Address to listen on; loopback unless told otherwise.
    #[arg(long, default_value = "127.0.0.1:8787")]
    pub listen: std::net::SocketAddr,
    /// The address participants reach the study at, for the links the admin
    /// page makes (e.g. https://study.example.org behind a TLS proxy);
    /// default http://<the Host the admin page was asked under>.
    #[arg(long)]
    pub public_url: Option<String>,
}

#[derive(Debug, Args)]
pub struct StudyExportArgs {
    /// The study's database.
    #[arg(long)]
    pub db: PathBuf,
    /// Where the files go (default: a `results` folder beside the database).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum DemosCommand {
    /// Episodes, lengths, dimensions, value ranges and the format detected.
    #[command(
        after_help = "Example:\n  himaq demos inspect --task door --demos ~/data/door-v0_demos.pickle"
    )]
    Inspect(DemosArgs),
    /// Re-simulate each demo from its initial state with its clipped actions.
    #[command(
        after_help = "Example:\n  himaq demos replay --task door --demos ~/data/ --write door-resimulated.pickle\n\nPrints one line per demo, then `K/N succeed (D4RL rule), M/N (final step)`."
    )]
    Replay(ReplayArgs),
    /// Record demonstrations by rolling out an expert policy (DAPG's) in the env.
    #[command(
        after_help = "Example:\n  himaq demos record --task hammer --episodes 25 --seed 1\n\nWrites the hand_dapg layout with `source = \"policy rollout\"`; by default into the user's demo folder, where every command finds it. Prints one line per episode, then `K/N succeed (D4RL rule), M/N (final step)`."
    )]
    Record(RecordArgs),
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[arg(long, value_parser = parse_task)]
    pub task: Task,
    /// The policy pickle (else HIMAQ_POLICIES/<task>-v0.pickle, else the shipped data/policies/).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Episodes to roll out (the door human set has 25).
    #[arg(long, default_value_t = 25)]
    pub episodes: usize,
    /// Episode i resets with seed S + i.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Standard deviation of Gaussian noise added to every action entry (0: the mean action).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Where to write (default: <user demo folder>/<task>-v0_demos.pickle).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing file at the destination.
    #[arg(long)]
    pub force: bool,
    /// The Adroit models folder (else HIMAQ_ASSETS, else the set-up cache).
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct DemosArgs {
    #[arg(long, value_parser = parse_task)]
    pub task: Task,
    /// A demo file, or a folder of files named by task (else HIMAQ_DEMOS, ~/.local/share/himaq/demos, the shipped data/demos/).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub demos: DemosArgs,
    /// Write the re-simulated demos here (hand_dapg pickle format).
    #[arg(long, value_name = "OUT")]
    pub write: Option<PathBuf>,
    /// The Adroit models folder (else HIMAQ_ASSETS, else the set-up cache).
    #[arg(long)]
    pub assets: Option<PathBuf>,
}

fn parse_task(text: &str) -> Result<Task, String> {
    text.parse()
        .map_err(|err: himaq_common::task::UnknownTask| err.to_string())
}

#[derive(Debug, Args)]
pub struct DoctorArgs {
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
    /// Demo file or folder to look in (else HIMAQ_DEMOS, ~/.local/share/himaq/demos, the shipped data/demos/).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// A learner host: check that this Zenoh endpoint can be listened on.
    #[arg(long)]
    pub listen: Option<String>,
    /// An actor host: check that this learner host's endpoint is reached and
    /// accepts the credentials of --secret-file.
    #[arg(long, conflicts_with = "listen")]
    pub connect: Option<String>,
    /// The credentials file for --listen or --connect (checked too).
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    #[command(flatten)]
    pub tls: TlsArgs,
}

/// TLS files (PEM) for a `tls/` endpoint.
#[derive(Debug, Clone, Args)]
pub struct TlsArgs {
    /// The CA: on an actor host, the one that signed the learner host's
    /// certificate; on a learner host, the one that signs the actor hosts'.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// This host's certificate (mutual TLS on an actor host).
    #[arg(long)]
    pub tls_certificate: Option<PathBuf>,
    /// Its private key (mode 600).
    #[arg(long)]
    pub tls_private_key: Option<PathBuf>,
}

impl TlsArgs {
    pub fn files(&self) -> himaq_bridge::link::TlsFiles {
        himaq_bridge::link::TlsFiles {
            ca: self.tls_ca.clone(),
            certificate: self.tls_certificate.clone(),
            private_key: self.tls_private_key.clone(),
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the resolved configuration as TOML.
    #[command(
        after_help = "Example:\n  himaq config show --kind train --config my.toml --set codebook.k=32 --set run.seed=10"
    )]
    Show(ConfigShowArgs),
}

/// `--config FILE` and `--set KEY=VALUE`, shared by every command that reads a configuration.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// A TOML configuration file (see configs/).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set codebook.k=32` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Args)]
pub struct ConfigShowArgs {
    /// Which run kind's configuration.
    #[arg(long, value_enum, default_value = "train")]
    pub kind: RunKindArg,
    #[command(flatten)]
    pub config: ConfigArgs,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RunKindArg {
    Pretrain,
    Train,
}
