//! `himaq study serve`: the study over HTTP (axum on tokio).
//!
//! Participants reach only `/p/{token}/...` with the random token of their
//! link; the admin page lives under `/admin/{secret}`, the study's own random
//! secret. A wrong token or secret is a plain 404, so neither can be probed.
//! Clips are served by their random id, and only the files the catalog found
//! inside `--clips`: no path a request names is ever opened.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use axum::body::Body;
use axum::extract::rejection::FormRejection;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use axum::{Form, Router};
use tower::ServiceExt as _;
use tower_http::services::ServeFile;

use crate::catalog::{Catalog, CatalogError};
use crate::pages;
use crate::results;
use crate::store::{Answer, Store, StoreError, VoteError};

/// Larger request bodies are refused (413): a vote is a few hundred bytes.
pub const MAX_BODY_BYTES: usize = 16 * 1024;

/// Most links one admin request makes.
const MAX_INVITES: usize = 1000;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Catalog(#[from] CatalogError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("listening on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("serving: {0}")]
    Serve(std::io::Error),
}

pub struct ServeOptions {
    pub clips: PathBuf,
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// The address participants reach the study at (e.g. behind a TLS
    /// proxy), for the links the admin page shows; default
    /// `http://<the request's Host>`.
    pub public_url: Option<String>,
}

/// What every request sees.
struct Study {
    store: Mutex<Store>,
    /// Clip id to its file (canonical, inside the clip folder).
    files: HashMap<String, PathBuf>,
    secret: String,
    sources: Vec<String>,
    public_url: Option<String>,
}

/// An error page with its status.
struct Failure(StatusCode, String);

impl IntoResponse for Failure {
    fn into_response(self) -> Response {
        (self.0, Html(pages::error(self.0.as_u16(), &self.1, None))).into_response()
    }
}

/// A refused vote: its page links the participant back to their next trial.
struct Refused {
    failure: Failure,
    token: String,
}

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        let Failure(status, message) = self.failure;
        let next = format!("/p/{}", self.token);
        (
            status,
            Html(pages::error(status.as_u16(), &message, Some(&next))),
        )
            .into_response()
    }
}

impl From<StoreError> for Failure {
    fn from(err: StoreError) -> Failure {
        tracing::error!("study database: {err}");
        Failure(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the study's database failed; nothing was stored".into(),
        )
    }
}

