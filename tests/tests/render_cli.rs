//! `himaq render`: a trained run's deterministic episodes and the test-split
//! human demos, rendered offscreen (EGL; Mesa's software renderer here) and
//! written as MP4 and GIF files that a decoder plays back frame for frame.

use std::path::Path;
use std::process::Command;

use himaq_tests::{binary, door_demos, pretrain_small, run};
use serde_json::Value;

/// Decoded video frames and the frame size, by ffprobe.
fn probe(path: &Path) -> (u64, u64, u64) {
    let output = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args([
            "-show_entries",
            "stream=nb_read_frames,width,height",
            "-of",
            "csv=p=0",
        ])
        .arg(path)
        .output()
        .expect("ffprobe runs (scripts/setup.sh installs ffmpeg)");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    let fields: Vec<u64> = text.trim().split(',').map(|v| v.parse().unwrap()).collect();
    (fields[2], fields[0], fields[1])
}

#[test]
fn a_runs_episodes_and_the_humans_are_rendered_into_playable_videos() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 3);
    // Behaviour cloning trains in-process in seconds: a run to render.
    let bc = tmp.path().join("bc");
    let (output, _, stderr) = run(binary("himaq")
        .args(["train", "--algo", "bc", "--pretrained"])
        .arg(&pretrained)
        .args(["--set", "bc.epochs=2", "--set", "bc.hidden_dim=32", "--out"])
        .arg(&bc));
    assert!(output.status.success(), "{stderr}");

    let out = tmp.path().join("clips");
    let (output, stdout, stderr) = run(binary("himaq")
        .arg("render")
        .arg(&bc)
        .args([
            "--episodes",
            "1",
            "--human",
            "--size",
            "96x72",
            "--fps",
            "20",
            "--out",
        ])
        .arg(&out));
    assert!(output.status.success(), "{stderr}");
    assert!(stdout.contains("3 clips in"), "{stdout}");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("render.json")).unwrap()).unwrap();
    assert!(manifest["render_frames_per_s"].as_f64().unwrap() > 0.0);
    let clips = manifest["clips"].as_array().unwrap();
    let kinds: Vec<&str> = clips.iter().map(|c| c["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["agent", "human", "side_by_side"]);
    for clip in clips {
        let frames = clip["frames"].as_u64().unwrap();
        assert!(frames > 1, "{clip}");
        let width = if clip["kind"] == "side_by_side" {
            192
        } else {
            96
        };
        for file in clip["files"].as_array().unwrap() {
            let path = out.join(file.as_str().unwrap());
            assert_eq!(probe(&path), (frames, width, 72), "{}", path.display());
        }
    }
    assert!(clips[0]["seed"].is_u64(), "{}", clips[0]);
    assert!(clips[1]["caption"].as_str().unwrap().starts_with("human"));

    let (output, _, stderr) = run(binary("himaq")
        .arg("render")
        .arg(&bc)
        .args(["--size", "97x72"]));
    assert!(!output.status.success());
    assert!(stderr.contains("must be even"), "{stderr}");
    let (output, _, stderr) = run(binary("himaq")
        .arg("render")
        .arg(&bc)
        .args(["--camera", "overhead", "--out"])
        .arg(tmp.path().join("none")));
    assert!(!output.status.success());
    assert!(stderr.contains("camera named `overhead`"), "{stderr}");
}
