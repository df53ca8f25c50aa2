//! A ring buffer of macro transitions in struct-of-arrays form, ready to batch.

use himaq_common::messages::Transition;
use rand::Rng;

pub struct Replay {
    capacity: usize,
    obs_dim: usize,
    pub states: Vec<f32>,
    pub next_states: Vec<f32>,
    pub codes: Vec<i64>,
    pub rewards: Vec<f32>,
    /// 1.0 for a true terminal (no bootstrap), else 0.0.
    pub terminals: Vec<f32>,
    next: usize,
    len: usize,
    /// Transitions ever pushed.
    pub pushed: u64,
}

impl Replay {
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            states: vec![0.0; capacity * obs_dim],
            next_states: vec![0.0; capacity * obs_dim],
            codes: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminals: vec![0.0; capacity],
            next: 0,
            len: 0,
            pushed: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Adds a transition, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        let (i, d) = (self.next, self.obs_dim);
        self.states[i * d..(i + 1) * d].copy_from_slice(&t.state);
        self.next_states[i * d..(i + 1) * d].copy_from_slice(&t.next_state);
        self.codes[i] = i64::from(t.code);
        self.rewards[i] = t.reward as f32;
        self.terminals[i] = if t.flags.terminal { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
    }

    /// `n` indices drawn uniformly with replacement.
    pub fn sample_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        (0..n).map(|_| rng.gen_range(0..self.len)).collect()
    }
}
