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
    /// The sha256 of the demo file a `Demo` start indexes into (clips of one
    /// start share it).
    pub demo_file: Option<String>,
    /// The MP4 file, canonical, inside the clip folder.
    pub file: PathBuf,
}

/// What must be equal across the clips of one task, so that no clip stands
/// out by how it was rendered rather than by how the hand moves.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Look {
    camera: String,
    width: usize,
    height: usize,
    fps: u32,
    frames: usize,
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
    #[error("{path}: its demos are {who}, not human; a study asks whether clips look human, so its demos must be people's")]
    NotHuman { path: PathBuf, who: String },
    #[error("{first} and {second} render {task} differently ({detail}); render every run of a study with the same --size, --fps and --camera, and --blind")]
    Mismatch {
        first: PathBuf,
        second: PathBuf,
        task: String,
        detail: String,
    },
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
        let mut looks: Vec<(String, Look, PathBuf)> = Vec::new();
        for path in &manifests {
            let (task, look, found) = read_manifest(&root, path)?;
            match looks.iter().find(|(t, _, _)| *t == task) {
                Some((_, first, first_path)) if *first != look => {
                    return Err(CatalogError::Mismatch {
                        first: first_path.clone(),
                        second: path.clone(),
                        task,
                        detail: format!("{first:?} against {look:?}"),
                    })
                }
                Some(_) => {}
                None => looks.push((task, look, path.clone())),
            }
            for clip in found {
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

/// A manifest's task, its look and its agent and human clips.
fn read_manifest(root: &Path, path: &Path) -> Result<(String, Look, Vec<StudyClip>), CatalogError> {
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
    let mut frames = None;
    for record in &manifest.clips {
        let human = match record.kind {
            ClipKind::Agent => false,
            ClipKind::Human => true,
            ClipKind::SideBySide => continue,
        };
        // Blind renders hold every clip to one length; a manifest whose
        // clips differ was not made for a study.
        match frames {
            Some(n) if n != record.frames => {
                return Err(CatalogError::Mismatch {
                    first: path.to_path_buf(),
                    second: path.to_path_buf(),
                    task: manifest.task.clone(),
                    detail: format!("clips of {n} and {} frames", record.frames),
                })
            }
            _ => frames = Some(record.frames),
        }
        let name = record.mp4().ok_or_else(|| CatalogError::NoMp4 {
            manifest: path.to_path_buf(),
            caption: record.caption.clone(),
        })?;
        let file = inside(root, path, &folder.join(name))?;
        let demo_file = match record.start {
            ClipStart::Demo(_) => manifest.demo_file_sha256.clone(),
            ClipStart::Seed(_) => None,
        };
        let file_tag = demo_file.as_deref().map_or("", |d| &d[..d.len().min(12)]);
        let (source, key) = match human {
            true => {
                let who = record.who.clone().unwrap_or_else(|| "human".into());
                if who != "human" {
                    return Err(CatalogError::NotHuman {
                        path: path.to_path_buf(),
                        who,
                    });
                }
                let key = format!("{}|{who}|{file_tag}|{}", manifest.task, record.start);
                (who, key)
            }
            false => {
                // The run folder and policy tell two renders of one agent
                // and seed apart.
                let key = format!(
                    "{}|{}|{}|{}|{file_tag}|{}",
                    manifest.task,
                    manifest.agent,
                    manifest.run.display(),
                    manifest.policy,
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
            demo_file,
            file,
        });
    }
    let look = Look {
        camera: manifest.camera.clone(),
        width: manifest.width,
        height: manifest.height,
        fps: manifest.fps,
        frames: frames.unwrap_or(0),
    };
    Ok((manifest.task.clone(), look, clips))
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
