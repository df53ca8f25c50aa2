//! `himaq report RUN...`: the paper's table layout from evaluated runs. Runs are
//! grouped into agents (HiMAQ = two-level codebook, MAQ = one level; + the
//! algorithm; + what the run changed from its protocol's preset, so ablations
//! and LayerNorm critics are their own rows); per agent and task the mean and
//! seed std of the normalised DTW_s, DTW_a, WD_s, WD_a and success (the paper's
//! final-step rule, then D4RL's), a 95% bootstrap confidence interval over
//! seeds, and from 5 seeds on the interquartile mean; an Average row per agent
//! over its tasks with the pooled seed std sqrt(mean s_i^2), as the paper
//! aggregates. Writes `report.md`, `report.csv`, and SVG plots: learning curves
//! with seed bands and bars of each agent's scores. A run evaluated with
//! `himaq eval --random-codes` adds a row for its codebook with codes drawn at
//! random (once per codebook, however many agents share it): the floor the
//! codebook sets without RL.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use himaq_common::config::{self, PolicyOver, Protocol, TrainConfig, PRESET_ROWS};
use himaq_common::metrics::aggregate::{bootstrap_ci, interquartile_mean, mean_std, pooled_std};
use himaq_common::plot::{BarChart, LinePlot, Series};
use serde_json::Value;

use crate::cli::ReportArgs;

/// (key in eval.json, CSV column, label in tables and plots): the normalised
/// scores, then success at the final step (the paper's, via MAQ's
/// `human_similarity_utils.py`) and by D4RL's rule.
const METRICS: [(&str, &str, &str); 6] = [
    ("dtw_s", "DTW_s", "DTW_s"),
    ("dtw_a", "DTW_a", "DTW_a"),
    ("wd_s", "WD_s", "WD_s"),
    ("wd_a", "WD_a", "WD_a"),
    ("success_final", "success", "success"),
    ("success_d4rl", "success_d4rl", "success (D4RL)"),
];

/// A metric over one agent's seeds on one task.
#[derive(Debug, Clone, Copy)]
struct SeedStats {
    mean: f64,
    std: f64,
    ci: (f64, f64),
    /// From 5 seeds on.
    iqm: Option<f64>,
}

impl SeedStats {
    fn of(values: &[f64]) -> Self {
        let (mean, std) = mean_std(values);
        Self {
            mean,
            std,
            ci: bootstrap_ci(values),
            iqm: (values.len() >= 5).then(|| interquartile_mean(values)),
        }
    }
}

struct Evaluated {
    dir: PathBuf,
    agent: String,
    task: String,
    eval: Value,
    /// Success at the final step of the run's latest policy (`himaq eval
    /// --checkpoint latest`, `eval/latest.json`), where it was evaluated: beside
    /// `eval`'s, which scores the policy the 10-episode rounds picked, it
    /// shows what that choice changed.
    latest_success: Option<f64>,
    training: Training,
    /// False for a codebook's random-codes evaluation: nothing was trained, so
    /// the run's learning curves are not its.
    trained: bool,
    /// The training budget (None for BC and for a codebook's random codes).
    budget: Option<Budget>,
}

/// A run's configured length: macro decisions, or env steps for the agents
/// over primitive actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Budget {
    amount: u64,
    unit: &'static str,
}

impl Budget {
    fn of(cfg: &TrainConfig) -> Option<Self> {
        if cfg.train.algo == config::Algorithm::Bc {
            return None;
        }
        let unit = if cfg.acts_with_primitive_actions() {
            "env steps"
        } else {
            "decisions"
        };
        Some(Self {
            amount: cfg.train.macro_decisions,
            unit,
        })
    }
}

/// `3e5`, `2.5e5`, `1e6`; an amount with more than two significant digits as
/// it is.
fn short_amount(amount: u64) -> String {
    if amount == 0 {
        return "0".to_string();
    }
    let exponent = amount.ilog10();
    let scale = 10u64.pow(exponent);
    let tenths = 10 * amount / scale;
    if exponent < 3 || !(10 * amount).is_multiple_of(scale) {
        amount.to_string()
    } else if tenths.is_multiple_of(10) {
        format!("{}e{exponent}", tenths / 10)
    } else {
        format!("{}.{}e{exponent}", tenths / 10, tenths % 10)
    }
}

/// The agents' labels, with the budget inside the variant's parentheses for
/// every agent that appears at more than one budget in this report, on any
/// task (`HiMAQ+RLPD (LayerNorm critics, 3e5 decisions)`), so that runs of
/// different lengths are rows apart, and Average rows too, rather than pooled
/// into one mean. `runs`: (agent, budget) of each run.
fn labels_with_budgets(runs: &[(String, Option<Budget>)]) -> Vec<String> {
    runs.iter()
        .map(|(agent, budget)| {
            let Some(budget) = budget else {
                return agent.clone();
            };
            let mixed = runs
                .iter()
                .any(|(a, b)| a == agent && b.is_some_and(|b| b != *budget));
            if !mixed {
                return agent.clone();
            }
            let text = format!("{} {}", short_amount(budget.amount), budget.unit);
            match agent.strip_suffix(')') {
                Some(open) => format!("{open}, {text})"),
                None => format!("{agent} ({text})"),
            }
        })
        .collect()
}

/// What a run's evaluation rounds and value watch showed during training (from
/// its `metrics.jsonl`).
#[derive(Debug, Clone, Copy, Default)]
struct Training {
    /// Rounds with a result, and the highest and the last round's success (the
    /// final-step rule).
    rounds: usize,
    peak_success: f64,
    last_success: f64,
    /// Whether the batch mean Q ever passed, in size, the bound the rewards
    /// allow (`q_bound`, max |macro reward| / (1 - gamma)).
    q_past_bound: bool,
    /// The policy's entropy on the last line that logged one.
    last_entropy: Option<f64>,
    /// Whether the policy is over codes: a categorical's entropy has a floor
    /// of 0 that a collapse reaches, a Gaussian's has none.
    over_codes: bool,
}