impl From<VoteError> for Failure {
    fn from(err: VoteError) -> Failure {
        let status = match &err {
            VoteError::UnknownTrial(_) => StatusCode::NOT_FOUND,
            VoteError::AlreadyVoted(_) | VoteError::OutOfOrder(_) => StatusCode::CONFLICT,
            VoteError::BadAnswer(_) => StatusCode::BAD_REQUEST,
            VoteError::Db(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!("storing a vote: {err}");
        }
        Failure(status, err.to_string())
    }
}

/// Opens the study (making it on first use), prints where to reach it, and
/// serves until `shutdown` completes.
pub async fn serve(
    options: ServeOptions,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let catalog = Catalog::scan(&options.clips)?;
    let (store, files) = Store::open_for(&options.db, &catalog)?;
    let secret = store.admin_secret()?;
    let study = Arc::new(Study {
        store: Mutex::new(store),
        files,
        secret,
        sources: catalog.sources(),
        public_url: options
            .public_url
            .map(|u| u.trim_end_matches('/').to_string()),
    });
    let listener = tokio::net::TcpListener::bind(options.listen)
        .await
        .map_err(|source| ServeError::Listen {
            addr: options.listen,
            source,
        })?;
    let addr = listener.local_addr().map_err(ServeError::Serve)?;
    if !addr.ip().is_loopback() {
        eprintln!("warning: {addr} is reachable from other machines; the study has no TLS, put it behind a proxy that adds it");
    }
    // The admin address goes to the terminal only, never to the logs.
    println!(
        "study of {} clips ({} sources) in {}\nadmin page: http://{addr}/admin/{}",
        catalog.clips.len(),
        study.sources.len(),
        options.db.display(),
        study.secret
    );
    axum::serve(listener, router(study))
        .with_graceful_shutdown(shutdown)
        .await
        .map_err(ServeError::Serve)
}

fn router(study: Arc<Study>) -> Router {
    Router::new()
        .route("/", get(|| async { Html(pages::landing()) }))
        .route("/p/{token}", get(participant_page))
        .route("/p/{token}/vote", post(vote))
        .route("/p/{token}/clip/{clip}", get(clip))
        .route("/admin/{secret}", get(admin_page))
        .route("/admin/{secret}/participants", post(invite))
        .route("/admin/{secret}/export/{file}", get(export))
        .fallback(|| async { Failure(StatusCode::NOT_FOUND, "no such page".into()) })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(axum::middleware::map_response(security_headers))
        .with_state(study)
}

async fn security_headers(mut response: Response) -> Response {
    let headers = response.headers_mut();
    for (name, value) in [
        (header::CONTENT_SECURITY_POLICY, "default-src 'self'; style-src 'unsafe-inline'; form-action 'self'; frame-ancestors 'none'"),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        // A participant's or the admin's address never leaves in a Referer.
        (header::REFERRER_POLICY, "no-referrer"),
    ] {
        headers.insert(name, HeaderValue::from_static(value));
    }
    // Pages are never cached; a clip says so itself.
    headers
        .entry(header::CACHE_CONTROL)
        .or_insert(HeaderValue::from_static("no-store"));
    response
}

/// Runs `f` on the store off the async workers (SQLite blocks).
async fn with_store<T: Send + 'static, E: Send + 'static>(
    study: &Arc<Study>,
    f: impl FnOnce(&mut Store) -> Result<T, E> + Send + 'static,
) -> Result<T, Failure>
where
    Failure: From<E>,
{
    let study = Arc::clone(study);
    let outcome = tokio::task::spawn_blocking(move || {
        let mut store = study
            .store
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        f(&mut store)
    })
    .await
    .map_err(|_| {
        Failure(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the request failed".into(),
        )
    })?;
    outcome.map_err(Failure::from)
}

async fn participant_of(study: &Arc<Study>, token: String) -> Result<i64, Failure> {
    with_store(study, move |store| store.participant(&token))
        .await?
        .ok_or_else(|| {
            Failure(
                StatusCode::NOT_FOUND,
                "this participant link is not known; check it was copied whole".into(),
            )
        })
}

async fn participant_page(
    State(study): State<Arc<Study>>,
    Path(token): Path<String>,
) -> Result<Html<String>, Failure> {
    let participant = participant_of(&study, token.clone()).await?;
    let page = with_store(&study, move |store| {
        Ok::<_, StoreError>(match store.next_trial(participant)? {
            Some(next) => pages::trial(&token, &next),
            None => pages::finished(store.trial_count(participant)?),
        })
    })
    .await?;
    Ok(Html(page))
}

async fn vote(
    State(study): State<Arc<Study>>,
    Path(token): Path<String>,
    form: Result<Form<Vec<(String, String)>>, FormRejection>,
) -> Result<Redirect, Response> {
    let participant = participant_of(&study, token.clone())
        .await
        .map_err(IntoResponse::into_response)?;
    let refused = |failure| {
        Refused {
            failure,
            token: token.clone(),
        }
        .into_response()
    };
    let Form(fields) = form.map_err(|rejection| {
        refused(Failure(
            rejection.status(),
            format!("malformed vote: {}", rejection.body_text()),
        ))
    })?;
    let (trial, answer) = parse_vote(&fields)
        .map_err(|message| refused(Failure(StatusCode::BAD_REQUEST, message)))?;
    with_store(&study, move |store| store.vote(participant, trial, &answer))
        .await
        .map_err(refused)?;
    Ok(Redirect::to(&format!("/p/{token}")))
}

/// A vote's form: `trial`, then `answer=human|agent` (Turing) or one
/// `rank.<clip id>=<1..n>` per clip (ranking).
fn parse_vote(fields: &[(String, String)]) -> Result<(i64, Answer), String> {
    let value = |name: &str| {
        fields
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    };
    let trial: i64 = value("trial")
        .ok_or("malformed vote: no trial")?
        .parse()
        .map_err(|_| "malformed vote: the trial is not a number")?;
    if let Some(answer) = value("answer") {
        return match answer {
            "human" => Ok((trial, Answer::JudgedHuman(true))),
            "agent" => Ok((trial, Answer::JudgedHuman(false))),
            other => Err(format!(
                "malformed vote: answer `{}` is neither human nor agent",
                other.chars().take(40).collect::<String>()
            )),
        };
    }
    let mut ranked: Vec<(usize, String)> = Vec::new();
    for (name, rank) in fields {
        if let Some(clip) = name.strip_prefix("rank.") {
            let rank: usize = rank
                .parse()
                .map_err(|_| "every clip needs a rank (a number from 1)".to_string())?;
            ranked.push((rank, clip.to_string()));
        }
    }
    if ranked.is_empty() {
        return Err("malformed vote: neither an answer nor ranks".into());
    }
    ranked.sort();
    let expected: Vec<usize> = (1..=ranked.len()).collect();
    if ranked.iter().map(|(r, _)| *r).collect::<Vec<_>>() != expected {
        return Err(format!("give each rank from 1 to {} once", ranked.len()));
    }
    Ok((
        trial,
        Answer::Order(ranked.into_iter().map(|(_, clip)| clip).collect()),
    ))
}

async fn clip(
    State(study): State<Arc<Study>>,
    Path((token, clip)): Path<(String, String)>,
    request: Request,
) -> Result<Response, Failure> {
    let participant = participant_of(&study, token).await?;
    let id = clip.clone();
    let sees = with_store(&study, move |store| {
        store.participant_sees(participant, &id)
    })
    .await?;
    let file = match (sees, study.files.get(&clip)) {
        (true, Some(file)) => file.clone(),
        _ => return Err(Failure(StatusCode::NOT_FOUND, "no such clip".into())),
    };
    // ServeFile answers range requests, as video players make them. A
    // file's modification time would tell the order clips were rendered in
    // (a run's agents, then its humans), so it is neither sent nor used.
    let mut request = request;
    for name in [
        header::IF_MODIFIED_SINCE,
        header::IF_UNMODIFIED_SINCE,
        header::IF_RANGE,
    ] {
        request.headers_mut().remove(name);
    }
    let mut response = ServeFile::new(file).oneshot(request).await.map_err(|_| {
        Failure(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the clip could not be read".into(),
        )
    })?;
    let headers = response.headers_mut();
    headers.remove(header::LAST_MODIFIED);
    headers.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=3600"),
    );
    Ok(response.map(Body::new))
}

