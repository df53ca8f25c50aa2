//! Offscreen rendering through EGL with MuJoCo's renderer: real frames of the
//! Adroit scenes, on a machine without a display (Mesa's software renderer) or
//! with a GPU.

use himaq_actor::assets;
use himaq_actor::clips::{self, Ending, Replay, Start};
use himaq_actor::env::AdroitEnv;
use himaq_actor::mujoco::render::{Frame, Renderer};
use himaq_common::Task;

fn door() -> AdroitEnv {
    AdroitEnv::new(Task::Door, &assets::locate(None).unwrap()).unwrap()
}

/// Mean absolute difference per channel, 0..255.
fn difference(a: &Frame, b: &Frame) -> f64 {
    let total: u64 = a
        .rgb
        .iter()
        .zip(&b.rgb)
        .map(|(&x, &y)| u64::from(x.abs_diff(y)))
        .sum();
    total as f64 / a.rgb.len() as f64
}

fn distinct_colours(frame: &Frame) -> usize {
    let mut seen: Vec<[u8; 3]> = frame
        .rgb
        .chunks_exact(3)
        .map(|p| [p[0] >> 3, p[1] >> 3, p[2] >> 3])
        .collect();
    seen.sort_unstable();
    seen.dedup();
    seen.len()
}

#[test]
fn a_door_frame_shows_the_scene_and_changes_with_the_state() {
    let mut env = door();
    env.reset(Some(1));
    let mut renderer = Renderer::new(env.simulation_mut().model_mut(), "fixed", 160, 120).unwrap();
    let first = renderer.render(env.simulation_mut(), "");
    assert_eq!((first.width, first.height), (160, 120));
    assert_eq!(first.rgb.len(), 160 * 120 * 3);
    assert!(
        distinct_colours(&first) > 50,
        "a blank frame: {} colours",
        distinct_colours(&first)
    );
    // The same state renders the same frame.
    assert_eq!(renderer.render(env.simulation_mut(), ""), first);
    // Another start: the door and handle stand elsewhere.
    env.reset(Some(2));
    let second = renderer.render(env.simulation_mut(), "");
    assert!(
        difference(&first, &second) > 0.5,
        "{}",
        difference(&first, &second)
    );
    // A caption changes the top-left corner only.
    let captioned = renderer.render(env.simulation_mut(), "HiMAQ+RLPD seed 1");
    assert_ne!(captioned, second);
    let bottom = |f: &Frame| f.rgb[3 * 160 * 100..].to_vec();
    assert_eq!(bottom(&captioned), bottom(&second));
}

#[test]
fn a_camera_the_model_lacks_and_a_bad_size_are_clear_errors() {
    let mut env = door();
    let model = env.simulation_mut().model_mut();
    let err = Renderer::new(model, "overhead", 160, 120).err().unwrap();
    assert!(err.to_string().contains("camera named `overhead`"), "{err}");
    let err = Renderer::new(model, "fixed", 8, 120).err().unwrap();
    assert!(err.to_string().contains("8x120"), "{err}");
}

#[test]
fn a_blind_replay_has_no_caption_and_an_agent_replay_ends_with_the_episode() {
    let mut env = door();
    let mut renderer = Renderer::new(env.simulation_mut().model_mut(), "fixed", 64, 48).unwrap();
    env.reset(Some(3));
    let start = env.get_state();
    let bare = renderer.render(env.simulation_mut(), "");
    // 250 zero actions: past door's 200-step limit.
    let actions = vec![0.0; 250 * Task::Door.act_dim()];
    let replay = |ending| Replay {
        start: Start::State(&start),
        ending,
        actions: &actions,
    };
    let blind =
        clips::render_episode(&mut env, &mut renderer, &replay(Ending::AtEnvEnd), None).unwrap();
    assert_eq!(blind.frames[0], bare, "no caption drawn");
    assert_eq!(
        blind.steps, 200,
        "an agent's episode ends at the time limit"
    );
    let captioned = clips::render_episode(
        &mut env,
        &mut renderer,
        &replay(Ending::AtEnvEnd),
        Some("agent"),
    )
    .unwrap();
    assert_ne!(captioned.frames[0], bare);
    let demo = clips::render_episode(&mut env, &mut renderer, &replay(Ending::AtLastAction), None)
        .unwrap();
    assert_eq!(demo.steps, 250, "a demo plays to its last action");
}
