//! The human data of the RL stage: each train-split demo window relabelled with
//! its policy code by the frozen encoder and Z codebook, paired with a reward, a
//! next state and a done flag as `HumanTransitions` says:
//! - `macro` (ours): the semantics of an online macro transition, (s_t, j*,
//!   r_t + ... + r_{t+H-1}, s_{t+H}, not done), windows inside one demo. A demo's
//!   end is where the person stopped, not a true terminal, so none is done;
//!   windows whose s_{t+H} lies past the demo are dropped.
//! - `maq`: what MAQ's code stores, over the train demos concatenated, each
//!   without its last step (D4RL's `qlearning_dataset` drops it: it has no next
//!   observation), so windows run across demo ends. RLPD
//!   (`RLPD_MAQ/replay_buffer/replay_buffer.py`, `D4RLGameDataset.__getitem__`):
//!   the one-step reward r_t, s_{t+1}, done at a demo's last step; demos shorter
//!   than H are skipped. IQL (`IQL/iql_MAQ_trainer.py`,
//!   `ReplayBuffer.load_d4rl_dataset`): r_t + ... + r_{t+H-1}, the next window's
//!   state s_{t+1}, not done, but the very last window: its own state, done.
//!
//! The agents over primitive actions need no relabelling: [`primitive_transitions`]
//! gives them the demos' one-step transitions.
use himaq_common::codebook::MacroVqVae;
use himaq_common::config::{Algorithm, HumanTransitions};
use himaq_common::demos::Demonstration;
use tch::{Kind, Tensor};

use crate::replay::{Replay, Row};

#[derive(Debug, thiserror::Error)]
pub enum HumanDataError {
    #[error("demo {episode} has no rewards: RLPD and IQL need the recorded per-step rewards")]
    NoRewards { episode: usize },
    #[error(
        "demo {episode} has {found}-dimensional observations, the codebook expects {expected}"
    )]
    ObservationDims {
        episode: usize,
        found: usize,
        expected: usize,
    },
    #[error("demo {episode} has {found}-dimensional actions, the codebook expects {expected}")]
    ActionDims {
        episode: usize,
        found: usize,
        expected: usize,
    },
    #[error("no demo in the train split is longer than H = {horizon} steps")]
    NoWindows { horizon: usize },
}

/// Human windows before relabelling, in f64 as the demos hold them.
#[derive(Default)]
struct Windows {
    states: Vec<f64>,
    /// N x (H * act_dim).
    macros: Vec<f64>,
    rewards: Vec<f64>,
    next_states: Vec<f64>,
    terminals: Vec<bool>,
}

/// Relabels the windows of `episodes` (indices into `demos`) into a replay
/// buffer, with `semantics` as `algo` uses them.
pub fn relabel(
    codebook: &MacroVqVae,
    demos: &[Demonstration],
    episodes: &[usize],
    semantics: HumanTransitions,
    algo: Algorithm,
) -> Result<Replay, HumanDataError> {
    let shape = &codebook.shape;
    let (horizon, obs_dim, act_dim) = (shape.horizon, shape.obs_dim, shape.act_dim);
    let mut rewards = Vec::with_capacity(episodes.len());
    for &episode in episodes {
        rewards.push(check_demo(&demos[episode], episode, obs_dim, act_dim)?);
    }
    let w = match semantics {
        HumanTransitions::Macro => macro_windows(demos, episodes, &rewards, horizon),
        HumanTransitions::Maq => maq_windows(demos, episodes, &rewards, horizon, algo),
    };
    let n = w.rewards.len();
    if n == 0 {
        return Err(HumanDataError::NoWindows { horizon });
    }
    let device = codebook.vs.device();
    let as_tensor = |v: &[f64], cols: usize| {
        Tensor::from_slice(v)
            .view([n as i64, cols as i64])
            .to_kind(shape.kind)
            .to(device)
    };
    let codes = codebook.policy_codes_for(
        &as_tensor(&w.states, obs_dim),
        &as_tensor(&w.macros, horizon * act_dim),
    );
    let codes =
        Vec::<i64>::try_from(codes.to_kind(Kind::Int64).to(tch::Device::Cpu)).expect("codes");
    let mut replay = Replay::new(n, obs_dim);
    let to_f32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    let (states, next_states) = (to_f32(&w.states), to_f32(&w.next_states));
    for i in 0..n {
        replay.push_row(Row {
            state: &states[i * obs_dim..(i + 1) * obs_dim],
            code: codes[i],
            reward: w.rewards[i] as f32,
            next_state: &next_states[i * obs_dim..(i + 1) * obs_dim],
            terminal: w.terminals[i],
        });
    }
    Ok(replay)
}

