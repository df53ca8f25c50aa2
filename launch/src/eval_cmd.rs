//! `himaq eval RUN`: deterministic rollouts of a run's best (or latest) policy on
//! the final evaluation's seeds (a range apart from the seeds of the rounds that
//! picked the best checkpoint), success under both rules (`success` is the
//! paper's, at the final step), the D4RL normalised score, and
//! the human-likeness distances to the test-split demos, raw and normalised by
//! D_random (uniformly random primitive actions) and D_human (the train-split
//! demos against the test split). The two references are computed once per run
//! and cached in `<run>/eval/reference.json`; results go to `<run>/eval/eval.json`
//! and `eval.md` (the latest policy's to `latest.*`, IQL's offline one's to
//! `offline.*`; with `--random-codes`, codes drawn at random through the run's
//! codebook, to `random-codes.*`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use himaq_actor::assets;
use himaq_actor::env::{AdroitEnv, Start};
use himaq_actor::rollout;
use himaq_common::config::{self, Algorithm, EvalSeeds, TrainConfig};
use himaq_common::demos::{self, Demonstration};
use himaq_common::metrics::likeness::{self, Distances, DtwMode, Trajectory};
use himaq_common::seeds::{self, derive_seed, EvaluationPurpose, SeedRange};
use himaq_learner::algos::bc::BcPolicy;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::cli::{CheckpointChoice, DtwChoice, EvalArgs};

