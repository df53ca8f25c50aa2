//! The study's design: which trials there are, and in what order each
//! participant sees them.
//!
//! - A **Turing trial** shows one clip and asks "human or agent?". Every clip
//!   of the catalog is one, human and agent alike, so the share of human clips
//!   judged human calibrates the agents' shares.
//! - A **ranking trial** shows, side by side, the clips that start from one
//!   demo's initial state: the demo itself and each agent's episode from that
//!   state (`himaq render --from-demos`), to be ordered from most to least
//!   human-like. A start with the human's clip and at least one agent's is a
//!   trial.
//!
//! Each participant sees every trial once, in an order drawn for them: the
//! Turing and the ranking trials each shuffled, then the ranking trials
//! spread evenly among the Turing ones (so no participant meets all of one
//! kind first), and the clips of a ranking trial laid out in a shuffled order
//! (so no source owns the first place on the page).

use rand::seq::SliceRandom;
use rand::Rng;

use crate::catalog::Catalog;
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
    let mut starts: Vec<(&str, usize)> = catalog
        .clips
        .iter()
        .filter_map(|c| match c.start {
            ClipStart::Demo(demo) => Some((c.task.as_str(), demo)),
            ClipStart::Seed(_) => None,
        })
        .collect();
    starts.sort();
    starts.dedup();
    for (task, demo) in starts {
        let at_start: Vec<usize> = (0..catalog.clips.len())
            .filter(|&i| {
                let clip = &catalog.clips[i];
                clip.task == task && clip.start == ClipStart::Demo(demo)
            })
            .collect();
        let humans = at_start.iter().filter(|&&i| catalog.clips[i].human).count();
        if humans >= 1 && humans < at_start.len() {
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
    let of_kind = |kind| -> Vec<usize> {
        (0..trials.len())
            .filter(|&i| trials[i].kind == kind)
            .collect()
    };
    let (mut turing, mut ranking) = (of_kind(TrialKind::Turing), of_kind(TrialKind::Ranking));
    turing.shuffle(rng);
    ranking.shuffle(rng);
    let order = interleave(&turing, &ranking);
    order
        .into_iter()
        .map(|t| {
            let mut layout = trials[t].clips.clone();
            layout.shuffle(rng);
            (t, layout)
        })
        .collect()
}

/// `few` spread evenly through `many`: the j-th of `few` goes after
/// `(j + 1) * many.len() / (few.len() + 1)` of `many`.
fn interleave(many: &[usize], few: &[usize]) -> Vec<usize> {
    let (many, few) = match many.len() >= few.len() {
        true => (many, few),
        false => (few, many),
    };
    let mut out = Vec::with_capacity(many.len() + few.len());
    let mut taken = 0;
    for (j, &f) in few.iter().enumerate() {
        let until = (j + 1) * many.len() / (few.len() + 1);
        out.extend_from_slice(&many[taken..until]);
        taken = until;
        out.push(f);
    }
    out.extend_from_slice(&many[taken..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::StudyClip;
    use rand::SeedableRng;

    fn clip(source: &str, human: bool, start: ClipStart) -> StudyClip {
        StudyClip {
            key: format!("door|{source}|{start}"),
            source: source.into(),
            human,
            task: "door".into(),
            start,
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
            ],
        }
    }

    #[test]
    fn every_clip_is_a_turing_trial_and_each_shared_start_a_ranking() {
        let trials = trials(&catalog());
        let turing = trials.iter().filter(|t| t.kind == TrialKind::Turing);
        assert_eq!(turing.count(), 7);
        let ranking: Vec<&TrialSpec> = trials
            .iter()
            .filter(|t| t.kind == TrialKind::Ranking)
            .collect();
        // Demo 9 has no agent beside its human, seed 100 no human.
        assert_eq!(ranking.len(), 2);
        assert_eq!(ranking[0].clips, vec![0, 1, 2]);
        assert_eq!(ranking[1].clips, vec![3, 4]);
    }

    #[test]
    fn a_participant_sees_every_trial_once_with_the_kinds_spread() {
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
        // 7 Turing and 2 ranking: the ranking trials sit after 2 and 4 Turing
        // trials, never first or last.
        let kinds: Vec<TrialKind> = order.iter().map(|(t, _)| trials[*t].kind).collect();
        assert_eq!(kinds[2], TrialKind::Ranking);
        assert_eq!(kinds[5], TrialKind::Ranking);
    }

    #[test]
    fn interleaving_keeps_every_item() {
        assert_eq!(interleave(&[1, 2, 3, 4], &[9]), vec![1, 2, 9, 3, 4]);
        assert_eq!(interleave(&[9], &[1, 2]), vec![1, 9, 2]);
        assert_eq!(interleave(&[1], &[]), vec![1]);
    }
}
