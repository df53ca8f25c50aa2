//! The study's design: which trials there are, and in what order each
//! participant sees them.
//!
//! - A **Turing trial** shows one clip and asks "human or agent?". Every clip
//!   of the catalog is one, human and agent alike, so the share of human clips
//!   judged human calibrates the agents' shares.
//! - A **ranking trial** shows, side by side, the clips that start from one
//!   demo's initial state: the demo itself and each agent's episode from that
//!   state (`himaq render --from-demos`), to be ordered from most to least
//!   human-like. A start with exactly one human clip and at least one agent's
//!   is a trial.
//!
//! Each participant sees every trial once, in an order drawn for them: all
//! Turing trials first, shuffled, then the ranking trials, shuffled, each
//! with its clips laid out in a shuffled order (so no source owns the first
//! place on the page). Turing trials come first because a ranking trial
//! shows a clip among others of its start and says one of them is a
//! person's: a participant who had ranked a clip would judge it again in its
//! Turing trial knowing more than the trial shows.

use rand::seq::SliceRandom;
use rand::Rng;

use crate::catalog::{Catalog, StudyClip};
use crate::manifest::ClipStart;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrialKind {
    Turing,
    Ranking,
}

impl TrialKind {
    pub fn name(self) -> &'static str {
        match self {
            TrialKind::Turing => "turing",
            TrialKind::Ranking => "ranking",
        }
    }

    pub fn parse(name: &str) -> Option<TrialKind> {
        match name {
            "turing" => Some(TrialKind::Turing),
            "ranking" => Some(TrialKind::Ranking),
            _ => None,
        }
    }
}

/// A trial: its kind and the catalog indices of its clips.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrialSpec {
    pub kind: TrialKind,
    pub clips: Vec<usize>,
}

/// Every trial of a catalog: the Turing trials in catalog order, then one
/// ranking trial per (task, demo start) holding the human's clip and every
/// agent clip from that start.
pub fn trials(catalog: &Catalog) -> Vec<TrialSpec> {
    let mut trials: Vec<TrialSpec> = (0..catalog.clips.len())
        .map(|i| TrialSpec {
            kind: TrialKind::Turing,
            clips: vec![i],
        })
        .collect();
    // A start: the task, the demo file and the demo's index in it.
    let start_of = |c: &StudyClip| match c.start {
        ClipStart::Demo(demo) => Some((c.task.clone(), c.demo_file.clone(), demo)),
        ClipStart::Seed(_) => None,
    };
    let mut starts: Vec<_> = catalog.clips.iter().filter_map(start_of).collect();
    starts.sort();
    starts.dedup();
    for start in starts {
        let at_start: Vec<usize> = (0..catalog.clips.len())
            .filter(|&i| start_of(&catalog.clips[i]).as_ref() == Some(&start))
            .collect();
        let humans = at_start.iter().filter(|&&i| catalog.clips[i].human).count();
        if humans == 1 && at_start.len() > 1 {
            trials.push(TrialSpec {
                kind: TrialKind::Ranking,
                clips: at_start,
            });
        }
    }
    trials
}

/// One participant's trials: indices into `trials` in the order shown, each
/// with its clips in the order laid out.
pub fn participant_order(trials: &[TrialSpec], rng: &mut impl Rng) -> Vec<(usize, Vec<usize>)> {
    let mut order = Vec::with_capacity(trials.len());
    for kind in [TrialKind::Turing, TrialKind::Ranking] {
        let mut of_kind: Vec<usize> = (0..trials.len())
            .filter(|&i| trials[i].kind == kind)
            .collect();
        of_kind.shuffle(rng);
        order.extend(of_kind);
    }
    order
        .into_iter()
        .map(|t| {
            let mut layout = trials[t].clips.clone();
            layout.shuffle(rng);
            (t, layout)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn clip(source: &str, human: bool, start: ClipStart) -> StudyClip {
        StudyClip {
            key: format!("door|{source}|{start}"),
            source: source.into(),
            human,
            task: "door".into(),
            start,
            demo_file: Some("f00d".into()),
            file: "/x.mp4".into(),
        }
    }

    fn catalog() -> Catalog {
        Catalog {
            root: "/".into(),
            clips: vec![
                clip("A", false, ClipStart::Demo(3)),
                clip("B", false, ClipStart::Demo(3)),
                clip("human", true, ClipStart::Demo(3)),
                clip("A", false, ClipStart::Demo(7)),
                clip("human", true, ClipStart::Demo(7)),
                clip("human", true, ClipStart::Demo(9)),
                clip("A", false, ClipStart::Seed(100)),
                // Two human clips of one start are no ranking trial.
                clip("human", true, ClipStart::Demo(11)),
                clip("human2", true, ClipStart::Demo(11)),
                clip("A", false, ClipStart::Demo(11)),
            ],
        }
    }

    #[test]
    fn every_clip_is_a_turing_trial_and_each_shared_start_a_ranking() {
        let trials = trials(&catalog());
        let turing = trials.iter().filter(|t| t.kind == TrialKind::Turing);
        assert_eq!(turing.count(), 10);
        let ranking: Vec<&TrialSpec> = trials
            .iter()
            .filter(|t| t.kind == TrialKind::Ranking)
            .collect();
        // Demo 9 has no agent beside its human, seed 100 no human, demo 11
        // two humans.
        assert_eq!(ranking.len(), 2);
        assert_eq!(ranking[0].clips, vec![0, 1, 2]);
        assert_eq!(ranking[1].clips, vec![3, 4]);
    }

    #[test]
    fn a_participant_sees_every_trial_once_turing_trials_first() {
        let trials = trials(&catalog());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let order = participant_order(&trials, &mut rng);
        let mut seen: Vec<usize> = order.iter().map(|(t, _)| *t).collect();
        seen.sort();
        assert_eq!(seen, (0..trials.len()).collect::<Vec<_>>());
        for (t, layout) in &order {
            let mut sorted = layout.clone();
            sorted.sort();
            assert_eq!(sorted, trials[*t].clips);
        }
        let kinds: Vec<TrialKind> = order.iter().map(|(t, _)| trials[*t].kind).collect();
        let mut expected = vec![TrialKind::Turing; 10];
        expected.extend([TrialKind::Ranking; 2]);
        assert_eq!(kinds, expected);
        // Drawn per participant.
        let other = participant_order(&trials, &mut rng);
        assert_ne!(order, other);
    }
}
