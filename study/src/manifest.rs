//! `render.json`: what `himaq render` wrote into a clip folder, and what a
//! study reads back from it. One type for both sides, so the writer and the
//! reader cannot drift apart.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The manifest's file name inside a clip folder.
pub const MANIFEST_FILE: &str = "render.json";

/// One `himaq render` of one run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RenderManifest {
    /// The run folder the policy came from (canonical).
    pub run: PathBuf,
    pub task: String,
    /// The demo file's sha256 when demos were rendered or started from: a
    /// clip's `{"demo": i}` start means demo i of this file.
    pub demo_file_sha256: Option<String>,
    /// The agent as `himaq report` names it, with the run's seed
    /// ("HiMAQ+RLPD seed 1").
    pub agent: String,
    /// The agent alone ("HiMAQ+RLPD"): a study pools an agent's runs by it.
    pub agent_name: String,
    pub run_seed: u64,
    /// `best`, `latest` or `offline`.
    pub policy: String,
    pub camera: String,
    pub width: usize,
    pub height: usize,
    pub fps: u32,
    /// The frames carry no caption (clips made for a human-judgment study).
    pub blind: bool,
    pub rendered_frames: usize,
    pub render_frames_per_s: f64,
    pub clips: Vec<ClipRecord>,
}

/// What a clip shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClipKind {
    /// One of the run's episodes.
    Agent,
    /// A test-split demo, re-simulated.
    Human,
    /// An agent episode left of a demo.
    SideBySide,
}

/// Where a clip's episode starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClipStart {
    /// An evaluation reset seed.
    Seed(u64),
    /// The initial state of the demo with this index in the demo file.
    Demo(usize),
}

impl std::fmt::Display for ClipStart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClipStart::Seed(seed) => write!(f, "seed {seed}"),
            ClipStart::Demo(demo) => write!(f, "demo {demo}"),
        }
    }
}

/// One written clip.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClipRecord {
    pub kind: ClipKind,
    /// The files (MP4 first, then GIF), relative to the clip folder.
    pub files: Vec<String>,
    /// What the clip shows; drawn on its frames unless the render was blind.
    pub caption: String,
    /// Where the episode starts (a side-by-side clip: its agent's start).
    pub start: ClipStart,
    /// Who made a demo ("human", or "expert (DAPG policy)" for recorded
    /// demos); none for an agent's clip.
    pub who: Option<String>,
    /// The episode's reset seed (agent clips from evaluation seeds).
    pub seed: Option<u64>,
    /// The demo shown (human and side-by-side clips).
    pub demo: Option<usize>,
    pub success_final: Option<bool>,
    pub success_d4rl: Option<bool>,
    pub frames: usize,
}

impl ClipRecord {
    /// The clip's MP4 file, if it has one.
    pub fn mp4(&self) -> Option<&str> {
        self.files
            .iter()
            .map(String::as_str)
            .find(|f| f.ends_with(".mp4"))
    }
}