fn check_secret(study: &Study, given: &str) -> Result<(), Failure> {
    // Compared in time independent of where the strings differ.
    let same = given.len() == study.secret.len()
        && given
            .bytes()
            .zip(study.secret.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0;
    match same {
        true => Ok(()),
        false => Err(Failure(StatusCode::NOT_FOUND, "no such page".into())),
    }
}

async fn admin_page(
    State(study): State<Arc<Study>>,
    Path(secret): Path<String>,
    headers: HeaderMap,
) -> Result<Html<String>, Failure> {
    check_secret(&study, &secret)?;
    // The tables are computed after the store is let go: votes and clips
    // do not wait for the bootstrap.
    let (participants, votes) = with_store(&study, |store| {
        Ok::<_, StoreError>((store.progress()?, store.votes()?))
    })
    .await?;
    let results = results::compute(&votes, &study.sources);
    let base = match &study.public_url {
        Some(url) => url.clone(),
        None => {
            let host = headers
                .get(header::HOST)
                .and_then(|h| h.to_str().ok())
                .unwrap_or("localhost");
            format!("http://{host}")
        }
    };
    Ok(Html(pages::admin(
        &base,
        &study.secret,
        &participants,
        &results,
    )))
}

#[derive(serde::Deserialize)]
struct Invite {
    count: usize,
    #[serde(default)]
    label: String,
}

async fn invite(
    State(study): State<Arc<Study>>,
    Path(secret): Path<String>,
    form: Result<Form<Invite>, FormRejection>,
) -> Result<Redirect, Failure> {
    check_secret(&study, &secret)?;
    let Form(invite) = form.map_err(|rejection| {
        Failure(
            rejection.status(),
            format!("malformed request: {}", rejection.body_text()),
        )
    })?;
    if invite.count == 0 || invite.count > MAX_INVITES {
        return Err(Failure(
            StatusCode::BAD_REQUEST,
            format!("make between 1 and {MAX_INVITES} links at a time"),
        ));
    }
    let label: String = invite
        .label
        .chars()
        .filter(|c| !c.is_control())
        .take(80)
        .collect();
    with_store(&study, move |store| {
        store.add_participants(invite.count, &label)
    })
    .await?;
    Ok(Redirect::to(&format!("/admin/{}", study.secret)))
}

async fn export(
    State(study): State<Arc<Study>>,
    Path((secret, file)): Path<(String, String)>,
) -> Result<Response, Failure> {
    check_secret(&study, &secret)?;
    let votes = with_store(&study, |store| store.votes()).await?;
    let files = results::export_files(&results::compute(&votes, &study.sources), &votes);
    let (name, contents) = files
        .into_iter()
        .find(|(name, _)| *name == file)
        .ok_or_else(|| Failure(StatusCode::NOT_FOUND, "no such export".into()))?;
    let kind = match name.rsplit('.').next() {
        Some("csv") => "text/csv; charset=utf-8",
        Some("svg") => "image/svg+xml",
        _ => "application/json",
    };
    Ok(([(header::CONTENT_TYPE, kind)], contents).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn votes_parse_from_their_forms() {
        assert_eq!(
            parse_vote(&fields(&[("trial", "3"), ("answer", "human")])).unwrap(),
            (3, Answer::JudgedHuman(true))
        );
        assert_eq!(
            parse_vote(&fields(&[("trial", "4"), ("rank.b", "2"), ("rank.a", "1")])).unwrap(),
            (4, Answer::Order(vec!["a".into(), "b".into()]))
        );
        for bad in [
            fields(&[("answer", "human")]),
            fields(&[("trial", "x"), ("answer", "human")]),
            fields(&[("trial", "1"), ("answer", "robot")]),
            fields(&[("trial", "1")]),
            fields(&[("trial", "1"), ("rank.a", "1"), ("rank.b", "1")]),
            fields(&[("trial", "1"), ("rank.a", "1"), ("rank.b", "3")]),
            fields(&[("trial", "1"), ("rank.a", "")]),
        ] {
            assert!(parse_vote(&bad).is_err(), "{bad:?}");
        }
    }
}
