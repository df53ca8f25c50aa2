//! One actor's acting: pick a code with the local policy, decode it with the
//! frozen codebook into H primitive actions, execute them (stopping early when
//! the episode ends), and return the macro transition. Without a codebook (the
//! agents over primitive actions) a decision is one primitive action, a
//! transition of horizon 1.

use himaq_common::codebook::MacroVqVae;
use himaq_common::messages::{EpisodeId, EpisodeSummary, Transition, TransitionFlags};
use himaq_common::policy::PolicyNet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{AdroitEnv, EnvError, EpisodeEnd, Start};
use crate::rollout::{self, decode_macro, Rollout};

pub use himaq_common::seeds::derive_seed;

pub struct MacroActor {
    pub actor_id: u32,
    run_seed: u64,
    pub env: AdroitEnv,
    /// None for a policy over primitive actions.
    codebook: Option<MacroVqVae>,
    pub policy: PolicyNet,
    pub policy_version: u64,
    rng: ChaCha8Rng,
    /// This process's generation (how many times this actor was restarted)
    /// and its current episode's number in it.
    generation: u64,
    episode_number: u64,
    macro_step: u32,
    episode_return: f64,
    pub env_steps: u64,
    pub macro_steps: u64,
    pub episodes: u64,
}

/// What one macro step produced.
pub struct MacroStep {
    pub transition: Transition,
    /// Set when the episode ended with this step.
    pub summary: Option<EpisodeSummary>,
}

impl MacroActor {
    pub fn new(
        actor_id: u32,
        run_seed: u64,
        env: AdroitEnv,
        codebook: Option<MacroVqVae>,
        policy: PolicyNet,
    ) -> Self {
        let mut actor = Self {
            actor_id,
            run_seed,
            env,
            codebook,
            policy,
            policy_version: 0,
            rng: ChaCha8Rng::seed_from_u64(derive_seed(&[run_seed, u64::from(actor_id), u64::MAX])),
            generation: 0,
            episode_number: 0,
            macro_step: 0,
            episode_return: 0.0,
            env_steps: 0,
            macro_steps: 0,
            episodes: 0,
        };
        actor.start_episode();
        actor
    }

    /// The current episode's id.
    pub fn episode_id(&self) -> EpisodeId {
        EpisodeId::new(self.actor_id, self.generation, self.episode_number)
    }

    /// Numbers episodes from the start of `generation` (a restarted actor is the
    /// next generation, so that ids never repeat).
    pub fn start_generation(&mut self, generation: u64) {
        self.generation = generation;
        self.episode_number = 0;
        self.start_episode();
    }

    fn start_episode(&mut self) {
        let seed = derive_seed(&[self.run_seed, self.episode_id().0]);
        self.env.reset(Some(seed));
        self.macro_step = 0;
        self.episode_return = 0.0;
    }

    /// One deterministic evaluation episode on `env` (not the training env, whose
    /// episode goes on afterwards untouched), with this actor's current policy.
    pub fn evaluate(&mut self, env: &mut AdroitEnv, seed: u64) -> Result<Rollout, EnvError> {
        rollout::rollout(
            env,
            self.codebook.as_ref(),
            &self.policy,
            Start::Seed(seed),
            true,
            &mut self.rng,
        )
    }

    /// The codes the policy chooses among (0 over primitive actions).
    pub fn codes(&self) -> usize {
        self.codebook
            .as_ref()
            .map_or(0, |codebook| codebook.shape.policy_codes())
    }

    /// One macro decision. `random` picks uniformly (the warm-up: a code, or a
    /// primitive action in [-1, 1]); otherwise the policy samples, or takes its
    /// argmax (its mean) when `deterministic`.
    pub fn step(&mut self, random: bool, deterministic: bool) -> Result<MacroStep, EnvError> {
        let state = self.env.observation().to_vec();
        let act_dim = self.env.task().act_dim();
        let (code, macro_actions) = match (&self.codebook, random) {
            (Some(codebook), true) => {
                let code = self.rng.gen_range(0..self.codes());
                (code, decode_macro(codebook, &state, code))
            }
            (None, true) => (
                0,
                (0..act_dim)
                    .map(|_| self.rng.gen_range(-1.0..=1.0))
                    .collect(),
            ),
            (codebook, false) => rollout::decide(
                codebook.as_ref(),
                &self.policy,
                &state,
                deterministic,
                &mut self.rng,
            ),
        };
        let horizon = macro_actions.len() / act_dim;

        let mut actions = vec![0f32; horizon * act_dim];
        let (mut reward, mut executed, mut end) = (0.0, 0, None);
        for (h, action) in macro_actions.chunks_exact(act_dim).enumerate() {
            let step = self.env.step(action)?;
            executed += 1;
            self.env_steps += 1;
            for (slot, a) in actions[h * act_dim..(h + 1) * act_dim]
                .iter_mut()
                .zip(action)
            {
                *slot = a.clamp(-1.0, 1.0) as f32;
            }
            if let Some(e) = step.end {
                if !matches!(e, EpisodeEnd::Unstable(_)) {
                    reward += step.reward;
                }
                end = Some(e);
                break;
            }
            reward += step.reward;
        }
        let flags = TransitionFlags {
            terminal: end == Some(EpisodeEnd::Terminated),
            time_limit: end == Some(EpisodeEnd::TimeLimit),
            unstable: matches!(end, Some(EpisodeEnd::Unstable(_))),
        };
        self.episode_return += reward;
        self.macro_steps += 1;
        let transition = Transition {
            actor_id: self.actor_id,
            episode_id: self.episode_id().0,
            step: self.macro_step,
            code: code as u32,
            policy_version: self.policy_version,
            reward,
            flags,
            executed: executed as u32,
            horizon: horizon as u32,
            state: state.iter().map(|&v| v as f32).collect(),
            next_state: self.env.observation().iter().map(|&v| v as f32).collect(),
            actions,
        };
        self.macro_step += 1;
        let summary = end.map(|_| {
            let summary = EpisodeSummary {
                actor_id: self.actor_id,
                evaluation: u32::from(deterministic),
                episode_id: self.episode_id().0,
                env_steps: self.env.steps() as u64,
                macro_steps: u64::from(self.macro_step),
                goal_steps: self.env.goal_steps() as u64,
                episode_return: self.episode_return,
                success_d4rl: u32::from(self.env.success_d4rl()),
                success_final: u32::from(self.env.last_goal_achieved()),
                unstable: u32::from(flags.unstable),
                policy_version_pad: 0,
                policy_version: self.policy_version,
            };
            self.episodes += 1;
            self.episode_number += 1;
            self.start_episode();
            summary
        });
        Ok(MacroStep {
            transition,
            summary,
        })
    }
}
