//! `himaq render RUN`: the run's deterministic episodes on the first of
//! `himaq eval`'s final seeds, rendered offscreen with MuJoCo's renderer and
//! written as MP4 and GIF; with `--human`, the test-split demos re-simulated
//! from their initial states and each agent episode beside one of them. A
//! `render.json` lists every clip (what it shows, its start, success, frames)
//! and the rendering rate.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use himaq_actor::assets;
use himaq_actor::clips::{self, Clip, Start};
use himaq_actor::env::{AdroitEnv, EnvState};
use himaq_actor::mujoco::render::{Frame, Renderer};
use himaq_actor::resimulate;
use himaq_common::config::{self, Algorithm, TrainConfig};
use himaq_common::demos;
use himaq_common::seeds::{EvaluationPurpose, SeedRange};

use crate::cli::RenderArgs;
use crate::video::{self, Format};

/// One written clip, as `render.json` lists it.
#[derive(Debug, serde::Serialize)]
struct ClipRecord {
    /// `agent`, `human` or `side_by_side`.
    kind: &'static str,
    /// The files, relative to the output folder.
    files: Vec<String>,
    caption: String,
    /// The agent episode's reset seed.
    seed: Option<u64>,
    /// The demo's index in the demo file.
    demo: Option<usize>,
    success_final: Option<bool>,
    success_d4rl: Option<bool>,
    frames: usize,
}

/// The renderer, its env and the time spent rendering.
struct Studio {
    // Before the env: MuJoCo's scene is freed before the model it was made for.
    renderer: Renderer,
    env: AdroitEnv,
    frames: usize,
    seconds: f64,
}

impl Studio {
    fn render(&mut self, start: Start<'_>, actions: &[f64], label: &str) -> anyhow::Result<Clip> {
        let began = Instant::now();
        let clip = clips::render_episode(&mut self.env, &mut self.renderer, start, actions, label)?;
        self.seconds += began.elapsed().as_secs_f64();
        self.frames += clip.frames.len();
        Ok(clip)
    }
}

