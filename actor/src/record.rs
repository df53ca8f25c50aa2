//! Demonstrations recorded from an expert policy: for tasks whose human
//! demonstrations are not at hand, DAPG's policies rolled out in these envs.
//!
//! Episode `i` resets with seed `seed + i`; at each step the policy's mean action
//! (plus, when asked, Gaussian noise of a fixed standard deviation, for diversity)
//! is recorded as taken, unclipped, as the human files record theirs, and the env
//! clips it. Each episode is a [`Demonstration`] with its `init_state_dict`, so
//! `himaq demos replay` re-simulates it exactly, and its origin says it is a
//! policy's. An episode the simulation cannot go on with is dropped and reported.

use himaq_common::demos::{DemoOrigin, Demonstration, Matrix};
use himaq_common::expert_policy::ExpertPolicy;
use himaq_common::seeds::derive_seed;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::env::{AdroitEnv, EnvError, EpisodeEnd};
use crate::resimulate::init_state_dict;

/// Tags the noise generator's seed apart from the reset seeds.
const NOISE_STREAM: u64 = 0x006e_6f69_7365;

/// How to roll the policy out.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    pub episodes: usize,
    /// Episode `i` resets with `seed + i`.
    pub seed: u64,
    /// The standard deviation of the Gaussian noise added to each action entry
    /// (0: the mean action, the policy's evaluation mode).
    pub noise_std: f64,
}

/// One recorded episode, as the notes and `--json` report it.
#[derive(Debug, Clone, Serialize)]
pub struct RolloutReport {
    pub episode: usize,
    pub reset_seed: u64,
    pub length: usize,
    #[serde(rename = "return")]
    pub return_: f64,
    pub goal_steps: usize,
    pub success_d4rl: bool,
    pub success_final: bool,
    /// The env's true terminal (pen dropped) ended the episode.
    pub terminated: bool,
    /// Why the simulation stopped, for an episode that was dropped.
    pub unstable: Option<String>,
}

/// Rolls `policy` out in `env`; `policy_label` describes the policy for the
/// demos' origin. Returns the kept demonstrations and a report per episode.
pub fn record(
    env: &mut AdroitEnv,
    policy: &ExpertPolicy,
    policy_label: &str,
    options: &RecordOptions,
) -> Result<(Vec<Demonstration>, Vec<RolloutReport>), EnvError> {
    let mut noise = ChaCha8Rng::seed_from_u64(derive_seed(&[options.seed, NOISE_STREAM]));
    let origin = DemoOrigin::ExpertPolicy {
        policy: describe(policy_label, options),
    };
    let mut demos = Vec::new();
    let mut reports = Vec::new();
    for episode in 0..options.episodes {
        let reset_seed = options.seed + episode as u64;
        let rollout = Rollout {
            episode,
            reset_seed,
            noise_std: options.noise_std,
            origin: &origin,
        };
        let (demo, report) = one_episode(env, policy, &rollout, &mut noise)?;
        if report.unstable.is_none() {
            demos.push(demo);
        }
        reports.push(report);
    }
    Ok((demos, reports))
}

/// The text a recorded demo's `policy` field holds.
fn describe(policy_label: &str, options: &RecordOptions) -> String {
    let action = if options.noise_std > 0.0 {
        format!(
            "mean action + N(0, {}^2) noise per entry",
            options.noise_std
        )
    } else {
        "mean action".to_string()
    };
    format!(
        "{policy_label}; {action}; reset seeds {} to {}",
        options.seed,
        options.seed + options.episodes.saturating_sub(1) as u64
    )
}

/// What one episode is rolled out with.
struct Rollout<'a> {
    episode: usize,
    reset_seed: u64,
    noise_std: f64,
    origin: &'a DemoOrigin,
}

fn one_episode(
    env: &mut AdroitEnv,
    policy: &ExpertPolicy,
    rollout: &Rollout,
    noise: &mut ChaCha8Rng,
) -> Result<(Demonstration, RolloutReport), EnvError> {
    let Rollout {
        episode,
        reset_seed,
        noise_std,
        origin,
    } = *rollout;
    let task = env.task();
    let mut observations = env.reset(Some(reset_seed)).to_vec();
    let init_state = init_state_dict(&env.get_state());
    let (mut actions, mut rewards) = (Vec::new(), Vec::new());
    let mut report = RolloutReport {
        episode,
        reset_seed,
        length: 0,
        return_: 0.0,
        goal_steps: 0,
        success_d4rl: false,
        success_final: false,
        terminated: false,
        unstable: None,
    };
    loop {
        let obs = &observations[observations.len() - task.obs_dim()..];
        let mut action = policy.mean_action(obs);
        if noise_std > 0.0 {
            action
                .iter_mut()
                .for_each(|a| *a += noise_std * standard_normal(noise));
        }
        let step = env.step(&action)?;
        if let Some(EpisodeEnd::Unstable(why)) = &step.end {
            report.unstable = Some(why.to_string());
            report.success_final = false;
            break;
        }
        actions.extend(action);
        rewards.push(step.reward);
        report.return_ += step.reward;
        report.goal_steps += usize::from(step.goal_achieved);
        report.success_final = step.goal_achieved;
        if step.end.is_some() {
            report.terminated = step.end == Some(EpisodeEnd::Terminated);
            break;
        }
        observations.extend_from_slice(env.observation());
    }
    report.length = rewards.len();
    report.success_d4rl = report.goal_steps > task.success_min_goal_steps();
    observations.truncate(report.length * task.obs_dim());
    let demo = Demonstration {
        observations: Matrix {
            rows: report.length,
            cols: task.obs_dim(),
            data: observations,
        },
        actions: Matrix {
            rows: report.length,
            cols: task.act_dim(),
            data: actions,
        },
        rewards: Some(rewards),
        init_state: Some(init_state),
        origin: origin.clone(),
    };
    Ok((demo, report))
}

/// One draw of N(0, 1) (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.gen::<f64>();
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
