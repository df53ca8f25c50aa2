//! What the votes say, as the HiMAQ and MAQ papers report a human study:
//!
//! - **Turing**: per source, the share of its clips judged human, with the
//!   95% Wilson score interval (a binomial share's interval that stays inside
//!   [0, 1] and behaves with few votes). The human clips' own share is the
//!   calibration: an agent "fools" evaluators as often as people do when its
//!   share reaches the humans'.
//! - **Ranking**: per source, the mean rank it was given (1 = judged most
//!   human-like) with a 95% percentile-bootstrap interval over the votes
//!   (`himaq_common::metrics::aggregate::bootstrap_ci`) over the ranks it
//!   was given, and the pairwise win rate: over every comparison of a clip of
//!   the row's source with one of the column's in one ranking vote, the share
//!   in which the row's was ranked above (MAQ's heatmap).
//!
//! Every interval treats each judgment as independent. They are not quite:
//! every participant judges every clip, so judgments cluster by participant
//! and by clip, and the intervals are narrower than a participant-level
//! analysis would give; `votes.csv` holds what such an analysis needs.
//!
//! The same tables go to the admin page, to CSV and to SVG.

use std::fmt::Write as _;
use std::path::Path;

use himaq_common::metrics::aggregate::bootstrap_ci;

use crate::design::TrialKind;
use crate::store::StoredVote;

/// z for a two-sided 95% interval.
const Z95: f64 = 1.959_963_984_540_054;

