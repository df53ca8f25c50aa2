//! The messages that cross process boundaries, and their wire layouts.
//!
//! Transitions and weights vary in size with the task and the policy, so they
//! travel as byte slices with a fixed little-endian header followed by f32 arrays;
//! everything else is a fixed `#[repr(C)]` struct. Each variable message carries a
//! checksum (FNV-1a 64 over every byte of the message but the checksum field:
//! header and payload), checked on receipt.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// "HMQ1" little-endian: marks a HiMAQ transition.
pub const TRANSITION_MAGIC: u32 = 0x3151_4d48;
/// "HMW1": marks a weights message.
pub const WEIGHTS_MAGIC: u32 = 0x3157_4d48;

/// FNV-1a over 64-bit little-endian words (then the tail bytes): cheap enough for
/// a policy's worth of weights on every broadcast, and enough to catch torn or
/// corrupted messages.
pub fn checksum(bytes: &[u8]) -> u64 {
    fnv_words(0xcbf2_9ce4_8422_2325, bytes)
}

fn fnv_words(mut hash: u64, bytes: &[u8]) -> u64 {
    const PRIME: u64 = 0x0100_0000_01b3;
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    for word in words {
        hash ^= u64::from_le_bytes(word.try_into().unwrap());
        hash = hash.wrapping_mul(PRIME);
    }
    for &b in tail {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(PRIME);
    }
    hash
}

/// The checksum of a whole message but its own 8-byte field at `at` (a multiple
/// of 8, so that the bytes before and after hash as one sequence of words).
fn message_checksum(message: &[u8], at: usize) -> u64 {
    debug_assert_eq!(at % 8, 0);
    let before = checksum(&message[..at]);
    fnv_words(before, &message[at + 8..])
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("message of {0} bytes is shorter than its header")]
    Short(usize),
    #[error("bad magic 0x{0:08x}: not a HiMAQ message of this kind")]
    Magic(u32),
    #[error("message says {expected} bytes, has {found}")]
    Length { expected: usize, found: usize },
    #[error("message header claims more bytes than any buffer holds ({0})")]
    Oversized(&'static str),
    #[error("checksum mismatch: the message was corrupted")]
    Checksum,
    /// A checksum-valid message that no encoder writes (unknown flag bits, a
    /// non-zero pad word, more executed steps than the horizon): refused so that
    /// every accepted message has one encoding.
    #[error("header field {0} holds a value no HiMAQ encoder writes")]
    NonCanonical(&'static str),
}

/// How a macro transition ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct TransitionFlags {
    /// A true terminal: do not bootstrap.
    pub terminal: bool,
    /// The episode hit its time limit here (whether targets bootstrap through it
    /// is the learner's `train.time_limit`).
    pub time_limit: bool,
    /// The simulation went unstable: the transition is not to be learnt from.
    pub unstable: bool,
}

impl TransitionFlags {
    fn bits(self) -> u32 {
        u32::from(self.terminal) | u32::from(self.time_limit) << 1 | u32::from(self.unstable) << 2
    }

    const KNOWN_BITS: u32 = 0b111;

    fn from_bits(bits: u32) -> Self {
        Self {
            terminal: bits & 1 != 0,
            time_limit: bits & 2 != 0,
            unstable: bits & 4 != 0,
        }
    }

    pub fn episode_ended(self) -> bool {
        self.terminal || self.time_limit || self.unstable
    }
}

/// An episode's id in a run: which actor played it, in which of that actor's
/// generations (a restarted actor is the next generation), and its number within
/// the generation. Ids never repeat within a run, across restarts and resumes.
///
/// Layout of the u64 on the wire: actor in bits 40..64, generation in bits
/// 24..40, episode number in bits 0..24.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct EpisodeId(pub u64);

impl EpisodeId {
    const NUMBER_BITS: u32 = 24;
    const GENERATION_BITS: u32 = 16;

    /// Episode `number` of `actor`'s `generation`.
    pub fn new(actor: u32, generation: u64, number: u64) -> Self {
        let generation = generation & ((1 << Self::GENERATION_BITS) - 1);
        let number = number & ((1 << Self::NUMBER_BITS) - 1);
        Self(
            u64::from(actor) << (Self::NUMBER_BITS + Self::GENERATION_BITS)
                | generation << Self::NUMBER_BITS
                | number,
        )
    }

