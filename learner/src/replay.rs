//! A ring buffer of macro transitions in struct-of-arrays form, ready to batch,
//! that can be written into a checkpoint and read back. Agents over codes store
//! each transition's code; agents over primitive actions (one env step per
//! decision) store the action itself as well.

use std::collections::HashMap;

use himaq_common::config::TimeLimitEnd;
use himaq_common::messages::Transition;
use rand::Rng;
use tch::{Device, Kind, TchError, Tensor};

pub struct Replay {
    capacity: usize,
    obs_dim: usize,
    /// Primitive action dimensions stored per transition (0 for agents over codes).
    act_dim: usize,
    pub states: Vec<f32>,
    pub next_states: Vec<f32>,
    pub codes: Vec<i64>,
    /// Each transition's primitive action (capacity x act_dim; empty over codes).
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// 1.0 for a true terminal (no bootstrap), else 0.0.
    pub terminals: Vec<f32>,
    next: usize,
    len: usize,
    /// Transitions ever pushed.
    pub pushed: u64,
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Replay({} of {} transitions, {} dims)",
            self.len, self.capacity, self.obs_dim
        )
    }
}

/// One training batch on the learner's device.
pub struct Batch {
    pub states: Tensor,
    /// Policy codes, i64.
    pub codes: Tensor,
    /// Primitive actions (B x act_dim; B x 0 for a replay of codes).
    pub actions: Tensor,
    /// Macro rewards (sum over the executed steps).
    pub rewards: Tensor,
    pub next_states: Tensor,
    /// 1 where the transition ended in a true terminal.
    pub terminals: Tensor,
}

impl Batch {
    /// The rows at each part's indices, in order (RLPD's symmetric sampling:
    /// online then human), as one batch on `device`. The rows are gathered on
    /// the host into one buffer and moved in one copy; on CUDA from page-locked
    /// memory, asynchronously (libtorch keeps the buffer until the copy is done).
    pub fn gather(parts: &[(&Replay, &[usize])], device: Device) -> Batch {
        let obs_dim = parts.first().map_or(0, |(replay, _)| replay.obs_dim);
        let act_dim = parts.first().map_or(0, |(replay, _)| replay.act_dim);
        assert!(
            parts
                .iter()
                .all(|(replay, _)| replay.obs_dim == obs_dim && replay.act_dim == act_dim),
            "a batch gathered from replays of different state or action sizes"
        );
        let rows: usize = parts.iter().map(|(_, indices)| indices.len()).sum();
        let (n, d, a) = (rows as i64, obs_dim as i64, act_dim as i64);
        // Layout: states, next states (rows x d each), rewards, terminals, codes,
        // actions (rows x a).
        let mut host = Vec::with_capacity(rows * (2 * obs_dim + 3 + act_dim));
        for field in [
            Field::States,
            Field::NextStates,
            Field::Rewards,
            Field::Terminals,
            Field::Codes,
            Field::Actions,
        ] {
            for (replay, indices) in parts {
                replay.append_field(field, indices, &mut host);
            }
        }
        let host = Tensor::from_slice(&host);
        let flat = if device.is_cuda() {
            host.pin_memory(device)
                .to_device_(device, Kind::Float, true, false)
        } else {
            host
        };
        Batch {
            states: flat.narrow(0, 0, n * d).view([n, d]),
            next_states: flat.narrow(0, n * d, n * d).view([n, d]),
            rewards: flat.narrow(0, 2 * n * d, n),
            terminals: flat.narrow(0, 2 * n * d + n, n),
            codes: flat.narrow(0, 2 * n * d + 2 * n, n).to_kind(Kind::Int64),
            actions: flat.narrow(0, 2 * n * d + 3 * n, n * a).view([n, a]),
        }
    }
}

/// A column of replay, as `Batch::gather` lays them out.
#[derive(Clone, Copy)]
enum Field {
    States,
    NextStates,
    Rewards,
    Terminals,
    Codes,
    Actions,
}

