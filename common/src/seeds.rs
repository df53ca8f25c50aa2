//! Reproducible seeds, and the start states of evaluation episodes.
//!
//! An evaluation episode resets its env with a seed from a contiguous range: a
//! run's evaluation rounds (checkpoint selection) draw from one range, its final
//! evaluation (`himaq eval`) from another, so that the episodes a policy was
//! picked on are never the episodes it is scored on. Each range starts at a
//! pseudo-random 64-bit point of its own; [`SeedRange::overlaps`] checks that two
//! ranges are apart.

use serde::{Deserialize, Serialize};

/// A reproducible 64-bit seed from parts (SplitMix64 over each).
pub fn derive_seed(parts: &[u64]) -> u64 {
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    for &p in parts {
        state ^= p;
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        state = z ^ (z >> 31);
    }
    state
}

/// What an evaluation episode is played for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvaluationPurpose {
    /// The evaluation rounds during training, which pick the best checkpoint.
    Selection,
    /// `himaq eval`: the figures a run reports.
    Final,
    /// `himaq control RUN evaluate`: a look during training.
    Manual,
}

impl EvaluationPurpose {
    /// The first seed of this purpose's range for a run.
    pub fn first_seed(self, run_seed: u64) -> u64 {
        let stream: u64 = match self {
            EvaluationPurpose::Selection => 0x7365_6c65_6374, // "select"
            EvaluationPurpose::Final => 0x6669_6e61_6c,       // "final"
            EvaluationPurpose::Manual => 0x6d61_6e75_616c,    // "manual"
        };
        derive_seed(&[run_seed, stream])
    }
}

/// Seeds `first, first + 1, ..., first + count - 1` (wrapping at 2^64).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeedRange {
    pub first: u64,
    pub count: u64,
}

impl SeedRange {
    pub fn seed(&self, index: u64) -> u64 {
        self.first.wrapping_add(index)
    }

    /// Whether any seed lies in both ranges.
    pub fn overlaps(&self, other: &SeedRange) -> bool {
        let starts_in = |a: &SeedRange, b: &SeedRange| b.first.wrapping_sub(a.first) < a.count;
        self.count > 0 && other.count > 0 && (starts_in(self, other) || starts_in(other, self))
    }
}

/// The seeds of evaluation round `round` (0-based) of `episodes` episodes: each
/// round its own stretch of the selection range (`fresh`), or the same first
/// stretch every round (`fixed`).
pub fn selection_round(run_seed: u64, round: u64, episodes: u64, fresh: bool) -> SeedRange {
    let first = EvaluationPurpose::Selection.first_seed(run_seed);
    let offset = if fresh {
        round.wrapping_mul(episodes)
    } else {
        0
    };
    SeedRange {
        first: first.wrapping_add(offset),
        count: episodes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_overlap_only_when_they_share_a_seed() {
        let a = SeedRange {
            first: 10,
            count: 5,
        };
        assert!(a.overlaps(&SeedRange {
            first: 14,
            count: 1
        }));
        assert!(!a.overlaps(&SeedRange {
            first: 15,
            count: 100
        }));
        assert!(SeedRange {
            first: 0,
            count: 11
        }
        .overlaps(&a));
        let wraps = SeedRange {
            first: u64::MAX - 1,
            count: 4,
        };
        assert_eq!(wraps.seed(3), 1);
        assert!(wraps.overlaps(&SeedRange { first: 1, count: 1 }));
        assert!(!a.overlaps(&SeedRange {
            first: 12,
            count: 0
        }));
    }

    #[test]
    fn selection_and_final_ranges_are_apart() {
        for run_seed in [1, 10, 100, 1000, 10000] {
            let rounds = selection_round(run_seed, 0, 100 * 10, true);
            let last = selection_round(run_seed, 99, 10, true);
            assert_eq!(last.first, rounds.seed(990));
            let fixed = selection_round(run_seed, 99, 10, false);
            assert_eq!(fixed.first, rounds.first);
            let final_ = SeedRange {
                first: EvaluationPurpose::Final.first_seed(run_seed),
                count: 1000,
            };
            assert!(!rounds.overlaps(&final_));
        }
    }
}