    pub fn actor(self) -> u32 {
        (self.0 >> (Self::NUMBER_BITS + Self::GENERATION_BITS)) as u32
    }

    pub fn generation(self) -> u64 {
        (self.0 >> Self::NUMBER_BITS) & ((1 << Self::GENERATION_BITS) - 1)
    }

    pub fn number(self) -> u64 {
        self.0 & ((1 << Self::NUMBER_BITS) - 1)
    }
}

/// One macro decision: s_t, the chosen code, the executed primitive actions, the
/// summed reward and s_{t+H}.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub actor_id: u32,
    pub episode_id: u64,
    /// Macro step within the episode (0, 1, ...).
    pub step: u32,
    pub code: u32,
    pub policy_version: u64,
    /// Undiscounted sum of the executed primitive rewards.
    pub reward: f64,
    pub flags: TransitionFlags,
    /// Primitive steps actually executed (H unless the episode ended early).
    pub executed: u32,
    pub horizon: u32,
    pub state: Vec<f32>,
    pub next_state: Vec<f32>,
    /// horizon x act_dim; rows past `executed` are zero.
    pub actions: Vec<f32>,
}

// Header: magic u32, flags u32, actor u32, step u32, code u32, executed u32,
// horizon u32, obs_dim u32, act_dim u32, pad u32, episode u64, version u64,
// reward f64, checksum u64.
const TRANSITION_HEADER: usize = 10 * 4 + 4 * 8;
const TRANSITION_CHECKSUM_AT: usize = 64;

impl Transition {
    /// Bytes this transition takes on the wire for the given sizes.
    pub fn wire_len(obs_dim: usize, horizon: usize, act_dim: usize) -> usize {
        TRANSITION_HEADER + 4 * (2 * obs_dim + horizon * act_dim)
    }

    pub fn act_dim(&self) -> usize {
        self.actions.len() / self.horizon.max(1) as usize
    }

    /// Writes the transition into `out` (exactly `wire_len` bytes).
    pub fn encode_into(&self, out: &mut [u8]) {
        let (obs, act) = (self.state.len(), self.act_dim());
        assert_eq!(
            out.len(),
            Self::wire_len(obs, self.horizon as usize, act),
            "buffer size"
        );
        let body = &mut out[TRANSITION_HEADER..];
        let mut at = 0;
        for v in self
            .state
            .iter()
            .chain(&self.next_state)
            .chain(&self.actions)
        {
            body[at..at + 4].copy_from_slice(&v.to_le_bytes());
            at += 4;
        }
        let header = &mut out[..TRANSITION_HEADER];
        let words = [
            TRANSITION_MAGIC,
            self.flags.bits(),
            self.actor_id,
            self.step,
            self.code,
            self.executed,
            self.horizon,
            obs as u32,
            act as u32,
            0,
        ];
        for (i, w) in words.iter().enumerate() {
            header[4 * i..4 * i + 4].copy_from_slice(&w.to_le_bytes());
        }
        header[40..48].copy_from_slice(&self.episode_id.to_le_bytes());
        header[48..56].copy_from_slice(&self.policy_version.to_le_bytes());
        header[56..64].copy_from_slice(&self.reward.to_le_bytes());
        let sum = message_checksum(out, TRANSITION_CHECKSUM_AT);
        out[TRANSITION_CHECKSUM_AT..TRANSITION_CHECKSUM_AT + 8].copy_from_slice(&sum.to_le_bytes());
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out =
            vec![0u8; Self::wire_len(self.state.len(), self.horizon as usize, self.act_dim())];
        self.encode_into(&mut out);
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        if bytes.len() < TRANSITION_HEADER {
            return Err(DecodeError::Short(bytes.len()));
        }
        let word = |i: usize| u32::from_le_bytes(bytes[4 * i..4 * i + 4].try_into().unwrap());
        let long = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        if word(0) != TRANSITION_MAGIC {
            return Err(DecodeError::Magic(word(0)));
        }
        let (horizon, obs, act) = (word(6), word(7) as usize, word(8) as usize);
        // Sizes from the header, in checked arithmetic: a corrupt one must not wrap.
        let expected = (horizon as usize)
            .checked_mul(act)
            .and_then(|n| n.checked_add(2 * obs))
            .and_then(|n| n.checked_mul(4))
            .and_then(|n| n.checked_add(TRANSITION_HEADER))
            .ok_or(DecodeError::Oversized("obs_dim, horizon, act_dim"))?;
        if bytes.len() != expected {
            return Err(DecodeError::Length {
                expected,
                found: bytes.len(),
            });
        }
        if message_checksum(bytes, TRANSITION_CHECKSUM_AT) != long(TRANSITION_CHECKSUM_AT) {
            return Err(DecodeError::Checksum);
        }
        if word(1) & !TransitionFlags::KNOWN_BITS != 0 {
            return Err(DecodeError::NonCanonical("flags"));
        }
        if word(9) != 0 {
            return Err(DecodeError::NonCanonical("pad"));
        }
        if word(5) > horizon {
            return Err(DecodeError::NonCanonical("executed"));
        }
        let floats: Vec<f32> = bytes[TRANSITION_HEADER..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        Ok(Self {
            actor_id: word(2),
            episode_id: long(40),
            step: word(3),
            code: word(4),
            policy_version: long(48),
            reward: f64::from_le_bytes(bytes[56..64].try_into().unwrap()),
            flags: TransitionFlags::from_bits(word(1)),
            executed: word(5),
            horizon,
            state: floats[..obs].to_vec(),
            next_state: floats[obs..2 * obs].to_vec(),
            actions: floats[2 * obs..].to_vec(),
        })
    }
}

/// The policy's parameters, flattened, with their version.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    pub version: u64,
    pub params: Vec<f32>,
}

