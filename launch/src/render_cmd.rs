//! `himaq render RUN`: the run's deterministic episodes on the first of
//! `himaq eval`'s final seeds, rendered offscreen with MuJoCo's renderer and
//! written as MP4 and GIF; with `--human`, the test-split demos re-simulated
//! from their initial states and each agent episode beside one of them. A
//! `render.json` lists every clip (what it shows, its start, success, frames)
//! and the rendering rate. `--blind` draws no caption and `--from-demos`
//! starts agent episodes from demos' initial states: the clips a
//! study (`himaq study serve`) shows.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use himaq_actor::assets;
use himaq_actor::clips::{self, Clip, Ending, Replay, Start};
use himaq_actor::env::{AdroitEnv, EnvState};
use himaq_actor::mujoco::render::{Frame, Renderer};
use himaq_actor::resimulate;
use himaq_common::config::{self, Algorithm, TrainConfig};
use himaq_common::demos;
use himaq_common::seeds::{EvaluationPurpose, SeedRange};
use himaq_study::manifest::{ClipKind, ClipRecord, ClipStart, RenderManifest};

use crate::cli::RenderArgs;
use crate::video::{self, Format};

/// The renderer, its env and the time spent rendering.
struct Studio {
    // Before the env: MuJoCo's scene is freed before the model it was made for.
    renderer: Renderer,
    env: AdroitEnv,
    frames: usize,
    seconds: f64,
}