#[derive(Debug, Clone, PartialEq)]
pub struct TuringRow {
    pub source: String,
    pub human: bool,
    pub votes: usize,
    pub judged_human: usize,
    pub share: f64,
    pub low: f64,
    pub high: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RankingRow {
    pub source: String,
    pub votes: usize,
    pub mean_rank: f64,
    pub low: f64,
    pub high: f64,
}

/// Win counts between sources: `wins[i][j]` of `met[i][j]` ranking votes
/// put source i above source j.
#[derive(Debug, Clone, PartialEq)]
pub struct Pairwise {
    pub sources: Vec<String>,
    pub wins: Vec<Vec<usize>>,
    pub met: Vec<Vec<usize>>,
}

impl Pairwise {
    pub fn rate(&self, i: usize, j: usize) -> Option<f64> {
        (self.met[i][j] > 0).then(|| self.wins[i][j] as f64 / self.met[i][j] as f64)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Results {
    pub turing: Vec<TuringRow>,
    pub ranking: Vec<RankingRow>,
    pub pairwise: Pairwise,
    pub votes: usize,
}

/// The 95% Wilson score interval of `k` successes in `n` trials.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The tables over `votes`; `sources` fixes the order of the rows (agents,
/// then the demos' makers).
pub fn compute(votes: &[StoredVote], sources: &[String]) -> Results {
    let turing = sources
        .iter()
        .filter_map(|source| {
            let judged: Vec<(bool, bool)> = votes
                .iter()
                .filter_map(|v| v.turing.as_ref())
                .filter(|t| &t.source == source)
                .map(|t| (t.human, t.judged_human))
                .collect();
            let human = judged.first()?.0;
            let k = judged.iter().filter(|(_, verdict)| *verdict).count();
            let (low, high) = wilson(k, judged.len());
            Some(TuringRow {
                source: source.clone(),
                human,
                votes: judged.len(),
                judged_human: k,
                share: k as f64 / judged.len() as f64,
                low,
                high,
            })
        })
        .collect();
    let orders: Vec<&Vec<String>> = votes.iter().filter_map(|v| v.ranking.as_ref()).collect();
    let ranking = sources
        .iter()
        .filter_map(|source| {
            let ranks: Vec<f64> = orders
                .iter()
                .flat_map(|order| {
                    order
                        .iter()
                        .enumerate()
                        .filter(|(_, s)| *s == source)
                        .map(|(r, _)| (r + 1) as f64)
                })
                .collect();
            if ranks.is_empty() {
                return None;
            }
            let (low, high) = bootstrap_ci(&ranks);
            Some(RankingRow {
                source: source.clone(),
                votes: ranks.len(),
                mean_rank: ranks.iter().sum::<f64>() / ranks.len() as f64,
                low,
                high,
            })
        })
        .collect();
    Results {
        turing,
        ranking,
        pairwise: pairwise(&orders, sources),
        votes: votes.len(),
    }
}

fn pairwise(orders: &[&Vec<String>], sources: &[String]) -> Pairwise {
    let n = sources.len();
    let (mut wins, mut met) = (vec![vec![0; n]; n], vec![vec![0; n]; n]);
    let index = |s: &String| sources.iter().position(|x| x == s);
    for order in orders {
        for (a, above) in order.iter().enumerate() {
            for below in &order[a + 1..] {
                let (Some(i), Some(j)) = (index(above), index(below)) else {
                    continue;
                };
                // Two clips of one source (two seeds of an agent) are no
                // comparison between sources.
                if i == j {
                    continue;
                }
                wins[i][j] += 1;
                met[i][j] += 1;
                met[j][i] += 1;
            }
        }
    }
    Pairwise {
        sources: sources.to_vec(),
        wins,
        met,
    }
}

impl Results {
    pub fn turing_csv(&self) -> String {
        let mut csv = String::from("source,human,votes,judged_human,share,ci_low,ci_high\n");
        for r in &self.turing {
            let _ = writeln!(
                csv,
                "{},{},{},{},{:.4},{:.4},{:.4}",
                csv_field(&r.source),
                r.human,
                r.votes,
                r.judged_human,
                r.share,
                r.low,
                r.high
            );
        }
        csv
    }

    pub fn ranking_csv(&self) -> String {
        let mut csv = String::from("source,votes,mean_rank,ci_low,ci_high\n");
        for r in &self.ranking {
            let _ = writeln!(
                csv,
                "{},{},{:.4},{:.4},{:.4}",
                csv_field(&r.source),
                r.votes,
                r.mean_rank,
                r.low,
                r.high
            );
        }
        csv
    }

    pub fn pairwise_csv(&self) -> String {
        let p = &self.pairwise;
        let mut csv = String::from("row,column,wins,comparisons,win_rate\n");
        for i in 0..p.sources.len() {
            for j in 0..p.sources.len() {
                if let Some(rate) = p.rate(i, j) {
                    let _ = writeln!(
                        csv,
                        "{},{},{},{},{rate:.4}",
                        csv_field(&p.sources[i]),
                        csv_field(&p.sources[j]),
                        p.wins[i][j],
                        p.met[i][j]
                    );
                }
            }
        }
        csv
    }

    /// The pairwise win rates as a heatmap: row source over column source,
    /// white (0) to blue (1), each cell labelled with its rate and count.
    pub fn heatmap_svg(&self) -> String {
        let p = &self.pairwise;
        let n = p.sources.len();
        // Row labels to the left, column labels slanted above.
        let (cell, left, top) = (72.0, 150.0, 120.0);
        let (width, height) = (left + cell * n as f64 + 60.0, top + cell * n as f64 + 10.0);
        let mut svg = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"12\">\n\
             <text x=\"10\" y=\"18\" font-size=\"14\">P(row ranked more human-like than column) (comparisons)</text>\n"
        );
        for (i, source) in p.sources.iter().enumerate() {
            let centre_y = top + cell * (i as f64 + 0.5);
            let _ = writeln!(
                svg,
                "<text x=\"{:.1}\" y=\"{centre_y:.1}\" text-anchor=\"end\" dominant-baseline=\"middle\">{}</text>",
                left - 8.0,
                xml_escape(source)
            );
            let (x, y) = (left + cell * (i as f64 + 0.5), top - 8.0);
            let _ = writeln!(
                svg,
                "<text x=\"{x:.1}\" y=\"{y:.1}\" transform=\"rotate(-35 {x:.1} {y:.1})\">{}</text>",
                xml_escape(source)
            );
        }
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (left + cell * j as f64, top + cell * i as f64);
                let (fill, text) = match p.rate(i, j) {
                    Some(rate) => (blue(rate), format!("{rate:.2} ({})", p.met[i][j])),
                    None => ("#eeeeee".to_string(), "-".to_string()),
                };
                let ink = if p.rate(i, j).is_some_and(|r| r > 0.6) {
                    "white"
                } else {
                    "black"
                };
                let _ = writeln!(
                    svg,
                    "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{cell}\" height=\"{cell}\" fill=\"{fill}\" stroke=\"white\"/>\
                     <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" dominant-baseline=\"middle\" fill=\"{ink}\">{text}</text>",
                    x + cell / 2.0,
                    y + cell / 2.0
                );
            }
        }
        svg.push_str("</svg>\n");
        svg
    }

    /// The tables as JSON (the admin page's numbers, for scripts).
    pub fn to_json(&self) -> serde_json::Value {
        let turing: Vec<_> = self
            .turing
            .iter()
            .map(|r| {
                serde_json::json!({"source": r.source, "human": r.human, "votes": r.votes,
                "judged_human": r.judged_human, "share": r.share, "ci95": [r.low, r.high]})
            })
            .collect();
        let ranking: Vec<_> = self
            .ranking
            .iter()
            .map(|r| {
                serde_json::json!({"source": r.source, "votes": r.votes,
                "mean_rank": r.mean_rank, "ci95": [r.low, r.high]})
            })
            .collect();
        serde_json::json!({"votes": self.votes, "turing": turing, "ranking": ranking,
            "pairwise": {"sources": self.pairwise.sources, "wins": self.pairwise.wins,
            "comparisons": self.pairwise.met}})
    }
}

/// Every vote, one row each; participants by number, never by token.
pub fn votes_csv(votes: &[StoredVote]) -> String {
    let mut csv = String::from("participant,trial,kind,shown,answer,created\n");
    for v in votes {
        let answer = match (&v.turing, &v.ranking) {
            (Some(t), _) if t.judged_human => "human".to_string(),
            (Some(_), _) => "agent".to_string(),
            (None, Some(order)) => order.join(" > "),
            (None, None) => String::new(),
        };
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{}",
            v.participant,
            v.trial,
            match v.kind {
                TrialKind::Turing => "turing",
                TrialKind::Ranking => "ranking",
            },
            csv_field(&v.shown.join(" | ")),
            csv_field(&answer),
            v.created
        );
    }
    csv
}

