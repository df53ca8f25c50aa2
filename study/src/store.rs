//! The study's database (SQLite, WAL mode): the clips and trials fixed when
//! the study was made, the participants with their drawn orders, and the
//! votes, each stored in its own transaction so that a crash or a concurrent
//! voter never loses or half-writes one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rand::seq::SliceRandom;
use rand::RngCore;
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, TransactionBehavior};

use crate::catalog::Catalog;
use crate::design::{self, TrialKind};

/// How long a request waits for another writer's lock before failing.
const BUSY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Bumped when the tables change; a database of another version is refused.
const SCHEMA_VERSION: &str = "1";

const SCHEMA: &str = "
CREATE TABLE study (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE clips (
    id TEXT PRIMARY KEY,
    key TEXT NOT NULL UNIQUE,
    source TEXT NOT NULL,
    human INTEGER NOT NULL,
    task TEXT NOT NULL,
    start TEXT NOT NULL
);
CREATE TABLE trials (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN ('turing', 'ranking')),
    clips TEXT NOT NULL
);
CREATE TABLE participants (
    id INTEGER PRIMARY KEY,
    token TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL,
    created TEXT NOT NULL
);
CREATE TABLE assignments (
    participant INTEGER NOT NULL REFERENCES participants(id),
    position INTEGER NOT NULL,
    trial INTEGER NOT NULL REFERENCES trials(id),
    layout TEXT NOT NULL,
    PRIMARY KEY (participant, position),
    UNIQUE (participant, trial)
);
CREATE TABLE votes (
    participant INTEGER NOT NULL,
    trial INTEGER NOT NULL,
    answer TEXT NOT NULL,
    created TEXT NOT NULL,
    PRIMARY KEY (participant, trial),
    FOREIGN KEY (participant, trial) REFERENCES assignments(participant, trial)
);
";

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("study database {path}: {source}")]
    Open {
        path: PathBuf,
        source: rusqlite::Error,
    },
    #[error("{path} is not a study database of this version ({detail})")]
    NotAStudy { path: PathBuf, detail: String },
    #[error("{path} was made for other clips ({detail}); serve it with the clips it was made for, or start a new study with another --db")]
    OtherClips { path: PathBuf, detail: String },
    #[error("study database: {0}")]
    Db(#[from] rusqlite::Error),
}

/// Why a vote was not stored.
#[derive(Debug, thiserror::Error)]
pub enum VoteError {
    #[error("trial {0} is not one of this participant's trials")]
    UnknownTrial(i64),
    #[error("trial {0} was already answered; a trial takes one vote")]
    AlreadyVoted(i64),
    #[error("trial {0} is not the next one; trials are answered in the order shown")]
    OutOfOrder(i64),
    #[error("{0}")]
    BadAnswer(String),
    #[error("study database: {0}")]
    Db(#[from] rusqlite::Error),
}

/// A participant's answer to one trial.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    /// Turing: was the clip a human's?
    JudgedHuman(bool),
    /// Ranking: the trial's clip ids, most human-like first.
    Order(Vec<String>),
}

impl Answer {
    fn encode(&self) -> String {
        match self {
            Answer::JudgedHuman(true) => "human".into(),
            Answer::JudgedHuman(false) => "agent".into(),
            Answer::Order(ids) => ids.join(","),
        }
    }
}

/// A participant's next trial, as a page shows it.
#[derive(Debug, Clone)]
pub struct NextTrial {
    pub trial: i64,
    pub kind: TrialKind,
    /// Clip ids in the order laid out.
    pub layout: Vec<String>,
    /// Trials answered so far, and in all.
    pub answered: usize,
    pub total: usize,
}

/// One participant's progress, for the admin page.
#[derive(Debug, Clone)]
pub struct ParticipantProgress {
    pub id: i64,
    pub token: String,
    pub label: String,
    pub answered: usize,
    pub total: usize,
}

/// A Turing vote: whose clip it was and what the participant judged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TuringJudgment {
    pub source: String,
    /// The clip is a human's.
    pub human: bool,
    /// The participant answered "human".
    pub judged_human: bool,
}

