//! Human-likeness distances between an agent's trajectory and human ones.
//!
//! Trajectories are row-major `&[f64]` with `dim` values per time step. Today:
//! dynamic time warping, exact (O(N*M), optional Sakoe-Chiba band) and in a mode
//! that reproduces the `fastdtw` package (the MAQ authors' choice), both with a
//! Euclidean point cost.

mod dtw;

pub use dtw::{dtw_exact, fastdtw};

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
