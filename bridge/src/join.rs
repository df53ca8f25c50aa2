//! Joining a run: an actor host asks the learner host for `actors` slots and gets
//! a range of actor ids after the local actors', the generation its actors start
//! at, the run's configuration and the codebook its actors decode codes with.
//! A host that comes back under the same name gets its own ids again, with a
//! later generation, so that its episode ids never repeat.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Bumped when the messages between bridges change.
pub const PROTOCOL: u32 = 1;
/// A join reply carries the codebook (a few MB); more is refused.
pub const MAX_REPLY_BYTES: u64 = 256 << 20;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum JoinError {
    #[error("the learner host speaks bridge protocol {theirs}, this host {ours}: run the same himaq version on both")]
    Protocol { ours: u32, theirs: u32 },
    #[error("host `{host}` asked for {asked} actor slots; {left} of the run's {capacity} remain (cluster.remote_actors)")]
    Full {
        host: String,
        asked: u32,
        left: u32,
        capacity: u32,
    },
    #[error("host `{host}` joined with {had} actors before and asks for {asked} now: rejoin with at most {had}, or under another --host name")]
    Grown { host: String, had: u32, asked: u32 },
    #[error("a join request must ask for 1 to 256 actors (asked {0})")]
    BadCount(u32),
    #[error("a malformed join message: {0}")]
    Malformed(String),
    #[error("the learner host refused: {0}")]
    Refused(String),
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub protocol: u32,
    /// A name the host keeps across restarts (`--host`, default its hostname).
    pub host: String,
    pub actors: u32,
}

/// One file of the codebook's `checkpoints/` folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunFile {
    pub name: String,
    pub bytes: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinReply {
    pub protocol: u32,
    pub first_actor_id: u32,
    pub actors: u32,
    /// The generation the host's actors start at.
    pub generation: u64,
    /// The run's config.toml, as the learner reads it.
    pub config_toml: String,
    /// The pretrained codebook's checkpoint files (none for primitive actions).
    pub codebook: Vec<RunFile>,
}

impl JoinReply {
    pub fn encode(&self) -> Vec<u8> {
        bincode::serialize(self).expect("a join reply serialises")
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, JoinError> {
        use bincode::Options;
        let reply: Self = bincode::DefaultOptions::new()
            .with_fixint_encoding()
            .allow_trailing_bytes()
            .with_limit(MAX_REPLY_BYTES)
            .deserialize(bytes)
            .map_err(|e| JoinError::Malformed(e.to_string()))?;
        if reply.protocol != PROTOCOL {
            return Err(JoinError::Protocol {
                ours: PROTOCOL,
                theirs: reply.protocol,
            });
        }
        Ok(reply)
    }
}

/// One actor host's ids.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct HostSlots {
    pub first_actor_id: u32,
    pub actors: u32,
    /// The generation its next join starts at (past every episode seen).
    pub next_generation: u64,
}

/// The learner host's book of which ids each actor host holds.
#[derive(Debug, Clone)]
pub struct Slots {
    /// The first id after the local actors'.
    first_remote: u32,
    capacity: u32,
    hosts: BTreeMap<String, HostSlots>,
}

impl Slots {
    pub fn new(local_actors: u32, capacity: u32) -> Self {
        Self {
            first_remote: local_actors,
            capacity,
            hosts: BTreeMap::new(),
        }
    }

    fn used(&self) -> u32 {
        self.hosts.values().map(|h| h.actors).sum()
    }

