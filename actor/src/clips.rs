//! Rendered episodes: a start (a reset seed, or a demo's initial state) and the
//! primitive actions an episode executed, played again in the env with a frame
//! rendered before the first action and after each one. MuJoCo is
//! deterministic, so replaying an evaluation episode's actions from its seed
//! retraces the episode itself.

use crate::env::{AdroitEnv, EnvError, EnvState, EpisodeEnd};
use crate::mujoco::render::{Frame, Renderer};

/// Where an episode starts, which also says where it ends: an agent's episode
/// at the env's end (terminal or time limit), a demo at its last action.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// `AdroitEnv::reset(Some(seed))`, as evaluation episodes start.
    Seed(u64),
    /// A state, as a re-simulated demo starts.
    State(&'a EnvState),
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

fn reset(env: &mut AdroitEnv, start: Start<'_>) -> Result<(), EnvError> {
    match start {
        Start::Seed(seed) => {
            env.reset(Some(seed));
        }
        Start::State(state) => {
            env.reset_to(state)?;
        }
    }
    Ok(())
}

/// Plays `actions` (rows of the task's action size) from `start` until they run
/// out or the episode ends; `frame` sees the env after the reset and after each
/// step with the step's index (0 = the start) and whether the goal holds.
fn play(
    env: &mut AdroitEnv,
    start: Start<'_>,
    actions: &[f64],
    mut frame: impl FnMut(&mut AdroitEnv, usize, bool),
) -> Result<Outcome, EnvError> {
    reset(env, start)?;
    frame(env, 0, false);
    let act_dim = env.task().act_dim();
    let mut goal = Vec::new();
    for action in actions.chunks_exact(act_dim) {
        let step = env.step(action)?;
        goal.push(step.goal_achieved);
        frame(env, goal.len(), step.goal_achieved);
        // An agent's episode ends as evaluation ended it; a demo plays to its
        // last action, as re-simulation does (`resimulate`), unless the
        // physics blows up.
        let over = match start {
            Start::Seed(_) => step.end.is_some(),
            Start::State(_) => matches!(step.end, Some(EpisodeEnd::Unstable(_))),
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

/// Renders the episode `actions` make from `start`. The caption is `label`
/// (one or more lines), then the step, the episode's final-step success (the
/// paper's rule) and whether the goal holds at this step.
pub fn render_episode(
    env: &mut AdroitEnv,
    renderer: &mut Renderer,
    start: Start<'_>,
    actions: &[f64],
    label: &str,
) -> Result<Clip, EnvError> {
    // A first pass without frames finds the outcome the caption states.
    let outcome = play(env, start, actions, |_, _, _| {})?;
    let steps = outcome.goal.len();
    let success_final = outcome.goal.last().copied().unwrap_or(false);
    let verdict = if success_final { "success" } else { "failure" };
    let mut frames = Vec::with_capacity(steps + 1);
    play(env, start, actions, |env, t, goal| {
        let caption = format!(
            "{label}\nstep {t}/{steps} | {verdict}{}",
            if goal { " | goal now" } else { "" }
        );
        frames.push(renderer.render(env.simulation_mut(), &caption));
    })?;
    Ok(Clip {
        frames,
        steps,
        success_final,
        success_d4rl: outcome.success_d4rl,
    })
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
