//! A human-judgment study of rendered clips, as the HiMAQ and MAQ papers ran
//! one: **Turing trials** (one clip: "human or agent?") and **ranking trials**
//! (the clips from one start state, a human's among them, ordered by how
//! human-like they look), served to participants over HTTP, with every vote
//! in SQLite and the results (shares judged human with Wilson intervals, mean
//! ranks with bootstrap intervals, pairwise win rates) on an admin page and in
//! CSV and SVG.
//!
//! - [`catalog`]: the clips `himaq render --blind` wrote, found through their
//!   [`manifest`]s;
//! - [`design`]: the trials and each participant's order;
//! - [`store`]: the database;
//! - [`results`]: the tables;
//! - [`server`]: the web app.

pub mod catalog;
pub mod design;
pub mod manifest;
mod pages;
pub mod results;
pub mod server;
pub mod store;

use std::path::Path;

pub use catalog::{Catalog, CatalogError};
pub use server::{serve, ServeError, ServeOptions};
pub use store::{Store, StoreError};

/// `himaq study export`: the results of the study in `db` written into `out`
/// (the admin page's tables as CSV, SVG and JSON, and every vote), without a
/// server. Returns the files written.
pub fn export(db: &Path, out: &Path) -> Result<Vec<String>, ExportError> {
    let store = Store::open_existing(db)?;
    let votes = store.votes()?;
    let sources = store.sources()?;
    let results = results::compute(&votes, &sources);
    results::write_export(out, &results, &votes).map_err(|source| ExportError::Write {
        out: out.to_path_buf(),
        source,
    })
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("writing {out}: {source}")]
    Write {
        out: std::path::PathBuf,
        source: std::io::Error,
    },
}