/// Codes travel in the batch's f32 buffer: exact below 2^24, far above any
/// codebook's size.
const MAX_CODE_IN_F32: i64 = 1 << 24;

/// One transition's fields, for filling replay from sources other than actors.
pub struct Row<'a> {
    pub state: &'a [f32],
    pub code: i64,
    pub reward: f32,
    pub next_state: &'a [f32],
    pub terminal: bool,
}

impl Replay {
    /// A replay of transitions over codes.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self::with_actions(capacity, obs_dim, 0)
    }

    /// A replay that also keeps each transition's `act_dim` primitive action.
    pub fn with_actions(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            act_dim,
            states: vec![0.0; capacity * obs_dim],
            next_states: vec![0.0; capacity * obs_dim],
            codes: vec![0; capacity],
            actions: vec![0.0; capacity * act_dim],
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

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Adds an actor's macro transition, overwriting the oldest when full. A
    /// true terminal is stored as one; a time-limit end as `time_limit` says.
    /// A replay with actions keeps the first executed action (a primitive
    /// decision executes exactly one).
    pub fn push(&mut self, t: &Transition, time_limit: TimeLimitEnd) {
        let time_limit_ends = time_limit == TimeLimitEnd::Terminal && t.flags.time_limit;
        let row = Row {
            state: &t.state,
            code: i64::from(t.code),
            reward: t.reward as f32,
            next_state: &t.next_state,
            terminal: t.flags.terminal || time_limit_ends,
        };
        self.write(row, &t.actions[..self.act_dim.min(t.actions.len())]);
    }

    /// Adds one transition over codes.
    pub fn push_row(&mut self, row: Row<'_>) {
        self.write(row, &[]);
    }

    /// Adds one transition with its primitive action.
    pub fn push_row_with_action(&mut self, row: Row<'_>, action: &[f32]) {
        self.write(row, action);
    }

    fn write(&mut self, row: Row<'_>, action: &[f32]) {
        // Checked once here (and in `load_state`), not each time a batch is drawn.
        assert!(
            (0..MAX_CODE_IN_F32).contains(&row.code),
            "code {} is not a codebook index",
            row.code
        );
        assert_eq!(
            action.len(),
            self.act_dim,
            "an action of {} dimensions for a replay of {}",
            action.len(),
            self.act_dim
        );
        let (i, d, a) = (self.next, self.obs_dim, self.act_dim);
        self.states[i * d..(i + 1) * d].copy_from_slice(row.state);
        self.next_states[i * d..(i + 1) * d].copy_from_slice(row.next_state);
        self.actions[i * a..(i + 1) * a].copy_from_slice(action);
        self.codes[i] = row.code;
        self.rewards[i] = row.reward;
        self.terminals[i] = if row.terminal { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
    }

    /// Appends every transition of `other`, oldest first.
    pub fn extend_from(&mut self, other: &Replay) {
        let (d, a) = (other.obs_dim, other.act_dim);
        let start = if other.len < other.capacity {
            0
        } else {
            other.next
        };
        for k in 0..other.len {
            let i = (start + k) % other.capacity;
            let row = Row {
                state: &other.states[i * d..(i + 1) * d],
                code: other.codes[i],
                reward: other.rewards[i],
                next_state: &other.next_states[i * d..(i + 1) * d],
                terminal: other.terminals[i] != 0.0,
            };
            self.write(row, &other.actions[i * a..(i + 1) * a]);
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// `n` indices drawn uniformly with replacement.
    pub fn sample_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        (0..n).map(|_| rng.gen_range(0..self.len)).collect()
    }

    /// The transitions at `indices` as tensors on `device`.
    pub fn batch(&self, indices: &[usize], device: Device) -> Batch {
        Batch::gather(&[(self, indices)], device)
    }

    fn append_field(&self, field: Field, indices: &[usize], out: &mut Vec<f32>) {
        let d = self.obs_dim;
        match field {
            Field::States => indices
                .iter()
                .for_each(|&i| out.extend_from_slice(&self.states[i * d..(i + 1) * d])),
            Field::NextStates => indices
                .iter()
                .for_each(|&i| out.extend_from_slice(&self.next_states[i * d..(i + 1) * d])),
            Field::Rewards => out.extend(indices.iter().map(|&i| self.rewards[i])),
            Field::Terminals => out.extend(indices.iter().map(|&i| self.terminals[i])),
            Field::Codes => out.extend(indices.iter().map(|&i| self.codes[i] as f32)),
            Field::Actions => {
                let a = self.act_dim;
                indices
                    .iter()
                    .for_each(|&i| out.extend_from_slice(&self.actions[i * a..(i + 1) * a]))
            }
        }
    }

    pub fn sample(&self, n: usize, rng: &mut impl Rng, device: Device) -> Batch {
        self.batch(&self.sample_indices(n, rng), device)
    }

    /// The buffer as named tensors (only the filled part), for a checkpoint.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let (n, d) = (self.len, self.obs_dim);
        let matrix = |v: &[f32]| Tensor::from_slice(&v[..n * d]).view([n as i64, d as i64]);
        let mut tensors = vec![
            (format!("{prefix}.states"), matrix(&self.states)),
            (format!("{prefix}.next_states"), matrix(&self.next_states)),
            (
                format!("{prefix}.codes"),
                Tensor::from_slice(&self.codes[..n]),
            ),
            (
                format!("{prefix}.rewards"),
                Tensor::from_slice(&self.rewards[..n]),
            ),
            (
                format!("{prefix}.terminals"),
                Tensor::from_slice(&self.terminals[..n]),
            ),
            (
                format!("{prefix}.cursor"),
                Tensor::from_slice(&[self.next as i64, self.pushed as i64]),
            ),
        ];
        if self.act_dim > 0 {
            let a = self.act_dim;
            tensors.push((
                format!("{prefix}.actions"),
                Tensor::from_slice(&self.actions[..n * a]).view([n as i64, a as i64]),
            ));
        }
        tensors
    }

    /// Restores what [`Replay::state_tensors`] saved into an empty buffer.
    pub fn load_state(
        &mut self,
        saved: &HashMap<String, Tensor>,
        prefix: &str,
    ) -> Result<(), TchError> {
        let get = |key: &str| -> Result<&Tensor, TchError> {
            saved
                .get(&format!("{prefix}.{key}"))
                .ok_or_else(|| TchError::FileFormat(format!("checkpoint lacks {prefix}.{key}")))
        };
        let floats = |key: &str| -> Result<Vec<f32>, TchError> {
            Vec::<f32>::try_from(get(key)?.f_to_kind(Kind::Float)?.f_flatten(0, -1)?)
        };
        let integers = |key: &str| -> Result<Vec<i64>, TchError> {
            Vec::<i64>::try_from(get(key)?.f_to_kind(Kind::Int64)?.f_flatten(0, -1)?)
        };
        let codes = integers("codes")?;
        let n = codes.len();
        if n > self.capacity {
            return Err(TchError::Shape(format!(
                "{prefix}: the checkpoint holds {n} transitions, more than the configured capacity {}",
                self.capacity
            )));
        }
        if let Some(code) = codes.iter().find(|c| !(0..MAX_CODE_IN_F32).contains(*c)) {
            return Err(TchError::Shape(format!(
                "{prefix}: the checkpoint holds code {code}, not a codebook index"
            )));
        }
        let d = self.obs_dim;
        let (states, next_states) = (floats("states")?, floats("next_states")?);
        if states.len() != n * d || next_states.len() != n * d {
            return Err(TchError::Shape(format!(
                "{prefix}: saved states do not have {d} dimensions"
            )));
        }
        let (rewards, terminals) = (floats("rewards")?, floats("terminals")?);
        if rewards.len() != n || terminals.len() != n {
            return Err(TchError::Shape(format!(
                "{prefix}: {n} codes but {} rewards and {} terminals",
                rewards.len(),
                terminals.len()
            )));
        }
        let a = self.act_dim;
        let actions = if a > 0 {
            floats("actions")?
        } else {
            Vec::new()
        };
        if actions.len() != n * a {
            return Err(TchError::Shape(format!(
                "{prefix}: saved actions do not have {a} dimensions for {n} transitions"
            )));
        }
        let cursor = integers("cursor")?;
        let [next, pushed] = cursor[..] else {
            return Err(TchError::Shape(format!(
                "{prefix}.cursor: {} values, not the next slot and the count pushed",
                cursor.len()
            )));
        };
        if pushed < n as i64 || next < 0 {
            return Err(TchError::Shape(format!(
                "{prefix}.cursor: next slot {next}, {pushed} pushed, for {n} transitions held"
            )));
        }
        self.states[..n * d].copy_from_slice(&states);
        self.next_states[..n * d].copy_from_slice(&next_states);
        self.codes[..n].copy_from_slice(&codes);
        self.actions[..n * a].copy_from_slice(&actions);
        self.rewards[..n].copy_from_slice(&rewards);
        self.terminals[..n].copy_from_slice(&terminals);
        self.len = n;
        // A smaller saved buffer is not full yet: keep appending after it.
        self.next = if n == self.capacity {
            next as usize % self.capacity
        } else {
            n
        };
        self.pushed = pushed as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(replay: &mut Replay, v: f32) {
        replay.push_row(Row {
            state: &[v, v],
            code: v as i64,
            reward: v,
            next_state: &[v + 1.0, v + 1.0],
            terminal: v > 3.0,
        });
    }

    #[test]
    fn a_time_limit_end_is_terminal_only_when_configured() {
        let transition = |terminal, time_limit| Transition {
            actor_id: 0,
            episode_id: 0,
            step: 0,
            code: 1,
            policy_version: 0,
            reward: 1.0,
            flags: himaq_common::messages::TransitionFlags {
                terminal,
                time_limit,
                unstable: false,
            },
            executed: 2,
            horizon: 2,
            state: vec![0.0, 0.0],
            next_state: vec![1.0, 1.0],
            actions: vec![0.0; 2],
        };
        let mut replay = Replay::new(8, 2);
        for rule in [TimeLimitEnd::Terminal, TimeLimitEnd::Bootstrap] {
            replay.push(&transition(false, true), rule);
            replay.push(&transition(true, false), rule);
            replay.push(&transition(false, false), rule);
        }
        assert_eq!(replay.terminals[..6], [1.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn extending_copies_every_row_in_order() {
        let mut human = Replay::new(3, 2);
        for v in [1.0, 2.0, 3.0, 4.0] {
            row(&mut human, v);
        }
        let mut shared = Replay::new(10, 2);
        shared.extend_from(&human);
        assert_eq!(shared.len(), 3);
        assert_eq!(shared.codes[..3], [2, 3, 4]);
        assert_eq!(shared.terminals[..3], [0.0, 0.0, 1.0]);
        assert_eq!(shared.next_states[..2], [3.0, 3.0]);
    }

    #[test]
    fn ring_overwrites_oldest_and_round_trips_through_a_checkpoint() {
        let _guard = crate::torch_rng_lock();
        let mut replay = Replay::new(3, 2);
        for v in 0..5 {
            row(&mut replay, v as f32);
        }
        assert_eq!((replay.len(), replay.pushed), (3, 5));
        assert_eq!(replay.codes, vec![3, 4, 2]);
        let saved: HashMap<String, Tensor> = replay.state_tensors("online").into_iter().collect();
        let mut restored = Replay::new(3, 2);
        restored.load_state(&saved, "online").unwrap();
        row(&mut replay, 9.0);
        row(&mut restored, 9.0);
        assert_eq!(restored.codes, replay.codes);
        assert_eq!(restored.states, replay.states);
        assert_eq!(restored.terminals, replay.terminals);
        assert_eq!(restored.pushed, replay.pushed);
        let b = restored.batch(&[0, 2], Device::Cpu);
        assert_eq!(b.states.size(), vec![2, 2]);
        assert_eq!(Vec::<i64>::try_from(&b.codes).unwrap(), vec![3, 9]);
        let mut small = Replay::new(2, 2);
        assert!(small.load_state(&saved, "online").is_err());
    }

    #[test]
    fn a_batch_gathered_from_two_replays_keeps_their_rows_in_order() {
        let (mut online, mut human) = (Replay::new(4, 2), Replay::new(4, 2));
        for v in [1.0, 2.0, 3.0] {
            row(&mut online, v);
            row(&mut human, 10.0 + v);
        }
        let b = Batch::gather(&[(&online, &[2, 0]), (&human, &[1])], Device::Cpu);
        let floats = |t: &Tensor| Vec::<f32>::try_from(t.reshape([-1])).unwrap();
        assert_eq!(floats(&b.states), [3.0, 3.0, 1.0, 1.0, 12.0, 12.0]);
        assert_eq!(floats(&b.next_states), [4.0, 4.0, 2.0, 2.0, 13.0, 13.0]);
        assert_eq!(floats(&b.rewards), [3.0, 1.0, 12.0]);
        assert_eq!(floats(&b.terminals), [0.0, 0.0, 1.0]);
        assert_eq!(b.codes.kind(), Kind::Int64);
        assert_eq!(Vec::<i64>::try_from(&b.codes).unwrap(), [3, 1, 12]);
        assert_eq!(b.states.size(), [3, 2]);
        let empty = Batch::gather(&[(&online, &[]), (&human, &[])], Device::Cpu);
        assert_eq!(empty.states.size(), [0, 2]);
    }

    #[test]
    fn primitive_actions_travel_through_push_batch_extend_and_a_checkpoint() {
        let mut replay = Replay::with_actions(3, 2, 2);
        for v in [1.0f32, 2.0, 3.0, 4.0] {
            let t = Transition {
                actor_id: 0,
                episode_id: 0,
                step: 0,
                code: 0,
                policy_version: 1,
                reward: f64::from(v),
                flags: Default::default(),
                executed: 1,
                horizon: 1,
                state: vec![v; 2],
                next_state: vec![v + 1.0; 2],
                actions: vec![v / 10.0, -v / 10.0],
            };
            replay.push(&t, TimeLimitEnd::Bootstrap);
        }
        let b = replay.batch(&[0, 2], Device::Cpu);
        assert_eq!(b.actions.size(), [2, 2]);
        let floats = |t: &Tensor| Vec::<f32>::try_from(t.reshape([-1])).unwrap();
        assert_eq!(floats(&b.actions), [0.4, -0.4, 0.3, -0.3]);

        let mut copy = Replay::with_actions(3, 2, 2);
        copy.extend_from(&replay);
        assert_eq!(floats(&copy.batch(&[0], Device::Cpu).actions), [0.2, -0.2]);

        let saved: HashMap<String, Tensor> = replay.state_tensors("online").into_iter().collect();
        let mut restored = Replay::with_actions(3, 2, 2);
        restored.load_state(&saved, "online").unwrap();
        assert_eq!(restored.actions, replay.actions);
        let mut narrower = Replay::with_actions(3, 2, 3);
        let err = narrower.load_state(&saved, "online").unwrap_err();
        assert!(err.to_string().contains("3 dimensions"), "{err}");
        assert!(Replay::new(3, 2).batch(&[], Device::Cpu).actions.size() == [0, 0]);
    }
}
