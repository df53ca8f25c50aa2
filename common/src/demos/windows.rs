//! Train/test split by trajectory and H-step macro-action windows.

use rand::seq::SliceRandom;
use rand::SeedableRng;

use super::Demonstration;

/// Episode indices of the train and test splits: shuffled by `seed`, the first
/// `floor(fraction * n)` (at least 1, at most n - 1) go to train.
pub fn split_by_trajectory(
    episodes: usize,
    train_fraction: f64,
    seed: u64,
) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..episodes).collect();
    order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    let n_train = ((train_fraction * episodes as f64).floor() as usize)
        .clamp(1, episodes.saturating_sub(1).max(1));
    let test = order.split_off(n_train);
    (order, test)
}

/// Macro-action windows: state s_t with actions a_t..a_{t+H-1}, stride 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Windows {
    pub horizon: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// N x obs_dim.
    pub states: Vec<f64>,
    /// N x (H * act_dim), actions in time order.
    pub actions: Vec<f64>,
    /// The episode (index into the demo list) and step each window starts at.
    pub origin: Vec<(usize, usize)>,
}

impl Windows {
    pub fn len(&self) -> usize {
        self.origin.len()
    }

    pub fn is_empty(&self) -> bool {
        self.origin.is_empty()
    }

    /// Builds windows from the listed episodes. Inside episodes (the default, the
    /// tail shorter than H dropped) or, as MAQ does, over the episodes
    /// concatenated so that windows run across episode boundaries.
    pub fn build(
        demos: &[Demonstration],
        episodes: &[usize],
        horizon: usize,
        cross_episode: bool,
    ) -> Self {
        let (obs_dim, act_dim) = (demos[0].observations.cols, demos[0].actions.cols);
        let mut windows = Windows {
            horizon,
            obs_dim,
            act_dim,
            states: Vec::new(),
            actions: Vec::new(),
            origin: Vec::new(),
        };
        if cross_episode {
            // MAQ: one long sequence; every step with H actions after it starts a window.
            let steps: Vec<(usize, usize)> = episodes
                .iter()
                .flat_map(|&e| (0..demos[e].len()).map(move |t| (e, t)))
                .collect();
            for w in 0..steps.len().saturating_sub(horizon - 1) {
                let (e, t) = steps[w];
                windows
                    .states
                    .extend_from_slice(demos[e].observations.row(t));
                for &(e2, t2) in &steps[w..w + horizon] {
                    windows.actions.extend_from_slice(demos[e2].actions.row(t2));
                }
                windows.origin.push((e, t));
            }
        } else {
            for &e in episodes {
                let demo = &demos[e];
                for t in 0..(demo.len() + 1).saturating_sub(horizon) {
                    windows.states.extend_from_slice(demo.observations.row(t));
                    windows.actions.extend_from_slice(
                        &demo.actions.data[t * act_dim..(t + horizon) * act_dim],
                    );
                    windows.origin.push((e, t));
                }
            }
        }
        windows
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demos::Matrix;

    fn demo(len: usize, tag: f64) -> Demonstration {
        Demonstration {
            observations: Matrix {
                rows: len,
                cols: 2,
                data: (0..len * 2).map(|i| tag + i as f64).collect(),
            },
            actions: Matrix {
                rows: len,
                cols: 1,
                data: (0..len).map(|t| tag + t as f64).collect(),
            },
            rewards: None,
            init_state: None,
            origin: Default::default(),
        }
    }

    #[test]
    fn split_is_seeded_and_nine_to_one() {
        let (train, test) = split_by_trajectory(25, 0.9, 1);
        assert_eq!((train.len(), test.len()), (22, 3));
        assert_eq!(
            split_by_trajectory(25, 0.9, 1),
            (train.clone(), test.clone())
        );
        assert_ne!(split_by_trajectory(25, 0.9, 10).0, train);
        let mut all: Vec<usize> = train.into_iter().chain(test).collect();
        all.sort();
        assert_eq!(all, (0..25).collect::<Vec<_>>());
    }

    #[test]
    fn windows_stay_inside_episodes_by_default() {
        let demos = [demo(5, 0.0), demo(3, 100.0)];
        let w = Windows::build(&demos, &[0, 1], 3, false);
        assert_eq!(w.len(), 3 + 1);
        assert_eq!(w.origin, vec![(0, 0), (0, 1), (0, 2), (1, 0)]);
        assert_eq!(&w.actions[..3], &[0.0, 1.0, 2.0]);
        assert_eq!(&w.actions[9..12], &[100.0, 101.0, 102.0]);
        assert_eq!(&w.states[6..8], &[100.0, 101.0]);
    }

    #[test]
    fn cross_episode_windows_run_over_boundaries() {
        let demos = [demo(5, 0.0), demo(3, 100.0)];
        let w = Windows::build(&demos, &[0, 1], 3, true);
        assert_eq!(w.len(), 8 - 2);
        assert_eq!(w.origin[4], (0, 4));
        assert_eq!(&w.actions[12..15], &[4.0, 100.0, 101.0]);
    }
}