impl Studio {
    fn render(&mut self, replay: &Replay<'_>, label: Option<&str>) -> anyhow::Result<Clip> {
        let began = Instant::now();
        let clip = clips::render_episode(&mut self.env, &mut self.renderer, replay, label)?;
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
    let (humans, demo_file_sha256) = match args.human || args.from_demos {
        true => {
            let (humans, digest) = human_demos(args, &cfg, args.episodes)?;
            (humans, Some(digest))
        }
        false => (Vec::new(), None),
    };
    if args.from_demos {
        anyhow::ensure!(
            humans.len() >= args.episodes,
            "--from-demos starts each episode from a demo, and there are {} to start from (the run's test split, or --demo-indices; asked for {} episodes)",
            humans.len(),
            args.episodes
        );
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let agent_name = crate::report_cmd::agent_name(&cfg);
    let agent = format!("{agent_name} seed {}", cfg.run.seed);
    let policy = Policy {
        cfg: &cfg,
        path: &policy_path,
        which,
        agent: &agent,
    };
    let (mut records, agent_clips) = agent_clips(args, &policy, &humans, &mut studio, &out)?;
    if args.human {
        records.extend(human_clips(args, &humans, &mut studio, &agent_clips, &out)?);
    }
    let manifest = RenderManifest {
        // Canonical, so that one run is one agent run however it was typed.
        run: run_dir.canonicalize().unwrap_or_else(|_| run_dir.clone()),
        demo_file_sha256,
        task: task.name().to_string(),
        agent,
        agent_name,
        run_seed: cfg.run.seed,
        policy: which.to_string(),
        camera: args.camera.clone(),
        width,
        height,
        fps: args.fps,
        blind: args.blind,
        rendered_frames: studio.frames,
        render_frames_per_s: studio.frames as f64 / studio.seconds.max(1e-9),
        clips: records,
    };
    himaq_common::run_dir::write_atomically(
        &out.join(himaq_study::manifest::MANIFEST_FILE),
        serde_json::to_string_pretty(&manifest)?,
    )?;
    println!(
        "{} clips in {} ({} frames rendered at {:.1} frames/s, {width}x{height})",
        manifest.clips.len(),
        out.display(),
        studio.frames,
        manifest.render_frames_per_s
    );
    Ok(ExitCode::SUCCESS)
}

/// Frames of every blind clip: a full episode's, so no clip's length tells
/// how it ended (a shorter one holds its last frame).
fn blind_frames(task: himaq_common::Task) -> usize {
    task.max_episode_steps() + 1
}

/// An agent clip kept for a side-by-side, with its start.
type KeptClip = (Clip, ClipStart);

/// The run's policy, as its clips name it.
struct Policy<'a> {
    cfg: &'a TrainConfig,
    path: &'a Path,
    /// `best`, `latest` or `offline`.
    which: &'static str,
    /// The agent with the run's seed.
    agent: &'a str,
}

/// The run's `--episodes` episodes, each from an evaluation seed or (with
/// `--from-demos`) from demo i's start, rendered and written; returns their
/// records and the clips a demo will stand beside (`--human`).
fn agent_clips(
    args: &RenderArgs,
    policy: &Policy<'_>,
    humans: &[HumanDemo],
    studio: &mut Studio,
    out: &Path,
) -> anyhow::Result<(Vec<ClipRecord>, Vec<KeptClip>)> {
    let seeds = SeedRange {
        first: EvaluationPurpose::Final.first_seed(policy.cfg.run.seed),
        count: args.episodes as u64,
    };
    let (mut records, mut kept) = (Vec::new(), Vec::new());
    for i in 0..args.episodes {
        let (start, clip_start) = match args.from_demos {
            true => (
                Start::State(&humans[i].start),
                ClipStart::Demo(humans[i].episode),
            ),
            false => (
                Start::Seed(seeds.seed(i as u64)),
                ClipStart::Seed(seeds.seed(i as u64)),
            ),
        };
        let episode = crate::eval_cmd::agent_episode(policy.cfg, policy.path, start)?;
        let label = format!(
            "{} ({} policy)\nepisode {i} from {clip_start}",
            policy.agent, policy.which
        );
        let replay = Replay {
            start,
            ending: Ending::AtEnvEnd,
            actions: &episode.trajectory.actions,
        };
        let mut clip = studio.render(&replay, (!args.blind).then_some(label.as_str()))?;
        anyhow::ensure!(
            clip.success_final == episode.success_final,
            "replaying episode {i} (from {clip_start}) did not retrace it: success {} then {}",
            episode.success_final,
            clip.success_final
        );
        if args.blind {
            clips::hold_last_frame(&mut clip, blind_frames(policy.cfg.run.task));
        }
        let stem = format!("agent-{i}");
        let files = write_clip(out, &stem, &clip.frames, args.fps)?;
        tracing::info!(
            "{stem}: {} frames, success {}",
            clip.frames.len(),
            clip.success_final
        );
        records.push(ClipRecord {
            kind: ClipKind::Agent,
            files,
            caption: label,
            start: clip_start,
            who: None,
            seed: match clip_start {
                ClipStart::Seed(seed) => Some(seed),
                ClipStart::Demo(_) => None,
            },
            demo: None,
            success_final: Some(clip.success_final),
            success_d4rl: Some(clip.success_d4rl),
            frames: clip.frames.len(),
        });
        // Only the clips a demo will stand beside are kept (a 480x360 clip
        // is about 100 MB).
        if args.human && i < humans.len() {
            kept.push((clip, clip_start));
        }
    }
    Ok((records, kept))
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
) -> anyhow::Result<(Vec<HumanDemo>, String)> {
    let task = cfg.run.task;
    let source = demos::locate(task, args.demos.as_deref().or(cfg.data.demos.as_deref()))?;
    let (loaded, origin) = demos::load_one_origin(&source, task)?;
    let digest = himaq_common::digest::sha256_hex(
        &std::fs::read(&source.path)
            .with_context(|| format!("reading {}", source.path.display()))?,
    );
    let indices: Vec<usize> = match &args.demo_indices {
        Some(indices) => {
            if let Some(&bad) = indices.iter().find(|&&i| i >= loaded.len()) {
                anyhow::bail!(
                    "--demo-indices names demo {bad}, and {} holds {}",
                    source.path.display(),
                    loaded.len()
                );
            }
            indices.iter().copied().take(count).collect()
        }
        None => {
            let pretrained = himaq_common::codebook::pretrained_run(cfg)?;
            let (_, test) = himaq_learner::pretrain::read_split(pretrained, loaded.len())
                .with_context(|| format!("the demos in {}", source.path.display()))?;
            test.into_iter().take(count).collect()
        }
    };
    let mut chosen = Vec::new();
    for episode in indices {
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
    Ok((chosen, digest))
}

/// Each demo re-simulated, and agent episode i beside demo i.
fn human_clips(
    args: &RenderArgs,
    humans: &[HumanDemo],
    studio: &mut Studio,
    agent_clips: &[KeptClip],
    out: &Path,
) -> anyhow::Result<Vec<ClipRecord>> {
    let mut records = Vec::new();
    for (i, human) in humans.iter().enumerate() {
        let (who, episode) = (human.who, human.episode);
        let label = format!("{who}\ndemo {episode}");
        // Blind clips are judged side by side with agents' episodes, which
        // end at the time limit: a demo playing past it would stand out by
        // its length alone.
        let ending = match args.blind {
            true => Ending::AtEnvEnd,
            false => Ending::AtLastAction,
        };
        let replay = Replay {
            start: Start::State(&human.start),
            ending,
            actions: &human.actions,
        };
        let mut clip = studio.render(&replay, (!args.blind).then_some(label.as_str()))?;
        if args.blind {
            clips::hold_last_frame(&mut clip, blind_frames(studio.env.task()));
        }
        let stem = format!("human-{episode}");
        let files = write_clip(out, &stem, &clip.frames, args.fps)?;
        records.push(ClipRecord {
            kind: ClipKind::Human,
            files,
            caption: label,
            start: ClipStart::Demo(episode),
            who: Some(who.to_string()),
            seed: None,
            demo: Some(episode),
            success_final: Some(clip.success_final),
            success_d4rl: Some(clip.success_d4rl),
            frames: clip.frames.len(),
        });
        let Some((agent_clip, agent_start)) = agent_clips.get(i) else {
            continue;
        };
        let pair = clips::side_by_side(agent_clip, &clip);
        let stem = format!("side-by-side-{i}");
        let files = write_clip(out, &stem, &pair, args.fps)?;
        records.push(ClipRecord {
            kind: ClipKind::SideBySide,
            files,
            caption: format!("agent episode {i} (from {agent_start}) beside {who} demo {episode}"),
            start: *agent_start,
            who: Some(who.to_string()),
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