/// One rolled-out episode, reduced to what evaluation needs.
pub(crate) struct Episode {
    pub(crate) trajectory: Trajectory,
    pub(crate) episode_return: f64,
    pub(crate) success_d4rl: bool,
    pub(crate) success_final: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ReferenceKey {
    task: String,
    demos: PathBuf,
    train_episodes: Vec<usize>,
    test_episodes: Vec<usize>,
    dtw: DtwMode,
    random_episodes: usize,
    /// The first reset seed of the random episodes (the final evaluation's).
    first_seed: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct References {
    key: ReferenceKey,
    random: Distances,
    human: Distances,
    random_success_d4rl: f64,
}

pub fn run(args: &EvalArgs) -> anyhow::Result<ExitCode> {
    let run_dir = &args.run;
    let cfg: TrainConfig = config::resolve(Some(&run_dir.join("config.toml")), &[])
        .with_context(|| format!("{} is not a training run", run_dir.display()))?;
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let task = cfg.run.task;
    let threads = args
        .threads
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .max(1);
    tch::set_num_threads(1);
    let pretrained = himaq_common::codebook::pretrained_run(&cfg)?.to_path_buf();
    // Behaviour cloning has no evaluation rounds: its one policy is the latest.
    let selected = cfg.train.algo != Algorithm::Bc;
    let policy = match args.random_codes {
        true => {
            anyhow::ensure!(
                !cfg.acts_with_primitive_actions(),
                "--random-codes draws codes of the run's codebook, and {} acts without one (its agent: {})",
                run_dir.display(),
                crate::report_cmd::agent_name(&cfg)
            );
            None
        }
        false => Some(checkpoint(run_dir, args.checkpoint, selected)?),
    };
    let which = policy.as_ref().map_or(RANDOM_CODES, |(_, which)| *which);
    let source = demos::locate(task, args.demos.as_deref().or(cfg.data.demos.as_deref()))?;
    let (loaded, origin) = demos::load_one_origin(&source, task)?;
    let (train_eps, test_eps) = himaq_learner::pretrain::read_split(&pretrained, loaded.len())
        .with_context(|| format!("the demos in {}", source.path.display()))?;
    let as_trajectory = |d: &Demonstration| Trajectory {
        states: d.observations.data.clone(),
        actions: d.actions.data.clone(),
    };
    let test: Vec<Trajectory> = test_eps
        .iter()
        .map(|&e| as_trajectory(&loaded[e]))
        .collect();
    let train: Vec<Trajectory> = train_eps
        .iter()
        .map(|&e| as_trajectory(&loaded[e]))
        .collect();
    let mode = match args.dtw {
        DtwChoice::Exact => DtwMode::Exact,
        DtwChoice::Fast => DtwMode::Fast,
    };
    let (obs_dim, act_dim) = (task.obs_dim(), task.act_dim());
    // One trajectory's four distances to the test split.
    let to_test = |t: &Trajectory| -> anyhow::Result<Distances> {
        Ok(likeness::distances(t, &test, obs_dim, act_dim, mode)?)
    };
    let eval_dir = run_dir.join("eval");
    std::fs::create_dir_all(&eval_dir)?;

    let key = ReferenceKey {
        task: task.name().into(),
        demos: source.path.canonicalize().unwrap_or(source.path.clone()),
        train_episodes: train_eps.clone(),
        test_episodes: test_eps.clone(),
        dtw: mode,
        random_episodes: args.random_episodes,
        first_seed: EvaluationPurpose::Final.first_seed(cfg.run.seed),
    };
    let final_seeds = SeedRange {
        first: EvaluationPurpose::Final.first_seed(cfg.run.seed),
        count: args.episodes.max(args.random_episodes) as u64,
    };
    let selection_seeds = selection_seeds(run_dir, &cfg)?;
    if let Some(selection) = &selection_seeds {
        anyhow::ensure!(
            !selection.overlaps(&final_seeds),
            "the final evaluation's seeds {final_seeds:?} overlap the selection rounds' {selection:?}"
        );
    }
    let reference_file = eval_dir.join("reference.json");
    let cached: Option<References> = std::fs::read_to_string(&reference_file)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .filter(|r: &References| r.key == key);
    let references = match cached {
        Some(r) => {
            tracing::info!("D_random and D_human from {}", reference_file.display());
            r
        }
        None => {
            tracing::info!(
                "computing D_random ({} random episodes) and D_human ({} train demos)",
                args.random_episodes,
                train.len()
            );
            let random = parallel(args.random_episodes, threads, |i| {
                random_episode(&cfg, final_seeds.seed(i as u64), i)
            })?;
            let random_d = parallel(random.len(), threads, |i| to_test(&random[i].trajectory))?;
            let human_d = parallel(train.len(), threads, |i| to_test(&train[i]))?;
            let r = References {
                key,
                random: Distances::mean(&random_d),
                human: Distances::mean(&human_d),
                random_success_d4rl: random.iter().filter(|e| e.success_d4rl).count() as f64
                    / random.len().max(1) as f64,
            };
            himaq_common::run_dir::write_atomically(
                &reference_file,
                serde_json::to_string_pretty(&r)?,
            )?;
            r
        }
    };

    match &policy {
        Some((path, _)) => tracing::info!(
            "{} deterministic episodes with the {which} policy ({})",
            args.episodes,
            path.display()
        ),
        None => tracing::info!(
            "{} episodes of codes drawn uniformly at random, decoded by {}",
            args.episodes,
            pretrained.display()
        ),
    }
    let episodes = parallel(args.episodes, threads, |i| {
        let seed = final_seeds.seed(i as u64);
        match &policy {
            Some((path, _)) => agent_episode(&cfg, path, Start::Seed(seed)),
            None => random_code_episode(&cfg, seed),
        }
    })?;
    let per_episode = parallel(episodes.len(), threads, |i| {
        to_test(&episodes[i].trajectory)
    })?;
    let raw = Distances::mean(&per_episode);
    let normalized = raw.normalized(&references.random, &references.human);
    let n = episodes.len() as f64;
    let mean_return = episodes.iter().map(|e| e.episode_return).sum::<f64>() / n;
    let pair = |raw: f64, norm: f64| serde_json::json!({ "raw": raw, "normalized": norm });
    let success_final = episodes.iter().filter(|e| e.success_final).count() as f64 / n;
    let played = SeedRange {
        count: episodes.len() as u64,
        ..final_seeds
    };
    let result = serde_json::json!({
        "task": task.name(), "algo": cfg.train.algo.name(), "levels": cfg.codebook.levels, "seed": cfg.run.seed,
        "actions": if cfg.acts_with_primitive_actions() { "primitive" } else { "codes" },
        "protocol": cfg.train.protocol.name(),
        "episodes": episodes.len(),
        "success": success_final,
        "success_rule": SUCCESS_RULE,
        "success_d4rl": episodes.iter().filter(|e| e.success_d4rl).count() as f64 / n,
        "success_final": success_final,
        "d4rl_score": task.d4rl_score(mean_return),
        "return": mean_return,
        "dtw_s": pair(raw.dtw_s, normalized.dtw_s), "dtw_a": pair(raw.dtw_a, normalized.dtw_a),
        "wd_s": pair(raw.wd_s, normalized.wd_s), "wd_a": pair(raw.wd_a, normalized.wd_a),
        "dtw_mode": mode, "checkpoint": which, "policy": policy.as_ref().map(|(path, _)| path),
        "reference": { "random": references.random, "human": references.human, "random_episodes": args.random_episodes, "random_success_d4rl": references.random_success_d4rl },
        "test_episodes": test_eps,
        "demonstrations": origin.label(),
        "demonstrations_detail": match &origin {
            demos::DemoOrigin::ExpertPolicy { policy } => serde_json::json!(policy),
            demos::DemoOrigin::Human => serde_json::json!(null),
        },
        "episode_seeds": {
            "final": played,
            "selection": selection_seeds,
            "rule": "an episode resets with one seed of a range; the final evaluation's range starts at derive_seed(run seed, \"final\"), the selection rounds' at derive_seed(run seed, \"select\"), and the two never overlap",
        },
    });
    let stem = match &policy {
        Some(_) => results_stem(args.checkpoint),
        None => RANDOM_CODES,
    };
    let json_path = eval_dir.join(format!("{stem}.json"));
    himaq_common::run_dir::write_atomically(&json_path, serde_json::to_string_pretty(&result)?)?;
    let table = markdown(&result);
    himaq_common::run_dir::write_atomically(&eval_dir.join(format!("{stem}.md")), &table)?;
    tracing::info!("results in {} and {stem}.md", json_path.display());
    if args.json {
        println!("{result}");
    } else {
        print!("{table}");
    }
    Ok(ExitCode::SUCCESS)
}

/// The name of `--random-codes` results: their `checkpoint` and their files' stem.
pub(crate) const RANDOM_CODES: &str = "random-codes";

/// What `success` in the results means.
const SUCCESS_RULE: &str = "final step: goal achieved at the last step of the episode, as the paper counts it (MAQ's human_similarity_utils.py); success_d4rl is D4RL's rule (goal achieved on more than 25 steps)";

/// The seeds every selection round of the run played, as one range (None for a
/// run that never evaluated, or whose checkpoint predates seed ranges).
fn selection_seeds(run_dir: &Path, cfg: &TrainConfig) -> anyhow::Result<Option<SeedRange>> {
    let state = run_dir.join("checkpoints/resume/state.json");
    let Ok(text) = std::fs::read_to_string(&state) else {
        return Ok(None);
    };
    let state: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("reading {}", state.display()))?;
    let Some(rounds) = state["rounds_opened"].as_u64() else {
        return Ok(None);
    };
    let per_round = cfg.train.eval_episodes as u64;
    let fresh = cfg.train.eval_seeds == EvalSeeds::Fresh;
    let count = if fresh { rounds * per_round } else { per_round };
    Ok((rounds > 0).then(|| SeedRange {
        count,
        ..seeds::selection_round(cfg.run.seed, 0, per_round, fresh)
    }))
}

fn markdown(r: &serde_json::Value) -> String {
    let f = |v: &serde_json::Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.3}"));
    let acting = match r["actions"].as_str() {
        Some("primitive") => "primitive actions".to_string(),
        _ => format!("levels {}", r["levels"]),
    };
    let mut out = format!(
        "{} {} ({acting}), seed {}, {} episodes, {} policy, DTW {}\n\n",
        r["task"].as_str().unwrap_or(""),
        r["algo"].as_str().unwrap_or(""),
        r["seed"],
        r["episodes"],
        r["checkpoint"].as_str().unwrap_or(""),
        r["dtw_mode"].as_str().unwrap_or("")
    );
    out += "| success (final step, the paper's) | success (D4RL rule) | D4RL score | return |\n| --- | --- | --- | --- |\n";
    out += &format!(
        "| {} | {} | {:.1} | {:.1} |\n\n",
        f(&r["success_final"]),
        f(&r["success_d4rl"]),
        r["d4rl_score"].as_f64().unwrap_or(f64::NAN),
        r["return"].as_f64().unwrap_or(f64::NAN)
    );
    if r["demonstrations"].as_str().is_some_and(|d| d != "human") {
        out += &format!(
            "The distances are to {} demonstrations recorded in this env, not human ones: they measure closeness to expert behaviour. D_human is then the train-split rollouts against the test split.\n\n",
            r["demonstrations"].as_str().unwrap_or("")
        );
    }
    out += "| distance | agent (raw) | normalised | D_random | D_human |\n| --- | --- | --- | --- | --- |\n";
    for key in ["dtw_s", "dtw_a", "wd_s", "wd_a"] {
        out += &format!(
            "| {} | {} | {} | {} | {} |\n",
            match key {
                "dtw_s" => "DTW_s",
                "dtw_a" => "DTW_a",
                "wd_s" => "WD_s",
                _ => "WD_a",
            },
            f(&r[key]["raw"]),
            f(&r[key]["normalized"]),
            f(&r["reference"]["random"][key]),
            f(&r["reference"]["human"][key])
        );
    }
    out
}