/// Reference RLPD's clip of the demonstrations' actions (`D4RLDataset`'s
/// `clip_to_eps`): inside (-1, 1), where its tanh-squashed policy has a density.
pub const TANH_ACTION_LIMIT: f64 = 1.0 - 1e-5;

/// The one-step transitions (s_t, a_t, r_t, s_{t+1}, not done) of `episodes`
/// (indices into `demos`), each demo without its last step (it has no next
/// observation), for the agents over primitive actions. As MAQ's copy of
/// reference RLPD reads its offline data (`rlpd/train_finetuning.py`,
/// `D4RLDataset`): no step done, since a demo's end is where the person
/// stopped, not a true terminal, and actions clipped to +-`action_limit` where
/// one is given (RLPD's [`TANH_ACTION_LIMIT`], inside its tanh's range; MAQ's
/// IQL baseline reads them as recorded).
pub fn primitive_transitions(
    demos: &[Demonstration],
    episodes: &[usize],
    (obs_dim, act_dim): (usize, usize),
    action_limit: Option<f64>,
) -> Result<Replay, HumanDataError> {
    let mut rewards = Vec::with_capacity(episodes.len());
    for &episode in episodes {
        rewards.push(check_demo(&demos[episode], episode, obs_dim, act_dim)?);
    }
    let n: usize = episodes
        .iter()
        .map(|&e| demos[e].len().saturating_sub(1))
        .sum();
    if n == 0 {
        return Err(HumanDataError::NoWindows { horizon: 1 });
    }
    let limit = action_limit.unwrap_or(f64::INFINITY);
    let mut replay = Replay::with_actions(n, obs_dim, act_dim);
    let to_f32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    for (&episode, demo_rewards) in episodes.iter().zip(&rewards) {
        let demo = &demos[episode];
        for t in 0..demo.len().saturating_sub(1) {
            let (state, next_state) = (
                to_f32(demo.observations.row(t)),
                to_f32(demo.observations.row(t + 1)),
            );
            let action: Vec<f32> = demo
                .actions
                .row(t)
                .iter()
                .map(|&a| a.clamp(-limit, limit) as f32)
                .collect();
            let row = Row {
                state: &state,
                code: 0,
                reward: demo_rewards[t] as f32,
                next_state: &next_state,
                terminal: false,
            };
            replay.push_row_with_action(row, &action);
        }
    }
    Ok(replay)
}

/// The demo's recorded rewards, once its dimensions are checked.
fn check_demo(
    demo: &Demonstration,
    episode: usize,
    obs_dim: usize,
    act_dim: usize,
) -> Result<&[f64], HumanDataError> {
    if demo.observations.cols != obs_dim {
        return Err(HumanDataError::ObservationDims {
            episode,
            found: demo.observations.cols,
            expected: obs_dim,
        });
    }
    if demo.actions.cols != act_dim {
        return Err(HumanDataError::ActionDims {
            episode,
            found: demo.actions.cols,
            expected: act_dim,
        });
    }
    demo.rewards
        .as_deref()
        .ok_or(HumanDataError::NoRewards { episode })
}

/// Ours: (s_t, a_{t..t+H}, r_t + ... + r_{t+H-1}, s_{t+H}, not done) inside each demo.
fn macro_windows(
    demos: &[Demonstration],
    episodes: &[usize],
    rewards: &[&[f64]],
    horizon: usize,
) -> Windows {
    let mut w = Windows::default();
    for (&episode, recorded) in episodes.iter().zip(rewards) {
        let demo = &demos[episode];
        let act_dim = demo.actions.cols;
        for t in 0..demo.len().saturating_sub(horizon) {
            w.states.extend_from_slice(demo.observations.row(t));
            w.macros
                .extend_from_slice(&demo.actions.data[t * act_dim..(t + horizon) * act_dim]);
            w.rewards.push(recorded[t..t + horizon].iter().sum::<f64>());
            w.next_states
                .extend_from_slice(demo.observations.row(t + horizon));
            w.terminals.push(false);
        }
    }
    w
}

