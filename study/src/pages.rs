//! The HTML the study serves: plain server-rendered pages with forms (no
//! script), so they work in any browser and a participant's answer is one
//! form post.

use std::fmt::Write as _;

use crate::design::TrialKind;
use crate::results::{xml_escape as escape, Results, EXPORT_FILES};
use crate::store::{NextTrial, ParticipantProgress};

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}\
video{background:#000;max-width:100%}\
.grid{display:flex;flex-wrap:wrap;gap:1em}.grid figure{margin:0}\
button{font-size:1.1em;padding:.5em 1.5em;margin:.5em .5em 0 0}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:.3em .6em;text-align:left}\
.error{color:#a00}.muted{color:#666}";

pub fn page(title: &str, body: &str) -> String {
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{}</title><style>{STYLE}</style></head><body>\n{body}\n</body></html>\n",
        escape(title)
    )
}

pub fn landing() -> String {
    page(
        "Study",
        "<h1>A study of movement</h1><p>Open the personal link you were given to take part.</p>",
    )
}

/// An error page; `next` links a participant back to their next trial.
pub fn error(status: u16, message: &str, next: Option<&str>) -> String {
    let link = next.map_or(String::new(), |next| {
        format!(
            "<p><a href=\"{}\" id=\"next\">Go on to your next trial</a></p>",
            escape(next)
        )
    });
    page(
        "Error",
        &format!(
            "<h1>Error {status}</h1><p class=\"error\" id=\"error\">{}</p>{link}",
            escape(message)
        ),
    )
}

/// A participant's current trial.
pub fn trial(token: &str, next: &NextTrial) -> String {
    let clip = |id: &str| format!("/p/{token}/clip/{id}");
    let mut body = format!(
        "<p class=\"muted\" id=\"progress\">Trial {} of {}</p>",
        next.answered + 1,
        next.total
    );
    let action = format!("/p/{token}/vote");
    match next.kind {
        TrialKind::Turing => {
            let _ = write!(
                body,
                "<h1>Human or agent?</h1>\
                 <p>This robot hand was moved either by a person \
                 or by a trained agent. Watch it, then answer.</p>\
                 <video src=\"{}\" autoplay loop muted playsinline width=\"480\"></video>\
                 <form method=\"post\" action=\"{action}\" id=\"vote\">\
                 <input type=\"hidden\" name=\"trial\" value=\"{}\">\
                 <button name=\"answer\" value=\"human\" id=\"answer-human\">Human</button>\
                 <button name=\"answer\" value=\"agent\" id=\"answer-agent\">Agent</button></form>",
                clip(&next.layout[0]),
                next.trial
            );
        }
        TrialKind::Ranking => {
            let n = next.layout.len();
            let _ = write!(
                body,
                "<h1>Which looks most human?</h1>\
                 <p>These {n} clips start from the same state; one is a person's. Give each a rank, \
                 from 1 (most human-like) to {n} (least), each rank once.</p>\
                 <form method=\"post\" action=\"{action}\" id=\"vote\">\
                 <input type=\"hidden\" name=\"trial\" value=\"{}\"><div class=\"grid\">",
                next.trial
            );
            for (i, id) in next.layout.iter().enumerate() {
                let letter = (b'A' + (i % 26) as u8) as char;
                let options: String = (1..=n)
                    .map(|r| format!("<option value=\"{r}\">{r}</option>"))
                    .collect();
                let _ = write!(
                    body,
                    "<figure><video src=\"{}\" autoplay loop muted playsinline width=\"320\"></video>\
                     <figcaption>Clip {letter}: rank <select name=\"rank.{id}\" id=\"rank-{i}\" required>\
                     <option value=\"\">-</option>{options}</select></figcaption></figure>",
                    clip(id)
                );
            }
            body.push_str("</div><button type=\"submit\" id=\"submit-ranking\">Submit ranking</button></form>");
        }
    }
    page("Study trial", &body)
}

pub fn finished(total: usize) -> String {
    page(
        "Thank you",
        &format!(
            "<h1>Thank you</h1><p id=\"done\">All {total} trials are answered. You may close this page.</p>"
        ),
    )
}

/// The admin page: progress, the participants' links, the results and the
/// exports.
pub fn admin(
    base: &str,
    secret: &str,
    participants: &[ParticipantProgress],
    results: &Results,
) -> String {
    let admin = format!("/admin/{secret}");
    let finished = participants
        .iter()
        .filter(|p| p.answered == p.total && p.total > 0)
        .count();
    let started = participants.iter().filter(|p| p.answered > 0).count();
    let mut body = format!(
        "<h1>Study results</h1><p id=\"summary\">{} participants ({started} started, {finished} finished), \
         <span id=\"vote-count\">{}</span> votes.</p>",
        participants.len(),
        results.votes
    );
    body.push_str("<h2>Turing trials: judged human</h2><table id=\"turing\"><tr><th>source</th><th>votes</th><th>judged human</th><th>share</th><th>95% interval (Wilson)</th></tr>");
    for r in &results.turing {
        let _ = write!(
            body,
            "<tr><td>{}{}</td><td>{}</td><td>{}</td><td>{:.2}</td><td>[{:.2}, {:.2}]</td></tr>",
            escape(&r.source),
            if r.human { " (demos)" } else { "" },
            r.votes,
            r.judged_human,
            r.share,
            r.low,
            r.high
        );
    }
    body.push_str("</table><h2>Ranking trials: mean rank (1 = most human-like)</h2><table id=\"ranking\"><tr><th>source</th><th>votes</th><th>mean rank</th><th>95% interval (bootstrap)</th></tr>");
    for r in &results.ranking {
        let _ = write!(
            body,
            "<tr><td>{}</td><td>{}</td><td>{:.2}</td><td>[{:.2}, {:.2}]</td></tr>",
            escape(&r.source),
            r.votes,
            r.mean_rank,
            r.low,
            r.high
        );
    }
    let exports: Vec<String> = EXPORT_FILES
        .iter()
        .map(|name| format!("<a href=\"{admin}/export/{name}\">{name}</a>"))
        .collect();
    let _ = write!(
        body,
        "</table><h2>Pairwise win rates</h2>{}<p>Export: {}</p>",
        results.heatmap_svg(),
        exports.join(" · ")
    );
    let _ = write!(
        body,
        "<h2>Participants</h2><form method=\"post\" action=\"{admin}/participants\" id=\"invite\">\
         Make <input name=\"count\" id=\"invite-count\" type=\"number\" min=\"1\" max=\"1000\" value=\"1\"> links \
         labelled <input name=\"label\" id=\"invite-label\" maxlength=\"80\"> \
         <button type=\"submit\" id=\"invite-submit\">Make links</button></form>\
         <table id=\"participants\"><tr><th>#</th><th>label</th><th>link</th><th>answered</th></tr>"
    );
    for p in participants {
        let link = escape(&format!("{base}/p/{}", p.token));
        let _ = write!(
            body,
            "<tr><td>{}</td><td>{}</td><td><a class=\"participant-link\" href=\"{link}\">{link}</a></td><td>{} / {}</td></tr>",
            p.id,
            escape(&p.label),
            p.answered,
            p.total
        );
    }
    body.push_str("</table>");
    page("Study admin", &body)
}