pub fn run(args: &RenderArgs) -> anyhow::Result<ExitCode> {
    let run_dir = &args.run;
    let cfg: TrainConfig = config::resolve(Some(&run_dir.join("config.toml")), &[])
        .with_context(|| format!("{} is not a training run", run_dir.display()))?;
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    tch::set_num_threads(1);
    let out = args.out.clone().unwrap_or_else(|| run_dir.join("render"));
    let task = cfg.run.task;
    let selected = cfg.train.algo != Algorithm::Bc;
    let (policy_path, which) = crate::eval_cmd::checkpoint(run_dir, args.checkpoint, selected)?;
    let mut env = AdroitEnv::new(task, &assets::locate(cfg.data.assets.as_deref())?)?;
    let (width, height) = args.size;
    let renderer = Renderer::new(
        env.simulation_mut().model_mut(),
        &args.camera,
        width,
        height,
    )
    .context("offscreen rendering (himaq doctor checks it)")?;
    let mut studio = Studio {
        renderer,
        env,
        frames: 0,
        seconds: 0.0,
    };
    // Every demo to show is checked before anything is rendered.
    let humans = match args.human {
        true => human_demos(args, &cfg, args.episodes)?,
        false => Vec::new(),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let agent = format!(
        "{} seed {}",
        crate::report_cmd::agent_name(&cfg),
        cfg.run.seed
    );
    let seeds = SeedRange {
        first: EvaluationPurpose::Final.first_seed(cfg.run.seed),
        count: args.episodes as u64,
    };
    let mut records = Vec::new();
    let mut agent_clips = Vec::new();
    for i in 0..args.episodes {
        let seed = seeds.seed(i as u64);
        let episode = crate::eval_cmd::agent_episode(&cfg, &policy_path, seed)?;
        let label = format!("{agent} ({which} policy)\nepisode {i}");
        let clip = studio.render(Start::Seed(seed), &episode.trajectory.actions, &label)?;
        anyhow::ensure!(
            clip.success_final == episode.success_final,
            "replaying episode {i} (seed {seed}) did not retrace it: success {} then {}",
            episode.success_final,
            clip.success_final
        );
        let stem = format!("agent-{i}");
        let files = write_clip(&out, &stem, &clip.frames, args.fps)?;
        tracing::info!(
            "{stem}: {} frames, success {}",
            clip.frames.len(),
            clip.success_final
        );
        records.push(ClipRecord {
            kind: "agent",
            files,
            caption: label,
            seed: Some(seed),
            demo: None,
            success_final: Some(clip.success_final),
            success_d4rl: Some(clip.success_d4rl),
            frames: clip.frames.len(),
        });
        // Only the clips a demo will stand beside are kept (a 480x360 clip
        // is about 100 MB).
        if i < humans.len() {
            agent_clips.push(clip);
        }
    }
    records.extend(human_clips(args, &humans, &mut studio, &agent_clips, &out)?);
    let fps = studio.frames as f64 / studio.seconds.max(1e-9);
    let manifest = serde_json::json!({
        "run": run_dir, "task": task.name(), "agent": agent, "policy": which,
        "camera": args.camera, "width": width, "height": height, "fps": args.fps,
        "rendered_frames": studio.frames, "render_frames_per_s": fps,
        "clips": records,
    });
    himaq_common::run_dir::write_atomically(
        &out.join("render.json"),
        serde_json::to_string_pretty(&manifest)?,
    )?;
    println!(
        "{} clips in {} ({} frames rendered at {fps:.1} frames/s, {width}x{height})",
        manifest["clips"].as_array().map_or(0, Vec::len),
        out.display(),
        studio.frames
    );
    Ok(ExitCode::SUCCESS)
}

/// A test-split demo to re-simulate: its index, start and clipped actions.
struct HumanDemo {
    episode: usize,
    start: EnvState,
    actions: Vec<f64>,
    /// Who made it ("human", or "expert (DAPG policy)" for recorded demos).
    who: &'static str,
}

/// The first `count` demos of the run's test split, each with the state it
/// starts from (an error naming the demo when it has none).
fn human_demos(
    args: &RenderArgs,
    cfg: &TrainConfig,
    count: usize,
) -> anyhow::Result<Vec<HumanDemo>> {
    let task = cfg.run.task;
    let source = demos::locate(task, args.demos.as_deref().or(cfg.data.demos.as_deref()))?;
    let loaded = demos::load(&source, task)?;
    let pretrained = himaq_common::codebook::pretrained_run(cfg)?;
    let (_, test) = himaq_learner::pretrain::read_split(pretrained, loaded.len())
        .with_context(|| format!("the demos in {}", source.path.display()))?;
    let origin = demos::DemoOrigin::of_set(&loaded)
        .map_err(|mixed| anyhow::anyhow!("{}: {mixed}", source.path.display()))?;
    let mut chosen = Vec::new();
    for &episode in test.iter().take(count) {
        let demo = &loaded[episode];
        let init = demo.init_state.as_ref().with_context(|| {
            format!(
                "demo {episode} of {} has no init_state_dict to re-simulate from",
                source.path.display()
            )
        })?;
        chosen.push(HumanDemo {
            episode,
            start: resimulate::initial_state(task, episode, init)?,
            actions: demo
                .actions
                .data
                .iter()
                .map(|a| a.clamp(-1.0, 1.0))
                .collect(),
            who: origin.label(),
        });
    }
    Ok(chosen)
}

/// Each demo re-simulated, and agent episode i beside demo i.
fn human_clips(
    args: &RenderArgs,
    humans: &[HumanDemo],
    studio: &mut Studio,
    agent_clips: &[Clip],
    out: &Path,
) -> anyhow::Result<Vec<ClipRecord>> {
    let mut records = Vec::new();
    for (i, human) in humans.iter().enumerate() {
        let (who, episode) = (human.who, human.episode);
        let label = format!("{who}\ndemo {episode}");
        let clip = studio.render(Start::State(&human.start), &human.actions, &label)?;
        let stem = format!("human-{episode}");
        let files = write_clip(out, &stem, &clip.frames, args.fps)?;
        records.push(ClipRecord {
            kind: "human",
            files,
            caption: label.clone(),
            seed: None,
            demo: Some(episode),
            success_final: Some(clip.success_final),
            success_d4rl: Some(clip.success_d4rl),
            frames: clip.frames.len(),
        });
        let pair = clips::side_by_side(&agent_clips[i], &clip);
        let stem = format!("side-by-side-{i}");
        let files = write_clip(out, &stem, &pair, args.fps)?;
        records.push(ClipRecord {
            kind: "side_by_side",
            files,
            caption: format!("agent episode {i} beside {who} demo {episode}"),
            seed: None,
            demo: Some(episode),
            success_final: None,
            success_d4rl: None,
            frames: pair.len(),
        });
    }
    Ok(records)
}

/// `<stem>.mp4` and `<stem>.gif` in `out`; returns their names.
fn write_clip(out: &Path, stem: &str, frames: &[Frame], fps: u32) -> anyhow::Result<Vec<String>> {
    let mut names = Vec::new();
    for format in [Format::Mp4, Format::Gif] {
        let name = format!("{stem}.{}", format.extension());
        let path: PathBuf = out.join(&name);
        video::write(frames, fps, format, &path)?;
        // What a player would show: every frame decodes back.
        let decoded = video::decodable_frames(&path);
        anyhow::ensure!(
            decoded == Some(frames.len() as u64),
            "{} does not decode to its {} frames (ffprobe: {decoded:?})",
            path.display(),
            frames.len()
        );
        names.push(name);
    }
    Ok(names)
}
