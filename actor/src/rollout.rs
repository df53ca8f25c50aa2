//! Whole evaluation episodes: reset with a seed, let the policy pick codes
//! (argmax when deterministic), decode each into H primitive actions, execute
//! them, and keep the state and action sequences that the human-likeness metrics
//! compare with the demonstrations. A policy over primitive actions (no
//! codebook) gives one action per decision (its tanh mean when deterministic).

use himaq_common::codebook::{MacroVqVae, PretrainedError};
use himaq_common::config::TrainConfig;
use himaq_common::messages::EpisodeSummary;
use himaq_common::policy::{PolicyHead, PolicyNet};
use rand::Rng;
use tch::{Device, Kind, Tensor};

use crate::env::{AdroitEnv, EnvError, EpisodeEnd, Start};

/// What a run's actors decide with, on the CPU: the frozen codebook and a policy
/// over its codes, or no codebook and a Gaussian policy over primitive
/// actions (the algorithm's head). The policy's weights are the constructor's until loaded.
pub fn acting_parts(cfg: &TrainConfig) -> Result<(Option<MacroVqVae>, PolicyNet), PretrainedError> {
    let (task, hidden) = (cfg.run.task, cfg.train.hidden_dim);
    if cfg.acts_with_primitive_actions() {
        let head = PolicyHead::primitive(cfg.train.algo, task.act_dim());
        let policy = PolicyNet::with_head(task.obs_dim(), head, hidden, Device::Cpu);
        return Ok((None, policy));
    }
    let codebook = MacroVqVae::load_for_training(cfg, Device::Cpu)?;
    let codes = codebook.shape.policy_codes();
    let policy = PolicyNet::new(task.obs_dim(), codes, hidden, Device::Cpu);
    Ok((Some(codebook), policy))
}

/// The primitive actions of one decision at `state`: the H a code chosen by
/// `policy` decodes into (H x act_dim, row-major) with a codebook, else the one
/// the Gaussian policy gives; and the code (0 without a codebook).
pub fn decide(
    codebook: Option<&MacroVqVae>,
    policy: &PolicyNet,
    state: &[f64],
    deterministic: bool,
    rng: &mut impl Rng,
) -> (usize, Vec<f64>) {
    match codebook {
        Some(codebook) => {
            let code = policy.choose(state, deterministic, rng);
            (code, decode_macro(codebook, state, code))
        }
        None => (0, policy.act(state, deterministic, rng)),
    }
}

/// The H primitive actions (H x act_dim, row-major) a code decodes into at `state`.
pub fn decode_macro(codebook: &MacroVqVae, state: &[f64], code: usize) -> Vec<f64> {
    let states = Tensor::from_slice(state)
        .to_kind(codebook.shape.kind)
        .unsqueeze(0);
    let decoded = codebook.decode_codes(&states, &Tensor::from_slice(&[code as i64]));
    Vec::<f64>::try_from(decoded.to_kind(Kind::Double).flatten(0, -1)).expect("decoded actions")
}

/// One finished episode.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// The observation before each executed primitive action.
    pub states: Vec<Vec<f64>>,
    /// The primitive actions as decoded (the env clips them to [-1, 1]); the
    /// demos record their actions unclipped too, and MAQ compares these.
    pub actions: Vec<Vec<f64>>,
    /// Each decision's code (0 for a decision of a policy over primitive actions).
    pub codes: Vec<usize>,
    pub episode_return: f64,
    pub goal_steps: usize,
    pub success_d4rl: bool,
    pub success_final: bool,
    pub unstable: bool,
}

impl Rollout {
    pub fn summary(&self, actor_id: u32, episode_id: u64, policy_version: u64) -> EpisodeSummary {
        EpisodeSummary {
            actor_id,
            evaluation: EpisodeSummary::SELECTION_EVALUATION,
            episode_id,
            env_steps: self.actions.len() as u64,
            macro_steps: self.codes.len() as u64,
            goal_steps: self.goal_steps as u64,
            episode_return: self.episode_return,
            success_d4rl: u32::from(self.success_d4rl),
            success_final: u32::from(self.success_final),
            unstable: u32::from(self.unstable),
            policy_version_pad: 0,
            policy_version,
        }
    }
}

/// Runs one episode from `start` (an evaluation's reset seed, or a given state
/// such as a demo's) to its end.
pub fn rollout(
    env: &mut AdroitEnv,
    codebook: Option<&MacroVqVae>,
    policy: &PolicyNet,
    start: Start<'_>,
    deterministic: bool,
    rng: &mut impl Rng,
) -> Result<Rollout, EnvError> {
    env.begin(start)?;
    let act_dim = env.task().act_dim();
    let mut out = Rollout {
        states: Vec::new(),
        actions: Vec::new(),
        codes: Vec::new(),
        episode_return: 0.0,
        goal_steps: 0,
        success_d4rl: false,
        success_final: false,
        unstable: false,
    };
    'episode: loop {
        let state = env.observation().to_vec();
        let (code, actions) = decide(codebook, policy, &state, deterministic, rng);
        out.codes.push(code);
        for action in actions.chunks_exact(act_dim) {
            out.states.push(env.observation().to_vec());
            out.actions.push(action.to_vec());
            let step = env.step(action)?;
            if let Some(end) = step.end {
                if matches!(end, EpisodeEnd::Unstable(_)) {
                    out.unstable = true;
                } else {
                    out.episode_return += step.reward;
                }
                break 'episode;
            }
            out.episode_return += step.reward;
        }
    }
    out.goal_steps = env.goal_steps();
    out.success_d4rl = env.success_d4rl();
    out.success_final = env.last_goal_achieved();
    Ok(out)
}