/// Below this many nats a policy over codes has saturated onto one code per
/// state: its softmax passes almost no gradient, so it changes little, if at
/// all, until the critics' values for its codes move far apart.
const COLLAPSED_ENTROPY: f64 = 1e-6;

impl Training {
    fn read(dir: &Path, over_codes: bool) -> Self {
        let Ok(records) = himaq_learner::curves::read_metrics(dir) else {
            return Self::default();
        };
        let rounds: Vec<f64> = records
            .iter()
            .filter_map(|r| r.get("eval_success_final")?.as_f64())
            .collect();
        let q_past_bound = records.iter().any(|r| {
            matches!(
                (r.get("q_mean").and_then(Value::as_f64), r.get("q_bound").and_then(Value::as_f64)),
                (Some(q), Some(bound)) if q.abs() > bound
            )
        });
        Self {
            rounds: rounds.len(),
            peak_success: rounds.iter().copied().fold(f64::NAN, f64::max),
            last_success: rounds.last().copied().unwrap_or(f64::NAN),
            q_past_bound,
            last_entropy: records
                .iter()
                .rev()
                .find_map(|r| r.get("entropy")?.as_f64()),
            over_codes,
        }
    }

    fn collapsed(&self) -> bool {
        self.over_codes && self.last_entropy.is_some_and(|h| h < COLLAPSED_ENTROPY)
    }
}

pub(crate) fn agent_name(cfg: &TrainConfig) -> String {
    if cfg.train.algo == config::Algorithm::Bc {
        // No codebook, no RL: the protocol's switches do not reach it.
        return "BC".to_string();
    }
    // The reference is the same agent's section with its defaults.
    let mut defaults = TrainConfig::default();
    defaults.train.algo = cfg.train.algo;
    defaults.train.actions = cfg.train.actions;
    match (cfg.primitive_agent(), defaults.primitive_agent()) {
        (Some(config::PrimitiveAgent::Sac(ours)), Some(config::PrimitiveAgent::Sac(reference))) => {
            return primitive_agent_name(cfg.train.algo, ours, reference);
        }
        (Some(config::PrimitiveAgent::Iql(ours)), Some(config::PrimitiveAgent::Iql(reference))) => {
            return primitive_agent_name(cfg.train.algo, ours, reference);
        }
        _ => {}
    }
    let base = codebook_name(cfg);
    let algo = cfg.train.algo.name().to_uppercase();
    let mut variant = Vec::new();
    if cfg.train.policy_over == PolicyOver::Action && cfg.codebook.levels == 2 {
        variant.push("policy over A".to_string());
    }
    if cfg.train.protocol == Protocol::Ours {
        variant.push("ours".to_string());
    }
    variant.extend(preset_departures(cfg));
    let layer_norm = match cfg.train.algo {
        config::Algorithm::Iql => cfg.iql.critic_layer_norm,
        _ => cfg.sac.critic_layer_norm,
    };
    if layer_norm {
        variant.push("LayerNorm critics".to_string());
    }
    if variant.is_empty() {
        format!("{base}+{algo}")
    } else {
        format!("{base}+{algo} ({})", variant.join(", "))
    }
}

/// A codebook's row with codes drawn at random, with the preset keys the run
/// set otherwise that shape the codebook itself (its initialisation, its
/// windows), so that codebooks pretrained differently are rows apart.
fn random_codes_name(cfg: &TrainConfig) -> String {
    let base = format!("{} codebook, codes at random", codebook_name(cfg));
    let shaping: Vec<String> = preset_departures(cfg)
        .into_iter()
        .filter(|d| {
            ["run.", "codebook.", "data."]
                .iter()
                .any(|p| d.starts_with(p))
        })
        .collect();
    match shaping.is_empty() {
        true => base,
        false => format!("{base} ({})", shaping.join(", ")),
    }
}

/// HiMAQ's two codebook levels, or MAQ's one.
fn codebook_name(cfg: &TrainConfig) -> &'static str {
    if cfg.codebook.levels == 2 {
        "HiMAQ"
    } else {
        "MAQ"
    }
}

/// The paper's names for the agents over primitive actions ("RLPD", "SAC", "IQL"), with
/// every key of their section the run set otherwise than the reference does.
fn primitive_agent_name<C: serde::Serialize>(
    algo: config::Algorithm,
    primitive: &C,
    reference: &C,
) -> String {
    let table = |c: &C| toml::Table::try_from(c).expect("a config serialises");
    let (ours, theirs) = (table(primitive), table(reference));
    let departures: Vec<String> = ours
        .iter()
        .filter(|(key, value)| theirs.get(*key) != Some(value))
        .map(|(key, value)| format!("{key}={value}"))
        .collect();
    let name = algo.name().to_uppercase();
    if departures.is_empty() {
        name
    } else {
        format!("{name} ({})", departures.join(", "))
    }
}

/// `key=value` for each preset key the run set otherwise than its protocol does
/// (but the evaluation cadence, which picks when to look, not what is learnt).
fn preset_departures(cfg: &TrainConfig) -> Vec<String> {
    let table = toml::Table::try_from(cfg).expect("a config serialises");
    PRESET_ROWS
        .iter()
        .filter(|row| row.key != "train.eval_every_decisions")
        .filter_map(|row| {
            let (section, name) = row.key.split_once('.')?;
            let value = table.get(section)?.get(name)?;
            let preset = match cfg.train.protocol {
                Protocol::Paper => row.paper,
                Protocol::Ours => row.ours,
            };
            let expected: toml::Value =
                format!("v = {preset}").parse::<toml::Table>().ok()?["v"].clone();
            let same = match (
                value.as_float(),
                expected
                    .as_float()
                    .or(expected.as_integer().map(|i| i as f64)),
            ) {
                (Some(a), Some(b)) => a == b,
                _ => value == &expected,
            };
            (!same).then(|| format!("{}={}", row.key, value))
        })
        .collect()
}

