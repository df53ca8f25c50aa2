//! The human data of the RL stage: each train-split demo window relabelled with
//! its policy code by the frozen encoder and Z codebook, with the semantics of an
//! online macro transition: (s_t, j*, r_t + ... + r_{t+H-1}, s_{t+H}, done).
//! (MAQ pairs the code with the single-step reward and next state; we do not.)
//! A demo's end is where the person stopped, not a true terminal, so no human
//! transition is terminal; windows whose s_{t+H} lies past the demo are dropped.

use himaq_common::codebook::MacroVqVae;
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

/// Relabels the windows of `episodes` (indices into `demos`) into a replay buffer.
pub fn relabel(
    codebook: &MacroVqVae,
    demos: &[Demonstration],
    episodes: &[usize],
) -> Result<Replay, HumanDataError> {
    let shape = &codebook.shape;
    let (horizon, obs_dim, act_dim) = (shape.horizon, shape.obs_dim, shape.act_dim);
    let mut states = Vec::new();
    let mut macros = Vec::new();
    let mut rewards = Vec::new();
    let mut next_states = Vec::new();
    for &episode in episodes {
        let demo = &demos[episode];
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
        let recorded = demo
            .rewards
            .as_ref()
            .ok_or(HumanDataError::NoRewards { episode })?;
        for t in 0..demo.len().saturating_sub(horizon) {
            states.extend_from_slice(demo.observations.row(t));
            macros.extend_from_slice(&demo.actions.data[t * act_dim..(t + horizon) * act_dim]);
            rewards.push(recorded[t..t + horizon].iter().sum::<f64>());
            next_states.extend_from_slice(demo.observations.row(t + horizon));
        }
    }
    let n = rewards.len();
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
        &as_tensor(&states, obs_dim),
        &as_tensor(&macros, horizon * act_dim),
    );
    let codes =
        Vec::<i64>::try_from(codes.to_kind(Kind::Int64).to(tch::Device::Cpu)).expect("codes");
    let mut replay = Replay::new(n, obs_dim);
    let to_f32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    let (states, next_states) = (to_f32(&states), to_f32(&next_states));
    for i in 0..n {
        replay.push_row(Row {
            state: &states[i * obs_dim..(i + 1) * obs_dim],
            code: codes[i],
            reward: rewards[i] as f32,
            next_state: &next_states[i * obs_dim..(i + 1) * obs_dim],
            terminal: false,
        });
    }
    Ok(replay)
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
        let replay = relabel(&model, &demos, &[0, 1, 2]).unwrap();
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

    #[test]
    fn errors_name_the_demo() {
        let _guard = crate::torch_rng_lock();
        let model = codebook();
        let err = relabel(&model, &[demo(10, true), demo(10, false)], &[0, 1]).unwrap_err();
        assert!(err.to_string().contains("demo 1 has no rewards"), "{err}");
        let err = relabel(&model, &[demo(3, true)], &[0]).unwrap_err();
        assert!(matches!(err, HumanDataError::NoWindows { horizon: 4 }));
    }
}