/// The export's files, in the order they are listed.
pub const EXPORT_FILES: [&str; 6] = [
    "turing.csv",
    "ranking.csv",
    "pairwise.csv",
    "votes.csv",
    "heatmap.svg",
    "results.json",
];

/// The export's files ([`EXPORT_FILES`]): name and contents.
pub fn export_files(results: &Results, votes: &[StoredVote]) -> Vec<(&'static str, String)> {
    let contents = [
        results.turing_csv(),
        results.ranking_csv(),
        results.pairwise_csv(),
        votes_csv(votes),
        results.heatmap_svg(),
        serde_json::to_string_pretty(&results.to_json()).expect("JSON of plain values"),
    ];
    EXPORT_FILES.into_iter().zip(contents).collect()
}

/// Writes [`export_files`] into `out`, each file atomically.
pub fn write_export(
    out: &Path,
    results: &Results,
    votes: &[StoredVote],
) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut written = Vec::new();
    for (name, contents) in export_files(results, votes) {
        himaq_common::run_dir::write_atomically(&out.join(name), contents)?;
        written.push(name.to_string());
    }
    Ok(written)
}

fn blue(rate: f64) -> String {
    // White to a saturated blue (#08519c), linear in the rate.
    let mix = |from: f64, to: f64| (from + (to - from) * rate.clamp(0.0, 1.0)).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        mix(255.0, 8.0),
        mix(255.0, 81.0),
        mix(255.0, 156.0)
    )
}

fn csv_field(text: &str) -> String {
    match text.contains([',', '"', '\n']) {
        true => format!("\"{}\"", text.replace('"', "\"\"")),
        false => text.to_string(),
    }
}

pub(crate) fn xml_escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::TuringJudgment;

    fn turing(who: &str, human: bool, verdict: bool) -> StoredVote {
        StoredVote {
            participant: 1,
            trial: 1,
            kind: TrialKind::Turing,
            shown: vec![who.into()],
            turing: Some(TuringJudgment {
                source: who.into(),
                human,
                judged_human: verdict,
            }),
            ranking: None,
            created: "0".into(),
        }
    }

    fn ranking(order: &[&str]) -> StoredVote {
        StoredVote {
            participant: 1,
            trial: 2,
            kind: TrialKind::Ranking,
            shown: order.iter().map(|s| s.to_string()).collect(),
            turing: None,
            ranking: Some(order.iter().map(|s| s.to_string()).collect()),
            created: "0".into(),
        }
    }

    #[test]
    fn wilson_matches_the_textbook_values() {
        // 4 of 10: (0.1682, 0.6873) (Wilson 1927; e.g. R's prop.test without
        // continuity correction).
        let (low, high) = wilson(4, 10);
        assert!(
            (low - 0.1682).abs() < 1e-4 && (high - 0.6873).abs() < 1e-4,
            "{low} {high}"
        );
        let (low, high) = wilson(0, 5);
        assert_eq!(low, 0.0);
        assert!((high - 0.4345).abs() < 1e-4, "{high}");
        assert!(wilson(0, 0).0.is_nan());
    }

    #[test]
    fn shares_ranks_and_win_rates_count_every_vote() {
        let sources: Vec<String> = ["A", "B", "human"].iter().map(|s| s.to_string()).collect();
        let votes = vec![
            turing("A", false, true),
            turing("A", false, false),
            turing("human", true, true),
            ranking(&["human", "A", "B"]),
            ranking(&["A", "human", "B"]),
        ];
        let results = compute(&votes, &sources);
        assert_eq!(results.turing.len(), 2, "B had no Turing vote");
        assert_eq!(
            (results.turing[0].votes, results.turing[0].judged_human),
            (2, 1)
        );
        assert_eq!(results.turing[1].share, 1.0);
        let ranks: Vec<f64> = results.ranking.iter().map(|r| r.mean_rank).collect();
        assert_eq!(ranks, vec![1.5, 3.0, 1.5]);
        let p = &results.pairwise;
        assert_eq!(p.rate(0, 1), Some(1.0));
        assert_eq!(p.rate(2, 0), Some(0.5));
        assert_eq!(p.rate(1, 2), Some(0.0));
        assert_eq!(p.rate(0, 0), None);
        assert!(results.pairwise_csv().contains("A,B,2,2,1.0000"));
        let svg = results.heatmap_svg();
        assert!(svg.starts_with("<svg") && svg.contains("1.00 (2)"));
    }

    #[test]
    fn text_is_escaped_for_csv_and_svg() {
        assert_eq!(csv_field("RLPD (a=1, b=2)"), "\"RLPD (a=1, b=2)\"");
        assert_eq!(xml_escape("<a&b>"), "&lt;a&amp;b&gt;");
    }
}