/// The file name (without extension) of a choice's results in `<run>/eval/`: the
/// best policy's are `eval.*`, the interface's name that `himaq report` reads, and
/// each other choice has its own, so evaluating the latest policy after the best
/// one overwrites nothing.
fn results_stem(choice: CheckpointChoice) -> &'static str {
    match choice {
        CheckpointChoice::Best => "eval",
        CheckpointChoice::Latest => "latest",
        CheckpointChoice::Offline => "offline",
    }
}

/// The policy file: `checkpoints/best/` when asked and present, else the latest;
/// or the offline stage's, which must exist when asked for.
pub(crate) fn checkpoint(
    run_dir: &Path,
    choice: CheckpointChoice,
    selected: bool,
) -> anyhow::Result<(PathBuf, &'static str)> {
    let best = run_dir.join("checkpoints/best/policy.safetensors");
    let latest = run_dir.join("checkpoints/policy.safetensors");
    if choice == CheckpointChoice::Offline {
        let offline = run_dir.join("checkpoints/offline/policy.safetensors");
        anyhow::ensure!(
            offline.is_file(),
            "{} has no offline-stage policy (checkpoints/offline/policy.safetensors): only IQL runs whose offline stage finished have one",
            run_dir.display()
        );
        return Ok((offline, "offline"));
    }
    if choice == CheckpointChoice::Best && best.is_file() {
        return Ok((best, "best"));
    }
    anyhow::ensure!(
        latest.is_file(),
        "{} has no policy checkpoint (checkpoints/policy.safetensors): has it trained?",
        run_dir.display()
    );
    if choice == CheckpointChoice::Best && selected {
        tracing::warn!(
            "no best checkpoint (no evaluation round finished): evaluating the latest policy"
        );
    }
    Ok((latest, "latest"))
}