/// Normalised score (or success) of one evaluation.
fn value(eval: &Value, key: &str) -> f64 {
    eval[key]["normalized"]
        .as_f64()
        .or_else(|| eval[key].as_f64())
        .unwrap_or(f64::NAN)
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let runs = load_runs(&args.runs)?;
    let out = match &args.out {
        Some(out) => out.clone(),
        None => {
            PathBuf::from("reports").join(format!("report-{}", himaq_common::run_dir::timestamp()))
        }
    };
    std::fs::create_dir_all(out.join("plots"))?;

    // (agent, task) -> runs
    let mut groups: BTreeMap<(String, String), Vec<&Evaluated>> = BTreeMap::new();
    for r in &runs {
        groups
            .entry((r.agent.clone(), r.task.clone()))
            .or_default()
            .push(r);
    }
    let table = Table::of(&groups);
    let mut md = table.markdown();
    md += &papers_rows(groups.keys());
    md += &training_markdown(&groups);
    md += &per_run_markdown(&runs);
    std::fs::write(out.join("report.md"), &md)?;
    std::fs::write(out.join("report.csv"), table.csv())?;
    write_plots(&out, &groups, &table.averages)?;
    print!("{md}");
    eprintln!("report written to {}", out.display());
    Ok(ExitCode::SUCCESS)
}

fn load_runs(dirs: &[PathBuf]) -> anyhow::Result<Vec<Evaluated>> {
    let mut runs = Vec::new();
    let mut random_codes = Vec::new();
    // (codebook, seed, task) whose random codes are in: agents of one seed share a codebook.
    let mut codebooks_seen = Vec::new();
    for dir in dirs {
        let cfg: TrainConfig = config::resolve(Some(&dir.join("config.toml")), &[])
            .with_context(|| format!("{} is not a training run", dir.display()))?;
        let eval_path = dir.join("eval/eval.json");
        let random_path = dir.join(format!("eval/{}.json", crate::eval_cmd::RANDOM_CODES));
        // A run evaluated only with --random-codes stands for its codebook alone.
        if eval_path.is_file() || !random_path.is_file() {
            let eval = read_eval(&eval_path).with_context(|| {
                format!(
                    "{} has no evaluation: run `himaq eval {}` first",
                    dir.display(),
                    dir.display()
                )
            })?;
            runs.push(Evaluated {
                dir: dir.clone(),
                agent: agent_name(&cfg),
                task: task_label(cfg.run.task.name(), &eval),
                eval,
                latest_success: read_latest_success(dir)?,
                training: Training::read(dir, !cfg.acts_with_primitive_actions()),
                trained: true,
                budget: Budget::of(&cfg),
            });
        }
        // Same codebook, same seed: the same episodes.
        let key = (
            cfg.train.pretrained.clone(),
            cfg.run.seed,
            cfg.run.task.name(),
        );
        if !random_path.is_file() || codebooks_seen.contains(&key) {
            continue;
        }
        codebooks_seen.push(key);
        let eval = read_eval(&random_path)?;
        random_codes.push(Evaluated {
            dir: dir.clone(),
            agent: random_codes_name(&cfg),
            task: task_label(cfg.run.task.name(), &eval),
            eval,
            latest_success: None,
            training: Training::default(),
            trained: false,
            budget: None,
        });
    }
    runs.extend(random_codes);
    let keys: Vec<_> = runs.iter().map(|r| (r.agent.clone(), r.budget)).collect();
    for (run, label) in runs.iter_mut().zip(labels_with_budgets(&keys)) {
        run.agent = label;
    }
    Ok(runs)
}

fn read_eval(path: &Path) -> anyhow::Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", path.display()))
}

/// `eval/latest.json`'s success at the final step; none where the latest
/// policy was not evaluated, an error naming the file where it is unreadable.
fn read_latest_success(dir: &Path) -> anyhow::Result<Option<f64>> {
    let path = dir.join("eval/latest.json");
    if !path.is_file() {
        return Ok(None);
    }
    let latest = read_eval(&path)?;
    let success = latest["success_final"]
        .as_f64()
        .with_context(|| format!("{} has no number `success_final`", path.display()))?;
    Ok(Some(success))
}

/// A task's name in the tables, marked where its scores are distances to
/// expert (policy) demonstrations rather than human ones.
fn task_label(task: &str, eval: &Value) -> String {
    match eval["demonstrations"].as_str() {
        Some(origin) if origin != "human" => format!("{task} ({EXPERT_MARK})"),
        _ => task.to_string(),
    }
}

/// How a task scored against recorded expert demonstrations is marked.
const EXPERT_MARK: &str = "expert demos";

/// One row per agent and task, then an Average row per agent.
struct Table {
    rows: Vec<Row>,
    averages: Vec<(String, Vec<(f64, f64)>)>,
}

struct Row {
    agent: String,
    task: String,
    seeds: usize,
    stats: Vec<SeedStats>,
    /// D4RL score and the four raw distances, seed means.
    extra: [f64; 5],
}

