//! Human-likeness distances between an agent's trajectory and human ones.
//!
//! Trajectories are row-major `&[f64]` with `dim` values per time step: dynamic
//! time warping, exact (O(N*M), optional Sakoe-Chiba band) and in a mode that
//! reproduces the `fastdtw` package (the MAQ authors' choice), both with a
//! Euclidean point cost; the exact earth mover's distance between point sets
//! ([`emd`]) with MAQ's standardisation; and in [`likeness`], the four distances
//! of an episode to the test demos and their normalised scores; in
//! [`aggregate`], statistics over seeds for results tables.

pub mod aggregate;
mod dtw;
mod emd;
pub mod likeness;

pub use dtw::{dtw_exact, fastdtw};
pub use emd::emd;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("{which} trajectory is empty")]
    Empty { which: &'static str },
    #[error("{which} trajectory has {len} values, not a multiple of the dimension {dim}")]
    Ragged {
        which: &'static str,
        len: usize,
        dim: usize,
    },
    #[error("the dimension must be at least 1")]
    ZeroDim,
    #[error("{which} trajectory holds a non-finite value at step {step}")]
    NonFinite { which: &'static str, step: usize },
}

/// MAQ's standardisation before WD: each dimension shifted and scaled by the mean
/// and standard deviation (ddof 0; a constant dimension is left unscaled, as
/// scikit-learn's StandardScaler does) of the agent episode and all the demos
/// together. Returns the agent episode and each demo, standardised.
pub fn standardize_together(
    agent: &[f64],
    demos: &[&[f64]],
    dim: usize,
) -> Result<(Vec<f64>, Vec<Vec<f64>>), MetricError> {
    let mut count = steps("agent", agent, dim)?;
    for d in demos {
        count += steps("demo", d, dim)?;
    }
    let all = || std::iter::once(agent).chain(demos.iter().copied());
    let mut mean = vec![0.0; dim];
    for x in all() {
        for row in x.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
    }
    mean.iter_mut().for_each(|m| *m /= count as f64);
    let mut var = vec![0.0; dim];
    for x in all() {
        for row in x.chunks_exact(dim) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (v - m) * (v - m);
            }
        }
    }
    let scale: Vec<f64> = var
        .iter()
        .map(|s| {
            let std = (s / count as f64).sqrt();
            if std == 0.0 {
                1.0
            } else {
                std
            }
        })
        .collect();
    let apply = |x: &[f64]| -> Vec<f64> {
        x.chunks_exact(dim)
            .flat_map(|row| {
                row.iter()
                    .zip(&mean)
                    .zip(&scale)
                    .map(|((v, m), s)| (v - m) / s)
            })
            .collect()
    };
    Ok((apply(agent), demos.iter().map(|d| apply(d)).collect()))
}

/// Checks a trajectory; returns its number of steps.
fn steps(which: &'static str, x: &[f64], dim: usize) -> Result<usize, MetricError> {
    if dim == 0 {
        return Err(MetricError::ZeroDim);
    }
    if x.is_empty() {
        return Err(MetricError::Empty { which });
    }
    if !x.len().is_multiple_of(dim) {
        return Err(MetricError::Ragged {
            which,
            len: x.len(),
            dim,
        });
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(MetricError::NonFinite {
            which,
            step: i / dim,
        });
    }
    Ok(x.len() / dim)
}

#[cfg(test)]
mod tests;