/// Runs `f(0..n)` over `threads` threads, results in index order.
pub(crate) fn parallel<T: Send>(
    n: usize,
    threads: usize,
    f: impl Fn(usize) -> anyhow::Result<T> + Sync,
) -> anyhow::Result<Vec<T>> {
    let mut slots: Vec<Option<anyhow::Result<T>>> = (0..n).map(|_| None).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(&mut slots);
    std::thread::scope(|scope| {
        for _ in 0..threads.min(n.max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let r = f(i);
                results.lock().expect("results")[i] = Some(r);
            });
        }
    });
    slots
        .into_iter()
        .map(|r| r.expect("every index ran"))
        .collect()
}

fn flatten(rows: Vec<Vec<f64>>) -> Vec<f64> {
    rows.into_iter().flatten().collect()
}

/// The run's deterministic episode from `start` (an evaluation seed, or a
/// demo's initial state for clips that share a human's start).
pub(crate) fn agent_episode(
    cfg: &TrainConfig,
    policy_path: &Path,
    start: Start<'_>,
) -> anyhow::Result<Episode> {
    if cfg.train.algo == Algorithm::Bc {
        return cloned_episode(cfg, policy_path, start);
    }
    let task = cfg.run.task;
    let (codebook, mut policy) = rollout::acting_parts(cfg)?;
    policy
        .vs
        .load(policy_path)
        .with_context(|| format!("loading {}", policy_path.display()))?;
    let mut env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let r = rollout::rollout(&mut env, codebook.as_ref(), &policy, start, true, &mut rng)?;
    Ok(Episode::of(r))
}

