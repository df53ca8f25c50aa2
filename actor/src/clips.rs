//! Rendered episodes: a start (a reset seed, or a demo's initial state) and the
//! primitive actions an episode executed, played again in the env with a frame
//! rendered before the first action and after each one. MuJoCo is
//! deterministic, so replaying an evaluation episode's actions from its seed
//! retraces the episode itself.

pub use crate::env::Start;
use crate::env::{AdroitEnv, EnvError, EpisodeEnd};
use crate::mujoco::render::{Frame, Renderer};

/// Where a replayed episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// Where the env ended it (terminal or time limit), as evaluation did: an
    /// agent's episode.
    AtEnvEnd,
    /// At its last action, as re-simulation plays a demo (`resimulate`), even
    /// past the time limit, unless the physics blows up.
    AtLastAction,
}

/// One rendered episode.
#[derive(Debug, Clone)]
pub struct Clip {
    pub frames: Vec<Frame>,
    /// Primitive steps executed (frames - 1).
    pub steps: usize,
    pub success_final: bool,
    pub success_d4rl: bool,
}

/// What happened when the actions were played: the per-step goal flags.
struct Outcome {
    goal: Vec<bool>,
    success_d4rl: bool,
}

/// An episode to play again: where it starts, where it ends, and the
/// primitive actions it executed (rows of the task's action size).
#[derive(Debug, Clone, Copy)]
pub struct Replay<'a> {
    pub start: Start<'a>,
    pub ending: Ending,
    pub actions: &'a [f64],
}

/// Plays the replay's actions from its start until they run out or the
/// episode ends; `frame` sees the env after the start and after each step
/// with the step's index (0 = the start) and whether the goal holds.
fn play(
    env: &mut AdroitEnv,
    replay: &Replay<'_>,
    mut frame: impl FnMut(&mut AdroitEnv, usize, bool),
) -> Result<Outcome, EnvError> {
    env.begin(replay.start)?;
    frame(env, 0, false);
    let act_dim = env.task().act_dim();
    let mut goal = Vec::new();
    for action in replay.actions.chunks_exact(act_dim) {
        let step = env.step(action)?;
        goal.push(step.goal_achieved);
        frame(env, goal.len(), step.goal_achieved);
        let over = match replay.ending {
            Ending::AtEnvEnd => step.end.is_some(),
            Ending::AtLastAction => matches!(step.end, Some(EpisodeEnd::Unstable(_))),
        };
        if over {
            break;
        }
    }
    Ok(Outcome {
        goal,
        success_d4rl: env.success_d4rl(),
    })
}

/// Renders `replay`. With a `label` the caption is the label (one or more
/// lines), then the step, the episode's final-step success (the paper's rule)
/// and whether the goal holds at this step; without one the frames carry no
/// caption at all (clips for a human-judgment study, where any text would
/// give the answer away).
pub fn render_episode(
    env: &mut AdroitEnv,
    renderer: &mut Renderer,
    replay: &Replay<'_>,
    label: Option<&str>,
) -> Result<Clip, EnvError> {
    // A first pass without frames finds the outcome the caption states.
    let outcome = play(env, replay, |_, _, _| {})?;
    let steps = outcome.goal.len();
    let success_final = outcome.goal.last().copied().unwrap_or(false);
    let verdict = if success_final { "success" } else { "failure" };
    let mut frames = Vec::with_capacity(steps + 1);
    play(env, replay, |env, t, goal| {
        let caption = match label {
            Some(label) => format!(
                "{label}\nstep {t}/{steps} | {verdict}{}",
                if goal { " | goal now" } else { "" }
            ),
            None => String::new(),
        };
        frames.push(renderer.render(env.simulation_mut(), &caption));
    })?;
    Ok(Clip {
        frames,
        steps,
        success_final,
        success_d4rl: outcome.success_d4rl,
    })
}

/// Pads `clip` to `frames` frames by holding its last one (a longer clip is
/// left as it is).
pub fn hold_last_frame(clip: &mut Clip, frames: usize) {
    if let Some(last) = clip.frames.last().cloned() {
        while clip.frames.len() < frames {
            clip.frames.push(last.clone());
        }
    }
}

/// Two clips next to each other, frame by frame; the shorter one holds its last
/// frame. Both must have the frame size.
pub fn side_by_side(left: &Clip, right: &Clip) -> Vec<Frame> {
    let n = left.frames.len().max(right.frames.len());
    (0..n)
        .map(|i| {
            let a = &left.frames[i.min(left.frames.len() - 1)];
            let b = &right.frames[i.min(right.frames.len() - 1)];
            assert_eq!(a.height, b.height, "clips of one frame size");
            let mut rgb = Vec::with_capacity(a.rgb.len() + b.rgb.len());
            for (row_a, row_b) in a
                .rgb
                .chunks_exact(3 * a.width)
                .zip(b.rgb.chunks_exact(3 * b.width))
            {
                rgb.extend_from_slice(row_a);
                rgb.extend_from_slice(row_b);
            }
            Frame {
                width: a.width + b.width,
                height: a.height,
                rgb,
            }
        })
        .collect()
}