impl Table {
    fn of(groups: &BTreeMap<(String, String), Vec<&Evaluated>>) -> Self {
        let mut rows = Vec::new();
        for ((agent, task), members) in groups {
            let over_seeds = |f: &dyn Fn(&Value) -> f64| -> Vec<f64> {
                members.iter().map(|r| f(&r.eval)).collect()
            };
            let stats = METRICS
                .iter()
                .map(|(key, _, _)| SeedStats::of(&over_seeds(&|e| value(e, key))))
                .collect();
            let mean_of = |f: &dyn Fn(&Value) -> f64| mean_std(&over_seeds(f)).0;
            let raw = |k: &'static str| move |e: &Value| e[k]["raw"].as_f64().unwrap_or(f64::NAN);
            let extra = [
                mean_of(&|e| e["d4rl_score"].as_f64().unwrap_or(f64::NAN)),
                mean_of(&raw("dtw_s")),
                mean_of(&raw("dtw_a")),
                mean_of(&raw("wd_s")),
                mean_of(&raw("wd_a")),
            ];
            rows.push(Row {
                agent: agent.clone(),
                task: task.clone(),
                seeds: members.len(),
                stats,
                extra,
            });
        }
        let mut per_agent: BTreeMap<&str, Vec<&Row>> = BTreeMap::new();
        for row in &rows {
            per_agent.entry(&row.agent).or_default().push(row);
        }
        let averages = per_agent
            .iter()
            .map(|(agent, tasks)| {
                let avg = (0..METRICS.len())
                    .map(|k| {
                        let means: Vec<f64> = tasks.iter().map(|t| t.stats[k].mean).collect();
                        let stds: Vec<f64> = tasks.iter().map(|t| t.stats[k].std).collect();
                        (
                            means.iter().sum::<f64>() / means.len() as f64,
                            pooled_std(&stds),
                        )
                    })
                    .collect();
                (agent.to_string(), avg)
            })
            .collect();
        Self { rows, averages }
    }

    fn tasks_of(&self, agent: &str) -> usize {
        self.rows.iter().filter(|r| r.agent == agent).count()
    }

    fn markdown(&self) -> String {
        let mut md = String::from(
            "# HiMAQ report\n\nNormalised human-likeness scores (higher is better; 1 = the train-split demonstrations, people's or, on tasks marked (expert demos), an expert policy's; 0 = uniformly random actions) and success (the paper's: the goal achieved at the final step; D4RL's: on more than 25 steps), each as mean ± seed std [95% bootstrap confidence interval of the mean over seeds].\n\n| agent | task | seeds |",
        );
        for (_, _, label) in METRICS {
            md += &format!(" {label} |");
        }
        md += &format!("\n| --- | --- | --- |{}\n", " --- |".repeat(METRICS.len()));
        for row in &self.rows {
            md += &format!("| {} | {} | {} |", row.agent, row.task, row.seeds);
            for s in &row.stats {
                // One seed has neither a spread nor an interval to show.
                md += &match row.seeds {
                    1 => format!(" {:.2} (one seed) |", s.mean),
                    _ => format!(
                        " {:.2} ± {:.2} [{:.2}, {:.2}] |",
                        s.mean, s.std, s.ci.0, s.ci.1
                    ),
                };
            }
            md += "\n";
        }
        for (agent, avg) in &self.averages {
            let tasks = self.tasks_of(agent);
            let noun = if tasks == 1 { "task" } else { "tasks" };
            md += &format!("| **{agent}** | **Average** ({tasks} {noun}) | |");
            for (m, s) in avg {
                md += &format!(" **{m:.2}** ± {s:.2} |");
            }
            md += "\n";
        }
        if self.rows.iter().any(|r| r.task.contains(EXPERT_MARK)) {
            md += &format!("\nTasks marked ({EXPERT_MARK}) are scored against expert (DAPG policy) demonstrations recorded in the env, not human ones: there the human-likeness scores measure closeness to expert behaviour, and an Average over them mixes the two.\n");
        }
        let robust: Vec<&Row> = self
            .rows
            .iter()
            .filter(|r| r.stats[0].iqm.is_some())
            .collect();
        if !robust.is_empty() {
            md += "\nInterquartile means over seeds (the middle half of the seeds; rows with 5 or more seeds):\n\n| agent | task | seeds |";
            for (_, _, label) in METRICS {
                md += &format!(" {label} |");
            }
            md += &format!("\n| --- | --- | --- |{}\n", " --- |".repeat(METRICS.len()));
            for row in robust {
                md += &format!("| {} | {} | {} |", row.agent, row.task, row.seeds);
                for s in &row.stats {
                    md += &format!(" {:.2} |", s.iqm.unwrap_or(f64::NAN));
                }
                md += "\n";
            }
        }
        md
    }

    fn csv(&self) -> String {
        let mut csv = String::from("agent,task,seeds");
        for (_, column, _) in METRICS {
            csv += &format!(",{column},{column}_std,{column}_ci_low,{column}_ci_high,{column}_iqm");
        }
        csv += ",d4rl_score,raw_dtw_s,raw_dtw_a,raw_wd_s,raw_wd_a\n";
        let field = |x: Option<f64>| x.map_or(String::new(), |x| x.to_string());
        for row in &self.rows {
            csv += &format!("\"{}\",{},{}", row.agent, row.task, row.seeds);
            for s in &row.stats {
                csv += &format!(
                    ",{},{},{},{},{}",
                    s.mean,
                    s.std,
                    s.ci.0,
                    s.ci.1,
                    field(s.iqm)
                );
            }
            for x in row.extra {
                csv += &format!(",{x}");
            }
            csv += "\n";
        }
        for (agent, avg) in &self.averages {
            csv += &format!("\"{agent}\",Average,{}", self.tasks_of(agent));
            for (m, s) in avg {
                csv += &format!(",{m},{s},,,");
            }
            csv += ",,,,,\n";
        }
        csv
    }
}

/// The tasks of the paper's per-task rows, in their order there.
const PAPER_TASKS: [&str; 4] = ["door", "hammer", "pen", "relocate"];

/// One agent's published cells: per task (in `PAPER_TASKS` order) the
/// normalised DTW_s, DTW_a, WD_s, WD_a and success at the final step, each as
/// (mean, std over the paper's three seeds).
type PaperCells = [[(f64, f64); 5]; 4];

