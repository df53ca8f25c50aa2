//! Frames to video files with Debian's `ffmpeg`: MP4 (H.264, yuv420p, fast
//! start, so browsers and players open it) and GIF (a palette made for the
//! clip). Frames are piped in as raw RGB.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::Context;
use himaq_actor::mujoco::render::Frame;

/// The container a clip is written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Mp4,
    Gif,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Mp4 => "mp4",
            Format::Gif => "gif",
        }
    }

    fn arguments(self) -> &'static [&'static str] {
        match self {
            Format::Mp4 => &[
                "-c:v",
                "libx264",
                "-pix_fmt",
                "yuv420p",
                "-crf",
                "20",
                "-movflags",
                "+faststart",
            ],
            Format::Gif => &[
                "-vf",
                "split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse",
                "-loop",
                "0",
            ],
        }
    }
}

/// Writes `frames` (one size) at `fps` frames per second to `path`.
pub fn write(frames: &[Frame], fps: u32, format: Format, path: &Path) -> anyhow::Result<()> {
    let first = frames
        .first()
        .with_context(|| format!("no frames to write to {}", path.display()))?;
    let size = format!("{}x{}", first.width, first.height);
    let mut child = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-s", &size])
        .args(["-r", &fps.to_string(), "-i", "-"])
        .args(format.arguments())
        .arg(path)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot run ffmpeg; install Debian's ffmpeg (scripts/setup.sh does)")?;
    let mut stdin = child.stdin.take().expect("stdin is piped");
    let written = frames.iter().try_for_each(|f| stdin.write_all(&f.rgb));
    drop(stdin);
    let output = child.wait_with_output().context("waiting for ffmpeg")?;
    let message = String::from_utf8_lossy(&output.stderr).trim().to_string();
    anyhow::ensure!(
        output.status.success() && written.is_ok(),
        "ffmpeg failed writing {}: {message}{}",
        path.display(),
        written
            .err()
            .map(|e| format!(" (writing frames: {e})"))
            .unwrap_or_default()
    );
    Ok(())
}

/// `ffprobe`'s count of decodable video frames in `path` (None when ffprobe,
/// which Debian's ffmpeg ships, is missing or the file does not decode).
pub fn decodable_frames(path: &Path) -> Option<u64> {
    let output = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_frames", "-of", "csv=p=0"])
        .arg(path)
        .output()
        .ok()?;
    if !output.status.success() {
        return None;
    }
    String::from_utf8_lossy(&output.stdout).trim().parse().ok()
}