// Header: magic u32, pad u32, version u64, count u64, checksum u64.
const WEIGHTS_HEADER: usize = 32;
const WEIGHTS_CHECKSUM_AT: usize = 24;

impl Weights {
    pub fn wire_len(params: usize) -> usize {
        WEIGHTS_HEADER + 4 * params
    }

    pub fn encode_into(version: u64, params: &[f32], out: &mut [u8]) {
        assert_eq!(out.len(), Self::wire_len(params.len()), "buffer size");
        for (chunk, v) in out[WEIGHTS_HEADER..].chunks_exact_mut(4).zip(params) {
            chunk.copy_from_slice(&v.to_le_bytes());
        }
        out[..4].copy_from_slice(&WEIGHTS_MAGIC.to_le_bytes());
        out[4..8].fill(0);
        out[8..16].copy_from_slice(&version.to_le_bytes());
        out[16..24].copy_from_slice(&(params.len() as u64).to_le_bytes());
        let sum = message_checksum(out, WEIGHTS_CHECKSUM_AT);
        out[24..32].copy_from_slice(&sum.to_le_bytes());
    }

    /// The version alone, without checking or copying the parameters.
    pub fn peek_version(bytes: &[u8]) -> Option<u64> {
        (bytes.len() >= WEIGHTS_HEADER)
            .then(|| u64::from_le_bytes(bytes[8..16].try_into().unwrap()))
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        if bytes.len() < WEIGHTS_HEADER {
            return Err(DecodeError::Short(bytes.len()));
        }
        let magic = u32::from_le_bytes(bytes[..4].try_into().unwrap());
        if magic != WEIGHTS_MAGIC {
            return Err(DecodeError::Magic(magic));
        }
        let count = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
        let expected = usize::try_from(count)
            .ok()
            .and_then(|n| n.checked_mul(4))
            .and_then(|n| n.checked_add(WEIGHTS_HEADER))
            .ok_or(DecodeError::Oversized("parameter count"))?;
        if bytes.len() != expected {
            return Err(DecodeError::Length {
                expected,
                found: bytes.len(),
            });
        }
        if message_checksum(bytes, WEIGHTS_CHECKSUM_AT)
            != u64::from_le_bytes(bytes[24..32].try_into().unwrap())
        {
            return Err(DecodeError::Checksum);
        }
        if bytes[4..8] != [0; 4] {
            return Err(DecodeError::NonCanonical("pad"));
        }
        Ok(Self {
            version: u64::from_le_bytes(bytes[8..16].try_into().unwrap()),
            params: bytes[WEIGHTS_HEADER..]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        })
    }
}