    /// The ids and generation for `request`: a new range for a new host, the
    /// same one (and the next generation) for a host that joined before.
    pub fn admit(&mut self, request: &JoinRequest) -> Result<HostSlots, JoinError> {
        if request.protocol != PROTOCOL {
            return Err(JoinError::Protocol {
                ours: PROTOCOL,
                theirs: request.protocol,
            });
        }
        if !(1..=256).contains(&request.actors) {
            return Err(JoinError::BadCount(request.actors));
        }
        if let Some(known) = self.hosts.get_mut(&request.host) {
            if request.actors > known.actors {
                return Err(JoinError::Grown {
                    host: request.host.clone(),
                    had: known.actors,
                    asked: request.actors,
                });
            }
            let slots = HostSlots {
                actors: request.actors,
                ..known.clone()
            };
            known.next_generation += 1;
            return Ok(slots);
        }
        let left = self.capacity - self.used();
        if request.actors > left {
            return Err(JoinError::Full {
                host: request.host.clone(),
                asked: request.actors,
                left,
                capacity: self.capacity,
            });
        }
        let slots = HostSlots {
            first_actor_id: self.first_remote + self.used(),
            actors: request.actors,
            next_generation: 0,
        };
        self.hosts.insert(
            request.host.clone(),
            HostSlots {
                next_generation: 1,
                ..slots.clone()
            },
        );
        Ok(slots)
    }

    /// The host holding `actor_id`, if one does.
    pub fn host_of(&self, actor_id: u32) -> Option<&str> {
        self.hosts
            .iter()
            .find(|(_, h)| (h.first_actor_id..h.first_actor_id + h.actors).contains(&actor_id))
            .map(|(name, _)| name.as_str())
    }

    /// Records that `actor_id` acted in `generation`: the host's next join
    /// starts after it.
    pub fn saw_generation(&mut self, actor_id: u32, generation: u64) {
        if let Some(h) = self
            .hosts
            .values_mut()
            .find(|h| (h.first_actor_id..h.first_actor_id + h.actors).contains(&actor_id))
        {
            h.next_generation = h.next_generation.max(generation + 1);
        }
    }

    pub fn hosts(&self) -> &BTreeMap<String, HostSlots> {
        &self.hosts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ask(host: &str, actors: u32) -> JoinRequest {
        JoinRequest {
            protocol: PROTOCOL,
            host: host.into(),
            actors,
        }
    }

    #[test]
    fn hosts_get_ranges_after_the_local_actors_and_keep_them() {
        let mut slots = Slots::new(2, 4);
        let a = slots.admit(&ask("a", 2)).unwrap();
        assert_eq!((a.first_actor_id, a.actors, a.next_generation), (2, 2, 0));
        let b = slots.admit(&ask("b", 2)).unwrap();
        assert_eq!(b.first_actor_id, 4);
        assert_eq!(slots.host_of(5), Some("b"));
        assert_eq!(slots.host_of(1), None, "a local actor is no host's");
        assert_eq!(slots.host_of(6), None);
        // `a` comes back: the same ids, a later generation than any it used.
        slots.saw_generation(3, 4);
        let again = slots.admit(&ask("a", 1)).unwrap();
        assert_eq!((again.first_actor_id, again.next_generation), (2, 5));
    }

    #[test]
    fn refuses_past_capacity_growth_and_other_protocols() {
        let mut slots = Slots::new(1, 3);
        slots.admit(&ask("a", 2)).unwrap();
        assert!(matches!(
            slots.admit(&ask("b", 2)),
            Err(JoinError::Full { left: 1, .. })
        ));
        assert!(matches!(
            slots.admit(&ask("a", 3)),
            Err(JoinError::Grown { had: 2, .. })
        ));
        assert!(matches!(
            slots.admit(&ask("c", 0)),
            Err(JoinError::BadCount(0))
        ));
        let mut old = ask("c", 1);
        old.protocol = 0;
        assert!(matches!(slots.admit(&old), Err(JoinError::Protocol { .. })));
    }

    #[test]
    fn a_reply_round_trips_and_junk_is_an_error() {
        let reply = JoinReply {
            protocol: PROTOCOL,
            first_actor_id: 3,
            actors: 2,
            generation: 1,
            config_toml: "[run]\n".into(),
            codebook: vec![RunFile {
                name: "codebook.json".into(),
                bytes: vec![1, 2, 3],
            }],
        };
        assert_eq!(JoinReply::decode(&reply.encode()).unwrap(), reply);
        assert!(matches!(
            JoinReply::decode(&[0xff; 7]),
            Err(JoinError::Malformed(_))
        ));
        // A length prefix claiming far more than the limit is refused, not allocated.
        let mut huge = reply.encode();
        huge[20..28].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(JoinReply::decode(&huge).is_err());
    }
}