/// MAQ's: over the demos concatenated, each without its last step.
fn maq_windows(
    demos: &[Demonstration],
    episodes: &[usize],
    rewards: &[&[f64]],
    horizon: usize,
    algo: Algorithm,
) -> Windows {
    // (demo, step, reward) of every step that has a next observation.
    let steps: Vec<(&Demonstration, usize, f64)> = episodes
        .iter()
        .zip(rewards)
        .map(|(&e, r)| (&demos[e], *r))
        // MAQ's RLPD dataset skips trajectories shorter than H.
        .filter(|(d, _)| algo != Algorithm::Rlpd || d.len().saturating_sub(1) >= horizon)
        .flat_map(|(d, r)| (0..d.len().saturating_sub(1)).map(move |t| (d, t, r[t])))
        .collect();
    let mut w = Windows::default();
    let windows = (steps.len() + 1).saturating_sub(horizon);
    for i in 0..windows {
        let (demo, t, reward) = steps[i];
        w.states.extend_from_slice(demo.observations.row(t));
        for &(d, u, _) in &steps[i..i + horizon] {
            w.macros.extend_from_slice(d.actions.row(u));
        }
        match algo {
            Algorithm::Iql => {
                w.rewards
                    .push(steps[i..i + horizon].iter().map(|s| s.2).sum::<f64>());
                let last = i + 1 == windows;
                let (next, at) = if last {
                    (demo, t)
                } else {
                    (steps[i + 1].0, steps[i + 1].1)
                };
                w.next_states.extend_from_slice(next.observations.row(at));
                w.terminals.push(last);
            }
            Algorithm::Bc => unreachable!("behaviour cloning learns from primitive actions"),
            Algorithm::Rlpd | Algorithm::Sac => {
                w.rewards.push(reward);
                w.next_states
                    .extend_from_slice(demo.observations.row(t + 1));
                w.terminals.push(t + 2 == demo.len());
            }
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use himaq_common::codebook::CodebookShape;
    use himaq_common::config::CodebookSection;
    use himaq_common::demos::Matrix;
    use tch::Device;

    fn demo(len: usize, rewards: bool) -> Demonstration {
        Demonstration {
            observations: Matrix {
                rows: len,
                cols: 3,
                data: (0..len * 3).map(|i| i as f64 * 0.01).collect(),
            },
            actions: Matrix {
                rows: len,
                cols: 2,
                data: (0..len * 2).map(|i| (i as f64 * 0.1).sin()).collect(),
            },
            rewards: rewards.then(|| (0..len).map(|t| t as f64).collect()),
            init_state: None,
            origin: Default::default(),
        }
    }

    fn codebook() -> MacroVqVae {
        let cfg = CodebookSection {
            horizon: 4,
            k: 4,
            alpha: 2,
            latent_dim: 8,
            hidden_dim: 16,
            ..Default::default()
        };
        MacroVqVae::new(CodebookShape::new(3, 2, &cfg), Device::Cpu)
    }

    #[test]
    fn macro_semantics_summed_rewards_and_the_state_h_steps_later() {
        let _guard = crate::torch_rng_lock();
        let model = codebook();
        let demos = [demo(10, true), demo(3, true), demo(7, true)];
        let replay = relabel(
            &model,
            &demos,
            &[0, 1, 2],
            HumanTransitions::Macro,
            Algorithm::Rlpd,
        )
        .unwrap();
        // 10 - 4 windows in demo 0, none in the 3-step demo, 7 - 4 in demo 2.
        assert_eq!(replay.len(), 6 + 3);
        // Window t = 2 of demo 0: rewards 2 + 3 + 4 + 5, next state = obs[6].
        assert_eq!(replay.rewards[2], 14.0);
        assert_eq!(&replay.next_states[2 * 3..3 * 3], &[0.18f32, 0.19, 0.2]);
        assert!(replay.terminals.iter().all(|&d| d == 0.0));
        // The codes are the frozen encoder's nearest subaction prototypes.
        let states = Tensor::from_slice(&demos[0].observations.data[..3])
            .view([1, 3])
            .to_kind(model.shape.kind);
        let macros = Tensor::from_slice(&demos[0].actions.data[..8])
            .view([1, 8])
            .to_kind(model.shape.kind);
        let j = model.policy_codes_for(&states, &macros).int64_value(&[0]);
        assert_eq!(replay.codes[0], j);
        assert!(replay.codes.iter().all(|&c| (0..8).contains(&c)));
    }

    /// Demo `tag`'s observation t is [tag + t, ...], its reward at t is tag + t.
    fn tagged(len: usize, tag: f64) -> Demonstration {
        Demonstration {
            observations: Matrix {
                rows: len,
                cols: 3,
                data: (0..len).flat_map(|t| [tag + t as f64; 3]).collect(),
            },
            actions: Matrix {
                rows: len,
                cols: 2,
                data: vec![0.1; len * 2],
            },
            rewards: Some((0..len).map(|t| tag + t as f64).collect()),
            init_state: None,
            origin: Default::default(),
        }
    }

    #[test]
    fn maq_rlpd_pairs_one_step_rewards_and_next_states_across_demos() {
        let _guard = crate::torch_rng_lock();
        let model = codebook();
        // Without their last steps: 5 + 5 steps, H = 4: 10 - 4 + 1 windows; the
        // 3-step demo (2 steps kept) is skipped as shorter than H.
        let demos = [tagged(6, 0.0), tagged(3, 50.0), tagged(6, 100.0)];
        let replay = relabel(
            &model,
            &demos,
            &[0, 1, 2],
            HumanTransitions::Maq,
            Algorithm::Rlpd,
        )
        .unwrap();
        assert_eq!(replay.len(), 7);
        assert_eq!(replay.rewards[..7], [0.0, 1.0, 2.0, 3.0, 4.0, 100.0, 101.0]);
        // Window 4 starts at demo 0's last kept step: done, next state obs[5].
        assert_eq!(replay.terminals[..7], [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(replay.next_states[4 * 3], 5.0);
        assert_eq!(replay.next_states[0], 1.0);
    }

    #[test]
    fn maq_iql_sums_h_rewards_with_the_next_windows_state() {
        let _guard = crate::torch_rng_lock();
        let model = codebook();
        let demos = [tagged(6, 0.0), tagged(4, 100.0)];
        let replay = relabel(
            &model,
            &demos,
            &[0, 1],
            HumanTransitions::Maq,
            Algorithm::Iql,
        )
        .unwrap();
        // Steps 0..5 of demo 0 then 100..103 of demo 1: 8 steps, 5 windows.
        assert_eq!(replay.len(), 5);
        assert_eq!(replay.rewards[0], 0.0 + 1.0 + 2.0 + 3.0);
        // Window 2 runs across the demos' join: steps 2, 3, 4, then 100.
        assert_eq!(replay.rewards[2], 2.0 + 3.0 + 4.0 + 100.0);
        assert_eq!(replay.next_states[2 * 3], 3.0);
        // Window 4, the last, starts at step 4: its own state, done.
        assert_eq!(replay.next_states[3 * 3], 4.0);
        assert_eq!(replay.states[4 * 3], 4.0);
        assert_eq!(replay.next_states[4 * 3], 4.0);
        assert_eq!(replay.terminals[..5], [0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn errors_name_the_demo() {
        let _guard = crate::torch_rng_lock();
        let model = codebook();
        let relabel = |demos: &[Demonstration], episodes: &[usize]| {
            relabel(
                &model,
                demos,
                episodes,
                HumanTransitions::Macro,
                Algorithm::Rlpd,
            )
        };
        let err = relabel(&[demo(10, true), demo(10, false)], &[0, 1]).unwrap_err();
        assert!(err.to_string().contains("demo 1 has no rewards"), "{err}");
        let err = relabel(&[demo(3, true)], &[0]).unwrap_err();
        assert!(matches!(err, HumanDataError::NoWindows { horizon: 4 }));
    }

    #[test]
    fn primitive_transitions_are_each_demo_step_but_the_last_with_clipped_actions() {
        let mut big = demo(4, true);
        big.actions.data[0] = 3.0;
        let demos = vec![demo(3, true), big];
        let replay =
            primitive_transitions(&demos, &[0, 1], (3, 2), Some(TANH_ACTION_LIMIT)).unwrap();
        assert_eq!(replay.len(), 2 + 3);
        assert_eq!(replay.act_dim(), 2);
        // Demo 1's first step: reward r_0, next state its row 1, the action clipped.
        assert_eq!(replay.rewards[2], 0.0);
        assert_eq!(
            replay.states[2 * 3..3 * 3],
            [0.0, 0.01, 0.02].map(|v: f64| v as f32)
        );
        assert_eq!(replay.next_states[2 * 3], 0.03);
        assert_eq!(replay.actions[2 * 2], (1.0 - 1e-5) as f32);
        assert!(replay.terminals.iter().all(|&d| d == 0.0));
        let as_recorded = primitive_transitions(&demos, &[0, 1], (3, 2), None).unwrap();
        assert_eq!(as_recorded.actions[2 * 2], 3.0);
        assert!(matches!(
            primitive_transitions(&[demo(3, false)], &[0], (3, 2), None),
            Err(HumanDataError::NoRewards { episode: 0 })
        ));
        assert!(matches!(
            primitive_transitions(&demos, &[0], (3, 5), None),
            Err(HumanDataError::ActionDims { found: 2, .. })
        ));
    }
}
