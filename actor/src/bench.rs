//! `himaq bench env`: the env's cost over a raw MuJoCo loop, and its speed next
//! to the Python gymnasium-robotics env, measured side by side on one core.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use himaq_common::{reference, Task};
use rand::{Rng, SeedableRng};

use crate::env::{AdroitEnv, EnvError, FRAME_SKIP};
use crate::macro_actor::MacroActor;

/// Env steps per second for one task, three ways.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EnvBenchRow {
    pub task: Task,
    /// ctrl written directly, then FRAME_SKIP `mj_step` calls: the physics floor.
    pub raw_steps_per_s: f64,
    /// `AdroitEnv::step`: clipping, scaling, physics, observation, reward, checks.
    pub env_steps_per_s: f64,
    /// The gymnasium-robotics env through its Python bindings, when available.
    pub python_steps_per_s: Option<f64>,
}

impl EnvBenchRow {
    /// Relative overhead of the env over the raw loop (0.02 = 2% slower).
    pub fn env_overhead(&self) -> f64 {
        self.raw_steps_per_s / self.env_steps_per_s - 1.0
    }
}

/// Pins this process (and the Python child it starts) to one core, so that every
/// figure is single-core.
pub fn pin_to_core(core: usize) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET and sched_setaffinity only
    // read and write it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Measures `steps` env steps per variant, best of `repeats` interleaved runs.
pub fn run(
    task: Task,
    assets: &Path,
    steps: usize,
    repeats: usize,
    with_python: bool,
) -> Result<EnvBenchRow, EnvError> {
    let mut env = AdroitEnv::new(task, assets)?;
    let episode = task.max_episode_steps();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let actions: Vec<Vec<f64>> = (0..episode)
        .map(|_| {
            (0..task.act_dim())
                .map(|_| rng.gen_range(-1.0..1.0))
                .collect()
        })
        .collect();
    let (mut raw_best, mut env_best) = (0.0f64, 0.0f64);
    env_loop(&mut env, &actions, steps / 10)?; // warm caches and the allocator
    for _ in 0..repeats {
        raw_best = raw_best.max(raw_loop(&mut env, &actions, steps));
        env_best = env_best.max(env_loop(&mut env, &actions, steps)?);
    }
    let python_steps_per_s = with_python
        .then(|| python_loop(task, steps, episode))
        .flatten();
    Ok(EnvBenchRow {
        task,
        raw_steps_per_s: raw_best,
        env_steps_per_s: env_best,
        python_steps_per_s,
    })
}

// Both loops reset the same way at the same steps (every `actions.len()` steps,
// from seed k for episode k, whatever happened in the episode), so they simulate
// the very same trajectories and differ only by what the env adds per step.

fn raw_loop(env: &mut AdroitEnv, actions: &[Vec<f64>], steps: usize) -> f64 {
    // The same controls the env would apply, precomputed so the loop is physics only.
    let controls: Vec<Vec<f64>> = actions.iter().map(|a| env.controls_for(a)).collect();
    let start = Instant::now();
    for t in 0..steps {
        let i = t % controls.len();
        if i == 0 {
            env.reset(Some((t / controls.len()) as u64));
        }
        let sim = env.simulation_mut();
        sim.ctrl_mut().copy_from_slice(&controls[i]);
        for _ in 0..FRAME_SKIP {
            sim.step();
        }
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

fn env_loop(env: &mut AdroitEnv, actions: &[Vec<f64>], steps: usize) -> Result<f64, EnvError> {
    let start = Instant::now();
    for t in 0..steps {
        let i = t % actions.len();
        if i == 0 {
            env.reset(Some((t / actions.len()) as u64));
        }
        env.step(&actions[i])?;
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Env steps per second of an actor's own loop under macro actions: uniformly
/// random codes (the warm-up's), each decoded by `codebook` from the current
/// state into H actions and executed, episodes reset at their end; the best of
/// `repeats`. Decoded human-like movements touch the door, the hammer or the
/// ball far more than random actions do, and contacts are what physics costs,
/// so this is the rate that bounds training, not `env_steps_per_s`.
pub fn macro_action_rate(
    task: Task,
    assets: &Path,
    codebook: himaq_common::codebook::MacroVqVae,
    steps: usize,
    repeats: usize,
) -> Result<f64, EnvError> {
    let env = AdroitEnv::new(task, assets)?;
    let codes = codebook.shape.policy_codes();
    let policy = himaq_common::policy::PolicyNet::new(task.obs_dim(), codes, 16, tch::Device::Cpu);
    let mut actor = MacroActor::new(0, 0, env, Some(codebook), policy);
    let mut best = 0.0f64;
    for _ in 0..repeats {
        let (start, before) = (Instant::now(), actor.env_steps);
        while ((actor.env_steps - before) as usize) < steps {
            actor.step(true, false)?;
        }
        best = best.max((actor.env_steps - before) as f64 / start.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn python_loop(task: Task, steps: usize, episode: usize) -> Option<f64> {
    let output = Command::new(reference::reference_python())
        .arg(reference::reference_script("bench_env.py"))
        .args([task.name(), &steps.to_string(), &episode.to_string()])
        .output()
        .ok()?;
    if !output.status.success() {
        tracing::warn!(
            "the Python reference env failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        return None;
    }
    String::from_utf8_lossy(&output.stdout).trim().parse().ok()
}