/// Commands from the launcher or learner to actors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ZeroCopySend)]
#[repr(C)]
pub struct Control {
    /// One of the `Control::*` command codes.
    pub command: u32,
    /// `ALL_ACTORS` or one actor's id.
    pub target: u32,
    /// Episodes, for `EVALUATE`.
    pub argument: u64,
    /// For `EVALUATE`: episode i of the round (over all actors) resets with seed
    /// `first_seed + i` (see `himaq_common::seeds`).
    pub first_seed: u64,
    /// Non-zero asks each actor it applies to to confirm it in its heartbeats
    /// (`Heartbeat::applied_control`): a sample from a publisher that has gone
    /// is not delivered, so `himaq control` keeps its publisher until then.
    pub nonce: u64,
}

impl Control {
    pub const PAUSE: u32 = 1;
    pub const RESUME: u32 = 2;
    pub const STOP: u32 = 3;
    /// Run `argument` episodes with the deterministic policy, then go on.
    pub const EVALUATE: u32 = 4;
    pub const ALL_ACTORS: u32 = u32::MAX;

    pub fn applies_to(&self, actor_id: u32) -> bool {
        self.target == Self::ALL_ACTORS || self.target == actor_id
    }
}

/// A sign of life from an actor, with its counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    pub actor_id: u32,
    pub pid: u32,
    pub macro_steps: u64,
    pub env_steps: u64,
    pub episodes: u64,
    /// The policy version the actor acts with.
    pub policy_version: u64,
    /// Seconds since the Unix epoch, as f64.
    pub sent_at: f64,
    /// The nonce of the last control command the actor applied (0: none).
    pub applied_control: u64,
}

/// One finished episode, for metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[repr(C)]
pub struct EpisodeSummary {
    pub actor_id: u32,
    /// 0 for a training episode; `SELECTION_EVALUATION` for one of the learner's
    /// evaluation rounds, `MANUAL_EVALUATION` for one `himaq control evaluate`
    /// asked for (both with the deterministic policy).
    pub evaluation: u32,
    pub episode_id: u64,
    pub env_steps: u64,
    pub macro_steps: u64,
    pub goal_steps: u64,
    pub episode_return: f64,
    pub success_d4rl: u32,
    pub success_final: u32,
    pub unstable: u32,
    pub policy_version_pad: u32,
    pub policy_version: u64,
}

impl EpisodeSummary {
    pub const SELECTION_EVALUATION: u32 = 1;
    pub const MANUAL_EVALUATION: u32 = 2;
}

#[cfg(test)]
mod episode_id_tests {
    use super::EpisodeId;