/// The HiMAQ paper's per-task rows, from its tables `table:rlpd_results`,
/// `table:sac_results` and `table:iql_results`: HiMAQ's own and, as the paper
/// quotes them, MAQ's (Guo et al.) and the baselines'. BC's row is the same in
/// all three tables.
#[rustfmt::skip]
const PAPER_ROWS: [(&str, PaperCells); 10] = [
    ("HiMAQ+RLPD", [
        [(0.83, 0.07), (0.93, 0.01), (0.76, 0.04), (0.79, 0.03), (0.96, 0.10)], // door
        [(0.67, 0.12), (0.94, 0.05), (0.79, 0.04), (0.88, 0.04), (0.62, 0.03)], // hammer
        [(0.61, 0.11), (0.64, 0.08), (0.62, 0.06), (0.69, 0.08), (0.64, 0.06)], // pen
        [(0.37, 0.07), (0.74, 0.01), (0.42, 0.07), (0.60, 0.05), (0.23, 0.05)], // relocate
    ]),
    ("HiMAQ+SAC", [
        [(0.83, 0.03), (0.92, 0.02), (0.75, 0.03), (0.80, 0.02), (0.60, 0.29)], // door
        [(0.64, 0.14), (0.92, 0.07), (0.67, 0.07), (0.82, 0.02), (0.00, 0.00)], // hammer
        [(0.58, 0.12), (0.58, 0.05), (0.61, 0.10), (0.67, 0.10), (0.51, 0.04)], // pen
        [(0.46, 0.07), (0.80, 0.05), (0.47, 0.08), (0.66, 0.05), (0.16, 0.08)], // relocate
    ]),
    ("HiMAQ+IQL", [
        [(0.87, 0.08), (0.96, 0.01), (0.77, 0.05), (0.82, 0.03), (0.95, 0.04)], // door
        [(0.68, 0.12), (0.94, 0.05), (0.73, 0.04), (0.87, 0.02), (0.87, 0.06)], // hammer
        [(0.57, 0.11), (0.60, 0.06), (0.61, 0.10), (0.68, 0.11), (0.66, 0.02)], // pen
        [(0.54, 0.10), (0.84, 0.04), (0.47, 0.05), (0.66, 0.02), (0.23, 0.05)], // relocate
    ]),
    ("MAQ+RLPD", [
        [(0.76, 0.04), (0.91, 0.05), (0.71, 0.03), (0.76, 0.03), (0.93, 0.05)], // door
        [(0.68, 0.17), (0.94, 0.07), (0.76, 0.04), (0.85, 0.03), (0.56, 0.37)], // hammer
        [(0.54, 0.18), (0.59, 0.13), (0.59, 0.12), (0.66, 0.14), (0.42, 0.05)], // pen
        [(0.27, 0.14), (0.69, 0.10), (0.38, 0.09), (0.55, 0.08), (0.17, 0.10)], // relocate
    ]),
    ("MAQ+SAC", [
        [(0.80, 0.08), (0.91, 0.03), (0.71, 0.08), (0.77, 0.07), (0.56, 0.50)], // door
        [(0.61, 0.21), (0.91, 0.10), (0.64, 0.12), (0.78, 0.11), (0.00, 0.00)], // hammer
        [(0.58, 0.17), (0.58, 0.11), (0.61, 0.12), (0.67, 0.14), (0.41, 0.01)], // pen
        [(0.25, 0.19), (0.66, 0.09), (0.40, 0.07), (0.61, 0.03), (0.14, 0.07)], // relocate
    ]),
    ("MAQ+IQL", [
        [(0.84, 0.06), (0.95, 0.01), (0.75, 0.05), (0.81, 0.03), (0.93, 0.04)], // door
        [(0.64, 0.17), (0.92, 0.06), (0.75, 0.03), (0.84, 0.02), (0.00, 0.00)], // hammer
        [(0.55, 0.17), (0.58, 0.09), (0.59, 0.13), (0.66, 0.15), (0.42, 0.07)], // pen
        [(0.52, 0.06), (0.82, 0.01), (0.47, 0.07), (0.65, 0.03), (0.20, 0.10)], // relocate
    ]),
    ("RLPD", [
        [(-0.06, 0.04), (0.28, 0.08), (-0.14, 0.04), (0.10, 0.02), (0.96, 0.07)], // door
        [(-0.03, 0.14), (0.37, 0.08), (-0.03, 0.08), (0.20, 0.03), (1.00, 0.00)], // hammer
        [(0.48, 0.24), (0.40, 0.17), (0.49, 0.08), (0.44, 0.12), (0.62, 0.09)], // pen
        [(0.03, 0.13), (0.32, 0.13), (0.02, 0.07), (0.20, 0.03), (0.14, 0.03)], // relocate
    ]),
    ("SAC", [
        [(-0.39, 0.10), (-0.25, 0.04), (-0.28, 0.02), (-0.15, 0.02), (0.43, 0.23)], // door
        [(-1.10, 0.35), (-0.33, 0.11), (-0.44, 0.09), (-0.19, 0.04), (0.01, 0.01)], // hammer
        [(0.06, 0.20), (-0.34, 0.16), (0.29, 0.10), (0.22, 0.15), (0.32, 0.09)], // pen
        [(-0.55, 0.20), (-0.10, 0.16), (-0.22, 0.06), (-0.05, 0.03), (0.00, 0.00)], // relocate
    ]),
    ("IQL", [
        [(0.43, 0.06), (0.61, 0.04), (0.48, 0.05), (0.50, 0.02), (0.16, 0.06)], // door
        [(-0.14, 0.34), (0.45, 0.20), (0.12, 0.13), (0.30, 0.10), (0.01, 0.01)], // hammer
        [(0.34, 0.09), (0.51, 0.05), (0.54, 0.11), (0.63, 0.12), (0.40, 0.05)], // pen
        [(0.20, 0.20), (0.51, 0.11), (0.36, 0.06), (0.50, 0.04), (0.00, 0.00)], // relocate
    ]),
    ("BC", [
        [(0.18, 0.09), (0.42, 0.13), (0.32, 0.05), (0.41, 0.08), (0.02, 0.01)], // door
        [(-0.16, 0.07), (0.47, 0.02), (0.11, 0.06), (0.30, 0.03), (0.00, 0.00)], // hammer
        [(0.53, 0.13), (0.58, 0.05), (0.59, 0.12), (0.65, 0.14), (0.40, 0.03)], // pen
        [(0.09, 0.14), (0.47, 0.15), (0.27, 0.15), (0.45, 0.12), (0.01, 0.02)], // relocate
    ]),

];

