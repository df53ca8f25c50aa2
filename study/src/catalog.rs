//! The clips a study shows: every agent and human clip under the `--clips`
//! folder, found through the `render.json` manifests `himaq render --blind`
//! wrote. Only files a manifest names, inside the folder, are ever served.

use std::path::{Path, PathBuf};

use crate::manifest::{ClipKind, ClipStart, RenderManifest, MANIFEST_FILE};

/// How deep below the clip folder manifests are looked for (a folder per run,
/// perhaps grouped by task or agent).
const MAX_DEPTH: usize = 4;

/// One clip a trial can show.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StudyClip {
    /// Who it shows and from where, stable across restarts: what a study's
    /// database knows a clip by.
    pub key: String,
    /// The agent ("HiMAQ+RLPD", as `himaq report` names it), or who made the
    /// demo ("human").
    pub source: String,
    pub human: bool,
    pub task: String,
    pub start: ClipStart,
    /// The MP4 file, canonical, inside the clip folder.
    pub file: PathBuf,
}

/// The clips under one folder, sorted by key.
#[derive(Debug, Clone)]
pub struct Catalog {
    pub root: PathBuf,
    pub clips: Vec<StudyClip>,
}

#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    #[error("clip folder {path}: {source}")]
    Folder {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a render.json this version reads ({source}); render the clips again with `himaq render RUN --blind`")]
    Manifest {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: its clips carry captions that give the answer away; render them with `himaq render RUN --blind`")]
    Captioned { path: PathBuf },
    #[error("{manifest}: clip `{caption}` has no MP4 file")]
    NoMp4 { manifest: PathBuf, caption: String },
    #[error("{manifest} names {file}, which cannot be read: {source}")]
    MissingFile {
        manifest: PathBuf,
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file} lies outside the clip folder {root}; only clips inside it are served")]
    OutsideRoot { file: PathBuf, root: PathBuf },
    #[error("no render.json under {root}: render clips first (`himaq render RUN --blind --from-demos`, one run with --human)")]
    Empty { root: PathBuf },
    #[error("the clips under {root} hold no {missing} clip; a Turing trial asks \"human or agent?\" and needs both (render one run with --human)")]
    OneSided {
        root: PathBuf,
        missing: &'static str,
    },
}

impl Catalog {
    /// Every agent and human clip of every `render.json` under `root`. Two
    /// renders of one demo (each run rendered `--human`) are one clip, the
    /// first found; side-by-side clips are for people to look at, not for
    /// trials, and are left out.
    pub fn scan(root: &Path) -> Result<Catalog, CatalogError> {
        let folder_error = |source| CatalogError::Folder {
            path: root.to_path_buf(),
            source,
        };
        let root = root.canonicalize().map_err(folder_error)?;
        let mut manifests = Vec::new();
        find_manifests(&root, 0, &mut manifests)?;
        manifests.sort();
        if manifests.is_empty() {
            return Err(CatalogError::Empty { root });
        }
        let mut clips: Vec<StudyClip> = Vec::new();
        for path in &manifests {
            for clip in read_manifest(&root, path)? {
                if !clips.iter().any(|c| c.key == clip.key) {
                    clips.push(clip);
                }
            }
        }
        for (human, missing) in [(true, "human"), (false, "agent")] {
            if !clips.iter().any(|c| c.human == human) {
                return Err(CatalogError::OneSided { root, missing });
            }
        }
        clips.sort_by(|a, b| a.key.cmp(&b.key));
        Ok(Catalog { root, clips })
    }

    /// The sources in a stable order: agents by name, then the demos' makers.
    pub fn sources(&self) -> Vec<String> {
        let mut sources: Vec<(bool, String)> = self
            .clips
            .iter()
            .map(|c| (c.human, c.source.clone()))
            .collect();
        sources.sort();
        sources.dedup();
        sources.into_iter().map(|(_, s)| s).collect()
    }
}

fn find_manifests(
    folder: &Path,
    depth: usize,
    found: &mut Vec<PathBuf>,
) -> Result<(), CatalogError> {
    let read_error = |source| CatalogError::Read {
        path: folder.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(folder).map_err(read_error)? {
        let entry = entry.map_err(read_error)?;
        let path = entry.path();
        // Links are not followed: what is served must lie in the folder.
        let kind = entry.file_type().map_err(read_error)?;
        if kind.is_file() && entry.file_name() == MANIFEST_FILE {
            found.push(path);
        } else if kind.is_dir() && depth < MAX_DEPTH {
            find_manifests(&path, depth + 1, found)?;
        }
    }
    Ok(())
}

fn read_manifest(root: &Path, path: &Path) -> Result<Vec<StudyClip>, CatalogError> {
    let text = std::fs::read_to_string(path).map_err(|source| CatalogError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let manifest: RenderManifest =
        serde_json::from_str(&text).map_err(|source| CatalogError::Manifest {
            path: path.to_path_buf(),
            source,
        })?;
    if !manifest.blind {
        return Err(CatalogError::Captioned {
            path: path.to_path_buf(),
        });
    }
    let folder = path.parent().expect("a manifest lies in a folder");
    let mut clips = Vec::new();
    for record in &manifest.clips {
        let human = match record.kind {
            ClipKind::Agent => false,
            ClipKind::Human => true,
            ClipKind::SideBySide => continue,
        };
        let name = record.mp4().ok_or_else(|| CatalogError::NoMp4 {
            manifest: path.to_path_buf(),
            caption: record.caption.clone(),
        })?;
        let file = inside(root, path, &folder.join(name))?;
        let (source, key) = match human {
            true => {
                let who = record.who.clone().unwrap_or_else(|| "human".into());
                let key = format!("{}|{who}|{}", manifest.task, record.start);
                (who, key)
            }
            false => {
                // The run folder tells two runs of one agent and seed apart.
                let key = format!(
                    "{}|{}|{}|{}",
                    manifest.task,
                    manifest.agent,
                    manifest.run.display(),
                    record.start
                );
                (manifest.agent_name.clone(), key)
            }
        };
        clips.push(StudyClip {
            key,
            source,
            human,
            task: manifest.task.clone(),
            start: record.start,
            file,
        });
    }
    Ok(clips)
}

/// `file`, canonical, if it is a readable file inside `root`.
fn inside(root: &Path, manifest: &Path, file: &Path) -> Result<PathBuf, CatalogError> {
    let canonical = file
        .canonicalize()
        .and_then(|p| std::fs::File::open(&p).map(|_| p))
        .map_err(|source| CatalogError::MissingFile {
            manifest: manifest.to_path_buf(),
            file: file.to_path_buf(),
            source,
        })?;
    if !canonical.starts_with(root) || !canonical.is_file() {
        return Err(CatalogError::OutsideRoot {
            file: file.to_path_buf(),
            root: root.to_path_buf(),
        });
    }
    Ok(canonical)
}