    #[test]
    fn parts_round_trip() {
        let id = EpisodeId::new(7, 3, 12_345);
        assert_eq!((id.actor(), id.generation(), id.number()), (7, 3, 12_345));
        assert_eq!(id.0, 7 << 40 | 3 << 24 | 12_345);
        assert!(EpisodeId::new(0, 1, 0) > EpisodeId::new(0, 0, (1 << 24) - 1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transition() -> Transition {
        Transition {
            actor_id: 3,
            episode_id: 77,
            step: 5,
            code: 41,
            policy_version: 9,
            reward: -1.25,
            flags: TransitionFlags {
                terminal: false,
                time_limit: true,
                unstable: false,
            },
            executed: 2,
            horizon: 3,
            state: vec![0.5; 4],
            next_state: vec![1.5; 4],
            actions: vec![0.1, 0.2, 0.3, 0.4, 0.0, 0.0],
        }
    }

    #[test]
    fn transitions_round_trip() {
        let t = transition();
        let bytes = t.encode();
        assert_eq!(bytes.len(), Transition::wire_len(4, 3, 2));
        assert_eq!(Transition::decode(&bytes).unwrap(), t);
    }

    /// Header sizes that would wrap the length arithmetic are refused as such.
    #[test]
    fn sizes_past_any_buffer_are_refused() {
        let mut bytes = transition().encode();
        bytes[4 * 6..4 * 7].copy_from_slice(&u32::MAX.to_le_bytes()); // horizon
        bytes[4 * 8..4 * 9].copy_from_slice(&u32::MAX.to_le_bytes()); // act_dim
        bytes[4 * 7..4 * 8].copy_from_slice(&u32::MAX.to_le_bytes()); // obs_dim
        assert!(matches!(
            Transition::decode(&bytes),
            Err(DecodeError::Oversized(_))
        ));
        let mut weights = vec![0u8; Weights::wire_len(1)];
        Weights::encode_into(1, &[0.5], &mut weights);
        weights[16..24].copy_from_slice(&((1u64 << 62) + 1).to_le_bytes());
        assert!(matches!(
            Weights::decode(&weights),
            Err(DecodeError::Oversized(_))
        ));
    }

    #[test]
    fn corruption_is_detected() {
        let mut bytes = transition().encode();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        assert_eq!(Transition::decode(&bytes), Err(DecodeError::Checksum));
        // The header is covered too: code, reward, flags, ids, version.
        for at in [5, 4 * 4, 40, 48, 56, 63] {
            let mut bytes = transition().encode();
            bytes[at] ^= 0x10;
            assert_eq!(
                Transition::decode(&bytes),
                Err(DecodeError::Checksum),
                "a flipped bit at byte {at}"
            );
        }
        assert!(matches!(
            Transition::decode(&bytes[..10]),
            Err(DecodeError::Short(10))
        ));
        let mut weights = vec![0u8; Weights::wire_len(30)];
        Weights::encode_into(4, &[1.0; 30], &mut weights);
        assert!(matches!(
            Transition::decode(&weights),
            Err(DecodeError::Magic(_))
        ));
    }

    /// What the wire fuzz target found (`fuzz/corpus/wire_messages/`): a header
    /// with a matching checksum but bits no encoder sets decoded, to bytes that
    /// encode differently. Each such field is refused by name.
    #[test]
    fn a_checksum_valid_header_no_encoder_writes_is_refused() {
        let found = include_bytes!("../../fuzz/corpus/wire_messages/noncanonical-header.bin");
        assert!(matches!(
            Transition::decode(found),
            Err(DecodeError::NonCanonical(_))
        ));
        let resealed = |at: usize, value: u32| {
            let mut bytes = transition().encode();
            bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
            let sum = message_checksum(&bytes, TRANSITION_CHECKSUM_AT);
            bytes[TRANSITION_CHECKSUM_AT..TRANSITION_CHECKSUM_AT + 8]
                .copy_from_slice(&sum.to_le_bytes());
            Transition::decode(&bytes)
        };
        assert_eq!(resealed(4, 0b1010), Err(DecodeError::NonCanonical("flags")));
        assert_eq!(resealed(4 * 9, 1), Err(DecodeError::NonCanonical("pad")));
        assert_eq!(
            resealed(4 * 5, 4),
            Err(DecodeError::NonCanonical("executed"))
        );
        assert!(resealed(4 * 5, 3).is_ok(), "all of the horizon executed");
        let mut weights = vec![0u8; Weights::wire_len(2)];
        Weights::encode_into(3, &[1.0, 2.0], &mut weights);
        weights[5] = 1;
        let sum = message_checksum(&weights, WEIGHTS_CHECKSUM_AT);
        weights[24..32].copy_from_slice(&sum.to_le_bytes());
        assert_eq!(
            Weights::decode(&weights),
            Err(DecodeError::NonCanonical("pad"))
        );
    }

    #[test]
    fn weights_round_trip() {
        let mut bytes = vec![0u8; Weights::wire_len(3)];
        Weights::encode_into(12, &[1.0, -2.0, 3.5], &mut bytes);
        assert_eq!(Weights::peek_version(&bytes), Some(12));
        assert_eq!(
            Weights::decode(&bytes).unwrap(),
            Weights {
                version: 12,
                params: vec![1.0, -2.0, 3.5]
            }
        );
        bytes[40] ^= 0xff;
        assert_eq!(Weights::decode(&bytes), Err(DecodeError::Checksum));
        // The version is covered too.
        let mut bytes = vec![0u8; Weights::wire_len(3)];
        Weights::encode_into(12, &[1.0, -2.0, 3.5], &mut bytes);
        bytes[8] ^= 1;
        assert_eq!(Weights::decode(&bytes), Err(DecodeError::Checksum));
    }
}