/// The paper's rows for the agents and tasks of this report, and its Average
/// row for an agent the report has on all four tasks: the mean over tasks and
/// the pooled seed std sqrt(mean s_i^2), the paper's own aggregate (its
/// `avgseed` macro) and the one this report's Average rows use.
fn papers_rows<'a>(agents_and_tasks: impl Iterator<Item = &'a (String, String)>) -> String {
    let mut tasks_of: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    let mut expert_demos = false;
    for (agent, task) in agents_and_tasks {
        expert_demos |= task.contains(EXPERT_MARK);
        let base = agent.split(" (").next().unwrap_or(agent);
        let plain = task.split(" (").next().unwrap_or(task);
        let tasks = tasks_of.entry(base).or_default();
        if !tasks.contains(&plain) {
            tasks.push(plain);
        }
    }
    let fmt = |cells: &[(f64, f64)]| -> String {
        cells
            .iter()
            .map(|(mean, std)| format!(" {mean:.2} ± {std:.2} |"))
            .collect()
    };
    let mut rows = String::new();
    for (agent, cells) in &PAPER_ROWS {
        let Some(tasks) = tasks_of.get(agent) else {
            continue;
        };
        for (task, task_cells) in PAPER_TASKS.iter().zip(cells) {
            if tasks.contains(task) {
                rows += &format!("| {agent} (paper) | {task} |{}\n", fmt(task_cells));
            }
        }
        if PAPER_TASKS.iter().all(|task| tasks.contains(task)) {
            rows += &format!(
                "| **{agent} (paper)** | **Average** (4 tasks) |{}\n",
                fmt(&paper_average(cells))
            );
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut md = String::from("\nThe HiMAQ paper's rows for these agents and tasks (normalised scores and success at the final step, each as mean ± std over its three seeds; MAQ's rows as the paper quotes them from Guo et al.):\n\n| agent | task | DTW_s | DTW_a | WD_s | WD_a | success |\n| --- | --- | --- | --- | --- | --- | --- |\n");
    md += &rows;
    if expert_demos {
        md += &format!("\nThe paper scores every task against human demonstrations; on the tasks marked ({EXPERT_MARK}) above, this report's human-likeness scores are against expert ones, so there only success compares with the paper's.\n");
    }
    md
}

/// Per metric, the mean of the paper's four task means and their pooled std.
fn paper_average(cells: &PaperCells) -> Vec<(f64, f64)> {
    (0..5)
        .map(|m| {
            let means: Vec<f64> = cells.iter().map(|task| task[m].0).collect();
            let stds: Vec<f64> = cells.iter().map(|task| task[m].1).collect();
            (
                means.iter().sum::<f64>() / means.len() as f64,
                pooled_std(&stds),
            )
        })
        .collect()
}

/// The evaluation rounds during training: the peak and the last round's success
/// (a run that learns and then collapses shows a high peak and a low last), and
/// how many runs' critics passed the bound their rewards allow and how many
/// policies over codes ended collapsed.
fn training_markdown(groups: &BTreeMap<(String, String), Vec<&Evaluated>>) -> String {
    let mut md = String::from("\nDuring training (the evaluation rounds, success at the final step; Q past bound: runs whose batch mean |Q| exceeded max |macro reward| / (1 - gamma) at some point; collapsed: runs over codes whose policy's last logged entropy is below 1e-6 nats; latest policy: the success of the policy at the end of training over the same final episodes, beside the table's of the policy the rounds picked):\n\n| agent | task | seeds | peak round | last round | Q past bound | collapsed | latest policy |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for ((agent, task), members) in groups {
        if members.iter().all(|r| r.training.rounds == 0) {
            continue; // no evaluation rounds: behaviour cloning
        }
        let over = |f: &dyn Fn(&Training) -> f64| -> Vec<f64> {
            members.iter().map(|r| f(&r.training)).collect()
        };
        let (peak, peak_std) = mean_std(&over(&|t| t.peak_success));
        let (last, last_std) = mean_std(&over(&|t| t.last_success));
        let past = members.iter().filter(|r| r.training.q_past_bound).count();
        let collapsed = if members.iter().any(|r| r.training.over_codes) {
            let n = members.iter().filter(|r| r.training.collapsed()).count();
            format!("{n} of {}", members.len())
        } else {
            "—".to_string()
        };
        md += &format!(
            "| {agent} | {task} | {} | {peak:.2} ± {peak_std:.2} | {last:.2} ± {last_std:.2} | {past} of {} | {collapsed} | {} |\n",
            members.len(),
            members.len(),
            latest_cell(members)
        );
    }
    md
}

/// The latest policies' success over an agent's seeds: mean ± std, with how
/// many runs it covers where some were not evaluated so.
fn latest_cell(members: &[&Evaluated]) -> String {
    let latest: Vec<f64> = members.iter().filter_map(|r| r.latest_success).collect();
    if latest.is_empty() {
        return "—".to_string();
    }
    let (mean, std) = mean_std(&latest);
    if latest.len() == members.len() {
        format!("{mean:.2} ± {std:.2}")
    } else {
        format!(
            "{mean:.2} ± {std:.2} ({} of {} runs)",
            latest.len(),
            members.len()
        )
    }
}

fn per_run_markdown(runs: &[Evaluated]) -> String {
    let mut md = String::from("\nRaw distances, success under both rules and the D4RL score per run, its evaluation rounds during training, and its latest policy's success at the final step:\n\n| run | agent | task | seed | DTW_s | DTW_a | WD_s | WD_a | success | success (D4RL) | D4RL score | rounds | peak round | last round | Q past bound | entropy (last) | latest policy |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for r in runs {
        let e = &r.eval;
        let raw = |k: &str| e[k]["raw"].as_f64().unwrap_or(f64::NAN);
        let num = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
        let t = r.training;
        let round = |v: f64| {
            if t.rounds == 0 {
                "—".to_string()
            } else {
                format!("{v:.2}")
            }
        };
        md += &format!(
            "| {} | {} | {} | {} | {:.1} | {:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {} | {} | {} | {} | {} | {} |\n",
            r.dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            r.agent,
            r.task,
            e["seed"],
            raw("dtw_s"),
            raw("dtw_a"),
            raw("wd_s"),
            raw("wd_a"),
            num("success_final"),
            num("success_d4rl"),
            num("d4rl_score"),
            t.rounds,
            round(t.peak_success),
            round(t.last_success),
            if t.q_past_bound { "yes" } else { "no" },
            t.last_entropy
                .map_or("—".to_string(), |h| format!("{h:.1e}")),
            r.latest_success
                .map_or("—".to_string(), |s| format!("{s:.2}")),
        );
    }
    md
}

fn write_plots(
    out: &Path,
    groups: &BTreeMap<(String, String), Vec<&Evaluated>>,
    averages: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<()> {
    let bars = BarChart {
        title: "Human-likeness and success per agent (average over tasks)".into(),
        y_label: "normalised score".into(),
        categories: METRICS
            .iter()
            .map(|(_, _, label)| label.to_string())
            .collect(),
        series: averages.to_vec(),
    };
    std::fs::write(out.join("plots/scores.svg"), bars.to_svg())?;
    for (key, title, file) in [
        ("return", "Training episode return", "return.svg"),
        (
            "success_d4rl",
            "Training success (D4RL rule)",
            "success.svg",
        ),
    ] {
        let plot = LinePlot {
            title: format!("{title}: mean ± std over seeds"),
            x_label: "macro decisions".into(),
            y_label: key.into(),
            series: groups
                .iter()
                .filter(|(_, members)| members.iter().all(|r| r.trained))
                .map(|((agent, task), members)| seed_band(&format!("{agent} {task}"), members, key))
                .collect(),
            log_y: false,
        };
        std::fs::write(out.join("plots").join(file), plot.to_svg())?;
    }
    Ok(())
}

/// Mean and mean +- std of `key` over the runs, on a common grid of macro
/// decisions (each run's curve interpolated linearly, up to the shortest run).
fn seed_band(name: &str, members: &[&Evaluated], key: &str) -> Series {
    let curves: Vec<Vec<(f64, f64)>> = members
        .iter()
        .filter_map(|r| read_curve(&r.dir, key).ok())
        .filter(|c| c.len() >= 2)
        .collect();
    let Some(end) = curves
        .iter()
        .map(|c| c.last().map_or(0.0, |p| p.0))
        .reduce(f64::min)
    else {
        return Series {
            name: name.into(),
            ..Default::default()
        };
    };
    let start = curves
        .iter()
        .map(|c| c[0].0)
        .fold(f64::NEG_INFINITY, f64::max);
    let grid: Vec<f64> = (0..=60)
        .map(|i| start + (end - start) * i as f64 / 60.0)
        .collect();
    let mut points = Vec::new();
    let mut band = Vec::new();
    for &x in &grid {
        let ys: Vec<f64> = curves.iter().map(|c| interpolate(c, x)).collect();
        let (m, s) = mean_std(&ys);
        points.push((x, m));
        band.push((x, m - s, m + s));
    }
    Series {
        name: name.into(),
        points,
        band,
    }
}

fn read_curve(dir: &Path, key: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    let records = himaq_learner::curves::read_metrics(dir)?;
    Ok(himaq_learner::curves::series(&records, key))
}

fn interpolate(curve: &[(f64, f64)], x: f64) -> f64 {
    match curve.iter().position(|p| p.0 >= x) {
        Some(0) => curve[0].1,
        Some(i) => {
            let ((x0, y0), (x1, y1)) = (curve[i - 1], curve[i]);
            if x1 == x0 {
                y1
            } else {
                y0 + (y1 - y0) * (x - x0) / (x1 - x0)
            }
        }
        None => curve[curve.len() - 1].1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latest_policy_s_success_is_read_where_it_was_evaluated() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read_latest_success(dir.path()).unwrap(), None);
        std::fs::create_dir_all(dir.path().join("eval")).unwrap();
        let latest = dir.path().join("eval/latest.json");
        std::fs::write(&latest, r#"{"success_final": 0.68, "success_d4rl": 0.7}"#).unwrap();
        assert_eq!(read_latest_success(dir.path()).unwrap(), Some(0.68));
        for corrupt in ["{\"success_fin", r#"{"success_final": "high"}"#] {
            std::fs::write(&latest, corrupt).unwrap();
            let err = format!("{:#}", read_latest_success(dir.path()).unwrap_err());
            assert!(err.contains("latest.json"), "{err}");
        }

        let run = |latest_success| Evaluated {
            dir: PathBuf::from("run"),
            agent: "HiMAQ+RLPD".into(),
            task: "door".into(),
            eval: Value::Null,
            latest_success,
            training: Training::default(),
            trained: true,
            budget: None,
        };
        let (a, b, none) = (run(Some(0.5)), run(Some(0.7)), run(None));
        assert_eq!(latest_cell(&[&a, &b]), "0.60 ± 0.14");
        assert_eq!(latest_cell(&[&a, &none]), "0.50 ± 0.00 (1 of 2 runs)");
        assert_eq!(latest_cell(&[&none]), "—");
    }

    #[test]
    fn papers_rows_follow_the_report_s_agents_and_tasks() {
        let keys = |pairs: &[(&str, &str)]| -> Vec<(String, String)> {
            pairs
                .iter()
                .map(|(a, t)| (a.to_string(), t.to_string()))
                .collect()
        };
        let door_only = keys(&[("HiMAQ+RLPD (LayerNorm critics)", "door"), ("BC", "door")]);
        let md = papers_rows(door_only.iter());
        assert!(
            md.contains("| HiMAQ+RLPD (paper) | door | 0.83 ± 0.07 |"),
            "{md}"
        );
        assert!(md.contains("| BC (paper) | door | 0.18 ± 0.09 |"), "{md}");
        assert!(!md.contains("hammer") && !md.contains("Average") && !md.contains("only success"));

        let all = keys(&[
            ("HiMAQ+RLPD", "door"),
            ("HiMAQ+RLPD", "hammer (expert demos)"),
            ("HiMAQ+RLPD", "pen (expert demos)"),
            ("HiMAQ+RLPD", "relocate (expert demos)"),
        ]);
        let md = papers_rows(all.iter());
        assert!(
            md.contains("| HiMAQ+RLPD (paper) | relocate | 0.37 ± 0.07 |"),
            "{md}"
        );
        // The paper's Average: success (0.96 + 0.62 + 0.64 + 0.23) / 4 = 0.61,
        // pooled std sqrt((0.10^2 + 0.03^2 + 0.06^2 + 0.05^2) / 4) = 0.07; its
        // text quotes the same means for H = 9 (0.62, 0.81, 0.65, 0.74, 0.61).
        assert!(
            md.contains("| **HiMAQ+RLPD (paper)** | **Average** (4 tasks) |"),
            "{md}"
        );
        assert!(
            md.trim_end()
                .lines()
                .any(|l| l.contains("**Average**") && l.ends_with("| 0.61 ± 0.07 |")),
            "{md}"
        );
        assert!(md.contains("only success compares"), "{md}");
        assert!(!md.contains("| MAQ+RLPD (paper)"), "{md}");
        assert!(
            papers_rows(keys(&[("HiMAQ codebook, codes at random", "door")]).iter()).is_empty()
        );
    }

    #[test]
    fn budgets_read_short() {
        for (amount, text) in [
            (1_000_000, "1e6"),
            (300_000, "3e5"),
            (250_000, "2.5e5"),
            (20_000, "2e4"),
            (123_456, "123456"),
            (500, "500"),
            (0, "0"),
        ] {
            assert_eq!(short_amount(amount), text, "{amount}");
        }
    }

    #[test]
    fn an_agent_at_two_budgets_is_two_rows() {
        let decisions = |amount| {
            Some(Budget {
                amount,
                unit: "decisions",
            })
        };
        let runs = [
            ("HiMAQ+RLPD".to_string(), decisions(300_000)),
            ("HiMAQ+RLPD".to_string(), decisions(1_000_000)),
            // A second run at 3e5 (another seed, or another task: the check
            // spans every task) gets the same label as the first.
            ("HiMAQ+RLPD".to_string(), decisions(300_000)),
            (
                "MAQ+RLPD (LayerNorm critics)".to_string(),
                decisions(300_000),
            ),
            (
                "MAQ+RLPD (LayerNorm critics)".to_string(),
                decisions(1_000_000),
            ),
            ("HiMAQ+SAC".to_string(), decisions(1_000_000)),
            ("BC".to_string(), None),
        ];
        assert_eq!(
            labels_with_budgets(&runs),
            [
                "HiMAQ+RLPD (3e5 decisions)",
                "HiMAQ+RLPD (1e6 decisions)",
                "HiMAQ+RLPD (3e5 decisions)",
                "MAQ+RLPD (LayerNorm critics, 3e5 decisions)",
                "MAQ+RLPD (LayerNorm critics, 1e6 decisions)",
                "HiMAQ+SAC",
                "BC",
            ]
        );
    }

    #[test]
    fn a_policy_over_codes_is_collapsed_when_its_last_entropy_is_near_zero() {
        let run = tempfile::tempdir().unwrap();
        let write = |entropies: &[f64]| {
            let lines: String = entropies
                .iter()
                .enumerate()
                .map(|(i, h)| {
                    format!("{{\"macro_decisions\":{i},\"updates\":{i},\"entropy\":{h}}}\n")
                })
                .collect();
            std::fs::write(run.path().join("metrics.jsonl"), lines).unwrap();
        };
        // Low once and recovered: not collapsed.
        write(&[0.5, 1e-9, 0.02]);
        assert!(!Training::read(run.path(), true).collapsed());
        write(&[0.5, 0.02, 2e-18]);
        let collapsed = Training::read(run.path(), true);
        assert_eq!(collapsed.last_entropy, Some(2e-18));
        assert!(collapsed.collapsed());
        // A Gaussian's entropy has no floor: never called collapsed.
        write(&[-3.0, -20.0]);
        assert!(!Training::read(run.path(), false).collapsed());
        // No metrics at all: nothing to say.
        std::fs::remove_file(run.path().join("metrics.jsonl")).unwrap();
        assert_eq!(Training::read(run.path(), true).last_entropy, None);
    }
}
