//! Per-actor stream checks: transitions of an episode arrive in order, and an
//! episode left open by a restarted actor is counted as dropped. An actor's
//! first transition to this learner process may come mid-episode (the learner
//! was restarted while the actor went on): that episode is counted as joined.

use std::collections::HashMap;

use himaq_common::messages::Transition;

use super::LearnerCounters;

/// Where each actor's stream stands, to check order and spot dropped episodes.
#[derive(Debug, Default)]
pub(super) struct ActorStream {
    episode_id: u64,
    next_step: u32,
    open: bool,
    received: u64,
}

pub(super) fn check_order(
    streams: &mut HashMap<u32, ActorStream>,
    counters: &mut LearnerCounters,
    t: &Transition,
) {
    let stream = streams.entry(t.actor_id).or_default();
    stream.received += 1;
    if stream.open && t.episode_id == stream.episode_id {
        if t.step != stream.next_step {
            counters.order_violations += 1;
            tracing::warn!(
                actor = t.actor_id,
                "transition {} of episode {} arrived, expected {}",
                t.step,
                t.episode_id,
                stream.next_step
            );
        }
    } else {
        if stream.open {
            counters.dropped_episodes += 1;
            tracing::info!(
                actor = t.actor_id,
                "episode {} left unfinished: dropped",
                stream.episode_id
            );
        }
        // This process's first transition from the actor: its episode was under
        // way when the learner (re)started.
        let joined = stream.received == 1;
        if t.step != 0 && joined {
            counters.joined_episodes += 1;
            tracing::info!(
                actor = t.actor_id,
                "joined episode {} at step {} (the learner started while it was under way)",
                t.episode_id,
                t.step
            );
        } else if t.step != 0 {
            counters.order_violations += 1;
            tracing::warn!(
                actor = t.actor_id,
                "episode {} began at step {}",
                t.episode_id,
                t.step
            );
        }
        stream.episode_id = t.episode_id;
    }
    stream.next_step = t.step + 1;
    stream.open = !t.flags.episode_ended();
}

#[cfg(test)]
mod tests {
    use super::*;
    use himaq_common::messages::TransitionFlags;

    fn t(actor_id: u32, episode_id: u64, step: u32, ended: bool) -> Transition {
        Transition {
            actor_id,
            episode_id,
            step,
            code: 0,
            policy_version: 0,
            reward: 0.0,
            flags: TransitionFlags {
                time_limit: ended,
                ..Default::default()
            },
            executed: 1,
            horizon: 1,
            state: vec![0.0],
            next_state: vec![0.0],
            actions: vec![0.0],
        }
    }

    #[test]
    fn order_checks_and_dropped_episodes() {
        let (mut streams, mut c) = (HashMap::new(), LearnerCounters::default());
        for tr in [
            t(0, 1, 0, false),
            t(1, 9, 0, false),
            t(0, 1, 1, true),
            t(0, 2, 0, false),
            t(1, 9, 1, false),
        ] {
            check_order(&mut streams, &mut c, &tr);
        }
        assert_eq!((c.order_violations, c.dropped_episodes), (0, 0));
        // Actor 1 restarted: a new episode while 9 was open drops 9.
        check_order(&mut streams, &mut c, &t(1, 100, 0, false));
        assert_eq!(c.dropped_episodes, 1);
        // A gap inside an episode, and an episode that does not start at 0.
        check_order(&mut streams, &mut c, &t(0, 2, 2, false));
        check_order(&mut streams, &mut c, &t(1, 101, 3, false));
        assert_eq!(c.order_violations, 2);
        // A restarted learner meets actor 2 mid-episode: joined, not a violation.
        check_order(&mut streams, &mut c, &t(2, 7, 5, false));
        check_order(&mut streams, &mut c, &t(2, 7, 6, true));
        assert_eq!((c.order_violations, c.joined_episodes), (2, 1));
    }
}