/// Codes drawn uniformly at random from an evaluation seed's start, decoded by
/// the run's codebook: what the codebook does with no policy to choose for it.
fn random_code_episode(cfg: &TrainConfig, seed: u64) -> anyhow::Result<Episode> {
    let (codebook, policy) = rollout::acting_parts(cfg)?;
    // Zero weights give every code the same logit, so sampling the policy draws
    // codes uniformly, as the warm-up does.
    tch::no_grad(|| {
        for mut variable in policy.vs.trainable_variables() {
            let _ = variable.zero_();
        }
    });
    let mut env = AdroitEnv::new(cfg.run.task, &assets::locate(cfg.data.assets.as_deref())?)?;
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(derive_seed(&[cfg.run.seed, 0x636f6465, seed]));
    let start = Start::Seed(seed);
    let r = rollout::rollout(&mut env, codebook.as_ref(), &policy, start, false, &mut rng)?;
    Ok(Episode::of(r))
}

impl Episode {
    fn of(r: rollout::Rollout) -> Self {
        Self {
            episode_return: r.episode_return,
            success_d4rl: r.success_d4rl,
            success_final: r.success_final,
            trajectory: Trajectory {
                states: flatten(r.states),
                actions: flatten(r.actions),
            },
        }
    }
}

/// Behaviour cloning's deterministic actions, one primitive step per decision.
fn cloned_episode(
    cfg: &TrainConfig,
    policy_path: &Path,
    start: Start<'_>,
) -> anyhow::Result<Episode> {
    let task = cfg.run.task;
    let policy = BcPolicy::load(
        policy_path,
        task.obs_dim(),
        task.act_dim(),
        cfg.bc.hidden_dim,
    )
    .with_context(|| format!("loading {}", policy_path.display()))?;
    let mut env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    env.begin(start)?;
    primitive_episode(&mut env, |observation| policy.act(observation))
}

/// One episode from the env's current start, `act` choosing each primitive action.
fn primitive_episode(
    env: &mut AdroitEnv,
    mut act: impl FnMut(&[f64]) -> Vec<f64>,
) -> anyhow::Result<Episode> {
    let (mut states, mut actions, mut episode_return) = (Vec::new(), Vec::new(), 0.0);
    loop {
        let action = act(env.observation());
        states.extend_from_slice(env.observation());
        actions.extend_from_slice(&action);
        let step = env.step(&action)?;
        episode_return += step.reward;
        if step.end.is_some() {
            break;
        }
    }
    Ok(Episode {
        trajectory: Trajectory { states, actions },
        episode_return,
        success_d4rl: env.success_d4rl(),
        success_final: env.last_goal_achieved(),
    })
}

/// Uniformly random primitive actions from an evaluation episode's start state.
fn random_episode(cfg: &TrainConfig, seed: u64, index: usize) -> anyhow::Result<Episode> {
    let task = cfg.run.task;
    let mut env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    env.reset(Some(seed));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(derive_seed(&[
        cfg.run.seed,
        0x726e64,
        index as u64,
    ]));
    primitive_episode(&mut env, |_| {
        (0..task.act_dim())
            .map(|_| rng.gen_range(-1.0..=1.0))
            .collect()
    })
}
