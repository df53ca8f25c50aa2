//! The human-likeness distances of one agent episode against the test demos, as
//! MAQ defines them: DTW_s and DTW_a average the DTW distance to each test demo's
//! state (action) sequence; WD_s and WD_a are the EMD between the episode's points
//! and all test demos' points together, after standardising both with their
//! union's mean and std. And the normalised score (higher is better):
//! (D_random - D_agent) / (D_random - D_human).

use serde::{Deserialize, Serialize};

use super::{dtw_exact, emd, fastdtw, standardize_together, MetricError};

/// Which DTW: exact by default, or the `fastdtw` package's (radius 1, MAQ's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DtwMode {
    Exact,
    Fast,
}

/// A trajectory: states (T x obs_dim) and actions (T x act_dim), row-major.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub states: Vec<f64>,
    pub actions: Vec<f64>,
}

/// The four raw distances.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distances {
    pub dtw_s: f64,
    pub dtw_a: f64,
    pub wd_s: f64,
    pub wd_a: f64,
}

impl Distances {
    pub fn mean(all: &[Distances]) -> Distances {
        let n = all.len().max(1) as f64;
        let sum = |f: fn(&Distances) -> f64| all.iter().map(f).sum::<f64>() / n;
        Distances {
            dtw_s: sum(|d| d.dtw_s),
            dtw_a: sum(|d| d.dtw_a),
            wd_s: sum(|d| d.wd_s),
            wd_a: sum(|d| d.wd_a),
        }
    }

    /// (random - self) / (random - human) per distance.
    pub fn normalized(&self, random: &Distances, human: &Distances) -> Distances {
        let score = |agent: f64, r: f64, h: f64| (r - agent) / (r - h);
        Distances {
            dtw_s: score(self.dtw_s, random.dtw_s, human.dtw_s),
            dtw_a: score(self.dtw_a, random.dtw_a, human.dtw_a),
            wd_s: score(self.wd_s, random.wd_s, human.wd_s),
            wd_a: score(self.wd_a, random.wd_a, human.wd_a),
        }
    }
}

fn dtw(mode: DtwMode, a: &[f64], b: &[f64], dim: usize) -> Result<f64, MetricError> {
    match mode {
        DtwMode::Exact => dtw_exact(a, b, dim, None),
        DtwMode::Fast => fastdtw(a, b, dim, 1),
    }
}

fn wasserstein(agent: &[f64], demos: &[&[f64]], dim: usize) -> Result<f64, MetricError> {
    let (agent, demos) = standardize_together(agent, demos, dim)?;
    emd(&agent, &demos.concat(), dim)
}

/// The distances of `agent` to the `demos` (at least one).
pub fn distances(
    agent: &Trajectory,
    demos: &[Trajectory],
    obs_dim: usize,
    act_dim: usize,
    mode: DtwMode,
) -> Result<Distances, MetricError> {
    if demos.is_empty() {
        return Err(MetricError::Empty { which: "demo set" });
    }
    let n = demos.len() as f64;
    let mut out = Distances::default();
    for demo in demos {
        out.dtw_s += dtw(mode, &agent.states, &demo.states, obs_dim)? / n;
        out.dtw_a += dtw(mode, &agent.actions, &demo.actions, act_dim)? / n;
    }
    let states: Vec<&[f64]> = demos.iter().map(|d| d.states.as_slice()).collect();
    let actions: Vec<&[f64]> = demos.iter().map(|d| d.actions.as_slice()).collect();
    out.wd_s = wasserstein(&agent.states, &states, obs_dim)?;
    out.wd_a = wasserstein(&agent.actions, &actions, act_dim)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(len: usize, dim: usize, offset: f64) -> Vec<f64> {
        (0..len * dim)
            .map(|i| (i / dim) as f64 * 0.1 + offset + (i % dim) as f64)
            .collect()
    }

    #[test]
    fn identical_demo_gives_zero_and_scores_interpolate() {
        let demo = Trajectory {
            states: line(20, 3, 0.0),
            actions: line(20, 2, 0.0),
        };
        let d = distances(&demo, std::slice::from_ref(&demo), 3, 2, DtwMode::Exact).unwrap();
        assert!(
            d.dtw_s.abs() < 1e-12 && d.wd_s.abs() < 1e-9 && d.wd_a.abs() < 1e-9,
            "{d:?}"
        );
        let far = Trajectory {
            states: line(20, 3, 5.0),
            actions: line(20, 2, 5.0),
        };
        let dfar = distances(&far, std::slice::from_ref(&demo), 3, 2, DtwMode::Fast).unwrap();
        assert!(dfar.dtw_s > 1.0);
        let random = Distances {
            dtw_s: 10.0,
            dtw_a: 10.0,
            wd_s: 4.0,
            wd_a: 4.0,
        };
        let human = Distances {
            dtw_s: 2.0,
            dtw_a: 2.0,
            wd_s: 1.0,
            wd_a: 1.0,
        };
        let agent = Distances {
            dtw_s: 6.0,
            dtw_a: 2.0,
            wd_s: 4.0,
            wd_a: 0.0,
        };
        let s = agent.normalized(&random, &human);
        assert_eq!((s.dtw_s, s.dtw_a, s.wd_s), (0.5, 1.0, 0.0));
        assert!(
            (s.wd_a - 4.0 / 3.0).abs() < 1e-12,
            "better than human scores above 1"
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let ok = Trajectory {
            states: line(5, 3, 0.0),
            actions: line(5, 2, 0.0),
        };
        let empty = Trajectory {
            states: vec![],
            actions: vec![],
        };
        assert!(distances(&ok, &[], 3, 2, DtwMode::Exact).is_err());
        assert!(distances(&empty, std::slice::from_ref(&ok), 3, 2, DtwMode::Exact).is_err());
        // A demo of 4-dimensional states where 3 are expected: 20 values.
        let wrong_dim = Trajectory {
            states: line(5, 4, 0.0),
            actions: line(5, 2, 0.0),
        };
        assert!(matches!(
            distances(&ok, &[wrong_dim], 3, 2, DtwMode::Exact),
            Err(MetricError::Ragged { .. })
        ));
        let nan = Trajectory {
            states: vec![f64::NAN; 15],
            actions: line(5, 2, 0.0),
        };
        assert!(matches!(
            distances(&nan, std::slice::from_ref(&ok), 3, 2, DtwMode::Exact),
            Err(MetricError::NonFinite { .. })
        ));
    }
}