/// A stored vote with its clips' sources, as the results read it.
#[derive(Debug, Clone)]
pub struct StoredVote {
    pub participant: i64,
    pub trial: i64,
    pub kind: TrialKind,
    /// The sources of the trial's clips in the order they were laid out.
    pub shown: Vec<String>,
    pub turing: Option<TuringJudgment>,
    /// Ranking: the sources, most human-like first.
    pub ranking: Option<Vec<String>>,
    pub created: String,
}

pub struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Opens the study at `path` made for `catalog`, or makes it: clips get
    /// random ids (so a clip's address says nothing of its source), trials
    /// are fixed, and the admin secret drawn. Returns each clip id's file.
    pub fn open_for(
        path: &Path,
        catalog: &Catalog,
    ) -> Result<(Store, HashMap<String, PathBuf>), StoreError> {
        let mut store = Store::connect(path)?;
        match store.is_empty()? {
            true => store.create(catalog)?,
            false => store.check_version()?,
        }
        let files = store.clip_files(catalog)?;
        Ok((store, files))
    }

    /// Opens an existing study (for `himaq study export`).
    pub fn open_existing(path: &Path) -> Result<Store, StoreError> {
        if !path.is_file() {
            return Err(StoreError::NotAStudy {
                path: path.to_path_buf(),
                detail: "no such file".into(),
            });
        }
        // Read-only and as found: exporting changes nothing, not even the
        // journal mode of a file that turns out not to be a study.
        let open = |source| StoreError::Open {
            path: path.to_path_buf(),
            source,
        };
        let conn =
            Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(open)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(open)?;
        let store = Store {
            conn,
            path: path.to_path_buf(),
        };
        store.check_version()?;
        Ok(store)
    }

    /// Whether the database holds no table at all (a new or empty file).
    fn is_empty(&self) -> Result<bool, StoreError> {
        let tables: i64 = self
            .conn
            .query_row(
                "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table'",
                [],
                |row| row.get(0),
            )
            .map_err(|e| StoreError::NotAStudy {
                path: self.path.clone(),
                detail: e.to_string(),
            })?;
        Ok(tables == 0)
    }

    fn connect(path: &Path) -> Result<Store, StoreError> {
        let open = |source| StoreError::Open {
            path: path.to_path_buf(),
            source,
        };
        let conn = Connection::open(path).map_err(open)?;
        // Waits for another process's lock before anything else touches the file.
        conn.busy_timeout(BUSY_TIMEOUT).map_err(open)?;
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |row| row.get(0))
            .map_err(open)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::NotAStudy {
                path: path.to_path_buf(),
                detail: format!(
                    "SQLite kept journal mode `{mode}` instead of WAL (a network file system?)"
                ),
            });
        }
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(open)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(open)?;
        Ok(Store {
            conn,
            path: path.to_path_buf(),
        })
    }

    fn create(&mut self, catalog: &Catalog) -> Result<(), StoreError> {
        let tx = self.conn.transaction()?;
        tx.execute_batch(SCHEMA)?;
        let mut ids = Vec::new();
        for clip in &catalog.clips {
            let id = random_hex(8);
            tx.execute(
                "INSERT INTO clips (id, key, source, human, task, start) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![id, clip.key, clip.source, clip.human, clip.task, clip.start.to_string()],
            )?;
            ids.push(id);
        }
        // Trials get their ids in a random order: an id says nothing of what
        // the trial shows.
        let mut trials = design::trials(catalog);
        trials.shuffle(&mut rand::thread_rng());
        for trial in trials {
            let clips: Vec<&str> = trial.clips.iter().map(|&i| ids[i].as_str()).collect();
            tx.execute(
                "INSERT INTO trials (kind, clips) VALUES (?1, ?2)",
                params![trial.kind.name(), clips.join(",")],
            )?;
        }
        for (name, value) in [
            ("schema_version", SCHEMA_VERSION.to_string()),
            ("admin_secret", random_hex(24)),
            ("created", now()),
        ] {
            tx.execute(
                "INSERT INTO study (name, value) VALUES (?1, ?2)",
                params![name, value],
            )?;
        }
        tx.commit()?;
        Ok(())
    }

    fn check_version(&self) -> Result<(), StoreError> {
        let version: Option<String> = self
            .conn
            .query_row(
                "SELECT value FROM study WHERE name = 'schema_version'",
                [],
                |row| row.get(0),
            )
            .optional()
            .map_err(|e| StoreError::NotAStudy {
                path: self.path.clone(),
                detail: e.to_string(),
            })?;
        match version.as_deref() {
            Some(SCHEMA_VERSION) => Ok(()),
            other => Err(StoreError::NotAStudy {
                path: self.path.clone(),
                detail: format!("schema version {other:?}, this build reads {SCHEMA_VERSION}"),
            }),
        }
    }

    /// Each stored clip's file in `catalog`; the catalog must hold exactly
    /// the study's clips.
    fn clip_files(&self, catalog: &Catalog) -> Result<HashMap<String, PathBuf>, StoreError> {
        let mut stmt = self.conn.prepare("SELECT id, key FROM clips")?;
        let stored: Vec<(String, String)> = stmt
            .query_map([], |row| Ok((row.get(0)?, row.get(1)?)))?
            .collect::<Result<_, _>>()?;
        let mut files = HashMap::new();
        for (id, key) in &stored {
            let clip = catalog
                .clips
                .iter()
                .find(|c| &c.key == key)
                .ok_or_else(|| StoreError::OtherClips {
                    path: self.path.clone(),
                    detail: format!("its clip `{key}` is not in {}", catalog.root.display()),
                })?;
            files.insert(id.clone(), clip.file.clone());
        }
        if let Some(extra) = catalog
            .clips
            .iter()
            .find(|c| !stored.iter().any(|(_, key)| key == &c.key))
        {
            return Err(StoreError::OtherClips {
                path: self.path.clone(),
                detail: format!(
                    "{} holds `{}`, which the study lacks",
                    catalog.root.display(),
                    extra.key
                ),
            });
        }
        Ok(files)
    }

    pub fn admin_secret(&self) -> Result<String, StoreError> {
        Ok(self.conn.query_row(
            "SELECT value FROM study WHERE name = 'admin_secret'",
            [],
            |row| row.get(0),
        )?)
    }

    /// Makes `count` participants, each with a random token and an order of
    /// every trial drawn for them; returns the tokens.
    pub fn add_participants(
        &mut self,
        count: usize,
        label: &str,
    ) -> Result<Vec<String>, StoreError> {
        let trials = self.trials()?;
        // The design shuffles positions 0..n of each trial's clips.
        let specs: Vec<design::TrialSpec> = trials
            .iter()
            .map(|(_, kind, clips)| design::TrialSpec {
                kind: *kind,
                clips: (0..clips.len()).collect(),
            })
            .collect();
        let mut rng = rand::thread_rng();
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let mut tokens = Vec::with_capacity(count);
        for _ in 0..count {
            let token = random_hex(16);
            tx.execute(
                "INSERT INTO participants (token, label, created) VALUES (?1, ?2, ?3)",
                params![token, label, now()],
            )?;
            let participant = tx.last_insert_rowid();
            let order = design::participant_order(&specs, &mut rng);
            for (position, (t, layout)) in order.into_iter().enumerate() {
                let (trial, _, clips) = &trials[t];
                let laid_out: Vec<&str> = layout.iter().map(|&i| clips[i].as_str()).collect();
                tx.execute(
                    "INSERT INTO assignments (participant, position, trial, layout) VALUES (?1, ?2, ?3, ?4)",
                    params![participant, position as i64, trial, laid_out.join(",")],
                )?;
            }
            tokens.push(token);
        }
        tx.commit()?;
        Ok(tokens)
    }

    /// Every trial: its id, kind and clip ids.
    fn trials(&self) -> Result<Vec<(i64, TrialKind, Vec<String>)>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT id, kind, clips FROM trials ORDER BY id")?;
        let rows = stmt.query_map([], |row| {
            Ok((
                row.get::<_, i64>(0)?,
                row.get::<_, String>(1)?,
                row.get::<_, String>(2)?,
            ))
        })?;
        let mut trials = Vec::new();
        for row in rows {
            let (id, kind, clips) = row?;
            let kind = TrialKind::parse(&kind).expect("the schema checks trial kinds");
            trials.push((id, kind, clips.split(',').map(str::to_string).collect()));
        }
        Ok(trials)
    }

    /// The participant a token belongs to.
    pub fn participant(&self, token: &str) -> Result<Option<i64>, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM participants WHERE token = ?1",
                [token],
                |row| row.get(0),
            )
            .optional()?)
    }

    /// How many trials the participant was given.
    pub fn trial_count(&self, participant: i64) -> Result<usize, StoreError> {
        let total: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM assignments WHERE participant = ?1",
            [participant],
            |row| row.get(0),
        )?;
        Ok(total as usize)
    }

    /// The first trial in the participant's order without a vote, or none when
    /// all are answered.
    pub fn next_trial(&self, participant: i64) -> Result<Option<NextTrial>, StoreError> {
        let total = self.trial_count(participant)?;
        let answered: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM votes WHERE participant = ?1",
            [participant],
            |row| row.get(0),
        )?;
        let next = self
            .conn
            .query_row(
                "SELECT a.trial, t.kind, a.layout FROM assignments a JOIN trials t ON t.id = a.trial
                 WHERE a.participant = ?1
                   AND NOT EXISTS (SELECT 1 FROM votes v WHERE v.participant = a.participant AND v.trial = a.trial)
                 ORDER BY a.position LIMIT 1",
                [participant],
                |row| Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?, row.get::<_, String>(2)?)),
            )
            .optional()?;
        Ok(next.map(|(trial, kind, layout)| NextTrial {
            trial,
            kind: TrialKind::parse(&kind).expect("the schema checks trial kinds"),
            layout: layout.split(',').map(str::to_string).collect(),
            answered: answered as usize,
            total,
        }))
    }

    /// Whether `clip` is shown in one of the participant's trials.
    pub fn participant_sees(&self, participant: i64, clip: &str) -> Result<bool, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT layout FROM assignments WHERE participant = ?1")?;
        let layouts = stmt.query_map([participant], |row| row.get::<_, String>(0))?;
        for layout in layouts {
            if layout?.split(',').any(|id| id == clip) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Stores one vote in its own transaction (begun immediately, so two
    /// voters never interleave): the trial must be the participant's and
    /// unanswered, and the answer fit the trial.
    pub fn vote(&mut self, participant: i64, trial: i64, answer: &Answer) -> Result<(), VoteError> {
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let assigned = tx
            .query_row(
                "SELECT t.kind, a.layout FROM assignments a JOIN trials t ON t.id = a.trial
                 WHERE a.participant = ?1 AND a.trial = ?2",
                params![participant, trial],
                |row| Ok((row.get::<_, String>(0)?, row.get::<_, String>(1)?)),
            )
            .optional()?;
        let (kind, layout) = assigned.ok_or(VoteError::UnknownTrial(trial))?;
        let voted: bool = tx.query_row(
            "SELECT EXISTS (SELECT 1 FROM votes WHERE participant = ?1 AND trial = ?2)",
            params![participant, trial],
            |row| row.get(0),
        )?;
        if voted {
            return Err(VoteError::AlreadyVoted(trial));
        }
        let next: Option<i64> = tx
            .query_row(
                "SELECT a.trial FROM assignments a WHERE a.participant = ?1
                   AND NOT EXISTS (SELECT 1 FROM votes v WHERE v.participant = a.participant AND v.trial = a.trial)
                 ORDER BY a.position LIMIT 1",
                [participant],
                |row| row.get(0),
            )
            .optional()?;
        if next != Some(trial) {
            return Err(VoteError::OutOfOrder(trial));
        }
        check_answer(
            TrialKind::parse(&kind).expect("checked kinds"),
            &layout,
            answer,
        )?;
        tx.execute(
            "INSERT INTO votes (participant, trial, answer, created) VALUES (?1, ?2, ?3, ?4)",
            params![participant, trial, answer.encode(), now()],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// The clips' sources in the catalog's order: agents by name, then the
    /// demos' makers.
    pub fn sources(&self) -> Result<Vec<String>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT DISTINCT human, source FROM clips ORDER BY human, source")?;
        let rows = stmt.query_map([], |row| row.get::<_, String>(1))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    pub fn progress(&self) -> Result<Vec<ParticipantProgress>, StoreError> {
        let mut stmt = self.conn.prepare(
            "SELECT p.id, p.token, p.label,
                    (SELECT COUNT(*) FROM votes v WHERE v.participant = p.id),
                    (SELECT COUNT(*) FROM assignments a WHERE a.participant = p.id)
             FROM participants p ORDER BY p.id",
        )?;
        let rows = stmt.query_map([], |row| {
            Ok(ParticipantProgress {
                id: row.get(0)?,
                token: row.get(1)?,
                label: row.get(2)?,
                answered: row.get::<_, i64>(3)? as usize,
                total: row.get::<_, i64>(4)? as usize,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Every vote with its clips' sources, in the order stored.
    pub fn votes(&self) -> Result<Vec<StoredVote>, StoreError> {
        let mut stmt = self.conn.prepare("SELECT id, source, human FROM clips")?;
        let clips: HashMap<String, (String, bool)> = stmt
            .query_map([], |row| Ok((row.get(0)?, (row.get(1)?, row.get(2)?))))?
            .collect::<Result<_, _>>()?;
        let mut stmt = self.conn.prepare(
            "SELECT v.participant, v.trial, t.kind, a.layout, v.answer, v.created
             FROM votes v JOIN trials t ON t.id = v.trial
             JOIN assignments a ON a.participant = v.participant AND a.trial = v.trial
             ORDER BY v.rowid",
        )?;
        let rows = stmt.query_map([], |row| {
            Ok((
                row.get::<_, i64>(0)?,
                row.get::<_, i64>(1)?,
                row.get::<_, String>(2)?,
                row.get::<_, String>(3)?,
                row.get::<_, String>(4)?,
                row.get::<_, String>(5)?,
            ))
        })?;
        let source = |id: &str| {
            clips
                .get(id)
                .cloned()
                .unwrap_or_else(|| (format!("unknown clip {id}"), false))
        };
        let mut votes = Vec::new();
        for row in rows {
            let (participant, trial, kind, layout, answer, created) = row?;
            let kind = TrialKind::parse(&kind).expect("checked kinds");
            let shown: Vec<String> = layout.split(',').map(|id| source(id).0).collect();
            let (turing, ranking) = match kind {
                TrialKind::Turing => {
                    let (source, human) = source(&layout);
                    let judged_human = answer == "human";
                    (
                        Some(TuringJudgment {
                            source,
                            human,
                            judged_human,
                        }),
                        None,
                    )
                }
                TrialKind::Ranking => (
                    None,
                    Some(answer.split(',').map(|id| source(id).0).collect()),
                ),
            };
            votes.push(StoredVote {
                participant,
                trial,
                kind,
                shown,
                turing,
                ranking,
                created,
            });
        }
        Ok(votes)
    }
}

fn check_answer(kind: TrialKind, layout: &str, answer: &Answer) -> Result<(), VoteError> {
    match (kind, answer) {
        (TrialKind::Turing, Answer::JudgedHuman(_)) => Ok(()),
        (TrialKind::Ranking, Answer::Order(order)) => {
            let mut given: Vec<&str> = order.iter().map(String::as_str).collect();
            let mut shown: Vec<&str> = layout.split(',').collect();
            given.sort_unstable();
            shown.sort_unstable();
            match given == shown {
                true => Ok(()),
                false => Err(VoteError::BadAnswer(format!(
                    "a ranking orders each of the trial's {} clips exactly once",
                    shown.len()
                ))),
            }
        }
        (TrialKind::Turing, Answer::Order(_)) => Err(VoteError::BadAnswer(
            "this trial asks \"human or agent?\", not for an order".into(),
        )),
        (TrialKind::Ranking, Answer::JudgedHuman(_)) => Err(VoteError::BadAnswer(
            "this trial asks for an order of its clips, not \"human or agent?\"".into(),
        )),
    }
}

/// `bytes` random bytes from the operating system's generator, as hex.
fn random_hex(bytes: usize) -> String {
    let mut buf = vec![0u8; bytes];
    rand::rngs::OsRng.fill_bytes(&mut buf);
    buf.iter().map(|b| format!("{b:02x}")).collect()
}

/// Seconds since the Unix epoch, UTC, as text (SQLite compares it as stored).
fn now() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    format!("{}.{:03}", t.as_secs(), t.subsec_millis())
}
