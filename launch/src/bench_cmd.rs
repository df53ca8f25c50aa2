//! `himaq bench ...`: each benchmark measures its variants side by side in one run
//! and prints the ratios (no timing lives in the tests: the machines are shared).

use std::process::ExitCode;

use anyhow::Context;
use himaq_actor::{assets, bench};

use himaq_common::codebook::CodebookShape;
use himaq_common::config::{CodebookSection, DeviceChoice, Precision};
use himaq_common::{reference, Task};
use himaq_learner::bench as codebook_bench;
use himaq_learner::update_bench::{
    adam_steps_with_subnormals, updates_per_second, SubnormalBenchRow, UpdateBenchRow, UpdateDims,
    UpdateSetup, Variant,
};
use tch::Device;

use crate::cli::{
    BenchCodebookArgs, BenchCommand, BenchEnvArgs, BenchLearnerArgs, BenchMetricsArgs,
    BenchTransportArgs,
};

pub fn run(command: &BenchCommand) -> anyhow::Result<ExitCode> {
    match command {
        BenchCommand::Env(args) => env(args),
        BenchCommand::Codebook(args) => codebook(args),
        BenchCommand::Transport(args) => transport(args),
        BenchCommand::Metrics(args) => metrics(args),
        BenchCommand::Learner(args) => learner(args),
        BenchCommand::Soak(args) => crate::bench_soak::run(args),
    }
}

fn learner(args: &BenchLearnerArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.threads >= 1, "--threads must be at least 1");
    tch::set_num_threads(args.threads as i32);
    // As the learner process runs.
    himaq_common::torch_runtime::keep_freed_memory();
    himaq_common::torch_runtime::set_flush_denormals(true);
    let shape = UpdateShape {
        dims: UpdateDims {
            obs_dim: Task::Door.obs_dim(),
            codes: 64,
            act_dim: Task::Door.act_dim(),
            hidden: 256,
        },
        seconds: args.seconds,
    };
    let card = match DeviceChoice::from(args.device) {
        DeviceChoice::Cpu => None,
        choice => Some(himaq_common::torch_runtime::select_device(choice)?)
            .filter(|device| device.is_cuda()),
    };
    if !args.json {
        println!(
            "updates per second, {} states, {} codes ({}-dim primitive actions), hidden {}, {} threads, {} s each",
            shape.dims.obs_dim, shape.dims.codes, shape.dims.act_dim, shape.dims.hidden, args.threads, args.seconds
        );
    }
    let rows = match card {
        Some(card) => updates_cpu_beside_card(&shape, card, args.json),
        None => updates_cpu_variants(&shape, args.json),
    };
    let subnormal_rows = if card.is_none() {
        adam_with_subnormals(args.seconds, args.json)
    } else {
        Vec::new()
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "updates": rows,
                "adam_with_subnormals": subnormal_rows,
            }))?
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The network sizes and time of each `himaq bench learner` row.
struct UpdateShape {
    dims: UpdateDims,
    seconds: f64,
}

impl UpdateShape {
    fn time(&self, variant: Variant, setup: UpdateSetup) -> UpdateBenchRow {
        updates_per_second(variant, setup, self.dims, self.seconds)
    }
}

fn print_update_row(row: &UpdateBenchRow, label: &str, before: Option<f64>) {
    let ratio = before
        .map(|b| format!("   x{:.2} the row above", row.updates_per_s / b))
        .unwrap_or_default();
    println!(
        "  {:<18} {:<22} batch {:>3}   {:>7.1} updates/s{ratio}",
        row.variant.name(),
        label,
        row.batch_size,
        row.updates_per_s
    );
}

/// Side by side on the CPU: libtorch's optimizer ops, then the fused pass, then
/// the fused pass with the update on two threads; each against the row before.
fn updates_cpu_variants(shape: &UpdateShape, json: bool) -> Vec<UpdateBenchRow> {
    let mut rows = Vec::new();
    for variant in Variant::ALL {
        let mut before: Option<f64> = None;
        for (parallel, fused, label) in [
            (false, false, "serial, optimizer ops"),
            (false, true, "serial, fused"),
            (true, true, "parallel, fused"),
        ] {
            if !variant.has_update_switches() && (parallel || !fused) {
                continue; // it runs serially with the fused optimizer only
            }
            let setup = UpdateSetup {
                parallel,
                fused,
                device: Device::Cpu,
            };
            let row = shape.time(variant, setup);
            if !json {
                print_update_row(&row, label, before);
            }
            before = Some(row.updates_per_s);
            rows.push(row);
        }
    }
    rows
}

/// Each variant as the learner runs it on the CPU (parallel, fused), then on
/// the card (one thread issuing kernels; libtorch's optimizer ops).
fn updates_cpu_beside_card(shape: &UpdateShape, card: Device, json: bool) -> Vec<UpdateBenchRow> {
    let mut rows = Vec::new();
    for variant in Variant::ALL {
        let cpu = shape.time(
            variant,
            UpdateSetup {
                parallel: true,
                fused: true,
                device: Device::Cpu,
            },
        );
        let gpu = shape.time(
            variant,
            UpdateSetup {
                parallel: false,
                fused: false,
                device: card,
            },
        );
        if !json {
            print_update_row(&cpu, "cpu, parallel, fused", None);
            print_update_row(&gpu, &gpu.device, Some(cpu.updates_per_s));
        }
        rows.extend([cpu, gpu]);
    }
    rows
}

/// Why the learner flushes subnormals to zero (`run.flush_denormals`): Adam on
/// IQL's parameter count with a share of tiny gradients, kept vs flushed.
fn adam_with_subnormals(seconds: f64, json: bool) -> Vec<SubnormalBenchRow> {
    let params = 350_000;
    if !json {
        println!("Adam steps per second, {params} parameters, a share of gradients at 1e-20 (subnormal squares):");
    }
    let mut rows = Vec::new();
    for share in [0.0, 0.05, 0.3] {
        let kept = adam_steps_with_subnormals(params, share, false, seconds);
        let flushed = adam_steps_with_subnormals(params, share, true, seconds);
        if !json {
            println!(
                "  {:>3.0}% tiny: subnormals kept {:>7.1} steps/s, flushed to zero {:>7.1} steps/s   x{:.2}",
                100.0 * share,
                kept.steps_per_s,
                flushed.steps_per_s,
                flushed.steps_per_s / kept.steps_per_s
            );
        }
        rows.extend([kept, flushed]);
    }
    rows
}

fn metrics(args: &BenchMetricsArgs) -> anyhow::Result<ExitCode> {
    use himaq_common::metrics::{dtw_exact, fastdtw, standardize_together};
    use rand::{Rng, SeedableRng};
    let (n, m, dim) = (200, 270, 39);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut walk = |steps: usize| {
        let mut x = vec![0.0f64; dim];
        (0..steps)
            .flat_map(|_| {
                x.iter_mut().for_each(|v| *v += rng.gen_range(-0.1..0.1));
                x.clone()
            })
            .collect::<Vec<f64>>()
    };
    let pairs: Vec<(Vec<f64>, Vec<f64>)> = (0..args.pairs).map(|_| (walk(n), walk(m))).collect();
    let time = |f: &dyn Fn(&[f64], &[f64]) -> f64| {
        let start = std::time::Instant::now();
        for _ in 0..args.repeats {
            for (a, b) in &pairs {
                std::hint::black_box(f(a, b));
            }
        }
        start.elapsed().as_secs_f64() / (args.repeats * pairs.len()) as f64
    };
    let rust_fast = time(&|a, b| fastdtw(a, b, dim, 1).expect("valid"));
    let rust_exact = time(&|a, b| dtw_exact(a, b, dim, None).expect("valid"));
    // WD's inputs: an agent episode against the points of three test demos,
    // standardised together as MAQ does.
    let emd_pairs: Vec<(Vec<f64>, Vec<f64>)> = (0..args.pairs)
        .map(|_| {
            let (agent, demos) = (walk(n), [walk(m), walk(m), walk(m)].concat());
            let (agent, demos) =
                standardize_together(&agent, &[demos.as_slice()], dim).expect("valid");
            (agent, demos.concat())
        })
        .collect();
    let emd_m = emd_pairs[0].1.len() / dim;
    let (rust_emd, rust_emd_values) = time_emd(&emd_pairs, dim, args.repeats);
    // The same on real trajectories where demos are given: each demo's states
    // against the next three demos', standardised together (as WD_s is).
    let demo_pairs = match &args.demos {
        Some(path) => demo_emd_pairs(path, args.pairs)?,
        None => Vec::new(),
    };
    let demo_dim = Task::Door.obs_dim();
    let demo_timing =
        (!demo_pairs.is_empty()).then(|| time_emd(&demo_pairs, demo_dim, args.repeats));
    let rows = |x: &[f64], dim: usize| x.chunks(dim).map(|r| r.to_vec()).collect::<Vec<_>>();
    let request = serde_json::json!({
        "pairs": pairs.iter().map(|(a, b)| (rows(a, dim), rows(b, dim))).collect::<Vec<_>>(), "repeats": args.repeats,
        "emd_pairs": emd_pairs.iter().map(|(a, b)| (rows(a, dim), rows(b, dim))).collect::<Vec<_>>(),
        "demo_emd_pairs": demo_pairs.iter().map(|(a, b)| (rows(a, demo_dim), rows(b, demo_dim))).collect::<Vec<_>>(),
    });
    let reply = reference::run_script("bench_metrics.py", &request.to_string());
    let python = reply.clone().and_then(|v| {
        v["fastdtw_s"]
            .as_f64()
            .ok_or_else(|| "no figure".to_string())
    });
    println!(
        "DTW, {n} x {m} steps, {dim} dims, {} pairs x {} repeats (seconds per distance)",
        args.pairs, args.repeats
    );
    println!("  rust exact DTW     {:.5}", rust_exact);
    println!("  rust fastdtw mode  {:.5}", rust_fast);
    match python {
        Ok(p) => println!("  python fastdtw     {p:.5}   -> rust fastdtw mode {:.1}x faster, rust exact {:.1}x faster", p / rust_fast, p / rust_exact),
        Err(err) => println!("  python fastdtw     -   ({err})"),
    }
    println!(
        "EMD (WD), {n} agent points x {emd_m} demo points (random walks), {dim} dims, standardised, {} pairs x {} repeats (seconds per distance)",
        args.pairs, args.repeats
    );
    print_emd(rust_emd, &rust_emd_values, &reply, "");
    if let Some((seconds, values)) = demo_timing {
        let (a, b) = &demo_pairs[0];
        println!(
            "EMD (WD) on door demos, {} x {} states (first pair), {demo_dim} dims, standardised, {} pairs x {} repeats (seconds per distance)",
            a.len() / demo_dim,
            b.len() / demo_dim,
            demo_pairs.len(),
            args.repeats
        );
        print_emd(seconds, &values, &reply, "demo_");
    }
    Ok(ExitCode::SUCCESS)
}

/// Seconds per distance over `repeats` passes, and the distances.
fn time_emd(pairs: &[(Vec<f64>, Vec<f64>)], dim: usize, repeats: usize) -> (f64, Vec<f64>) {
    use himaq_common::metrics::emd;
    let start = std::time::Instant::now();
    let mut values = Vec::new();
    for _ in 0..repeats {
        values = pairs
            .iter()
            .map(|(a, b)| emd(a, b, dim).expect("valid"))
            .collect();
    }
    (
        start.elapsed().as_secs_f64() / (repeats * pairs.len()) as f64,
        values,
    )
}

/// Each of the first `count` door demos' states against the next three demos'
/// states, standardised together as MAQ does before WD.
fn demo_emd_pairs(
    path: &std::path::Path,
    count: usize,
) -> anyhow::Result<Vec<(Vec<f64>, Vec<f64>)>> {
    use himaq_common::demos;
    use himaq_common::metrics::standardize_together;
    let source = demos::locate(Task::Door, Some(path))?;
    let all = demos::load(&source, Task::Door)?;
    anyhow::ensure!(
        all.len() >= 4,
        "{} holds {} demos; the benchmark needs 4",
        path.display(),
        all.len()
    );
    let dim = Task::Door.obs_dim();
    (0..count.min(all.len()))
        .map(|k| {
            let others: Vec<&[f64]> = (1..=3)
                .map(|d| all[(k + d) % all.len()].observations.data.as_slice())
                .collect();
            let (agent, rest) = standardize_together(&all[k].observations.data, &others, dim)?;
            Ok((agent, rest.concat()))
        })
        .collect()
}

/// The Python side's figures for one EMD list (keys prefixed by `prefix`).
fn print_emd(
    rust: f64,
    rust_values: &[f64],
    reply: &Result<serde_json::Value, String>,
    prefix: &str,
) {
    println!("  rust network simplex          {rust:.5}");
    match reply {
        Ok(v) => {
            let figure = |name: &str| v[format!("{prefix}{name}")].as_f64().unwrap_or(f64::NAN);
            let (full, only) = (figure("emd_s"), figure("emd2_only_s"));
            let worst = v[format!("{prefix}emd_values")]
                .as_array()
                .map(|vals| {
                    vals.iter()
                        .zip(rust_values)
                        .map(|(p, r)| ((p.as_f64().unwrap_or(f64::NAN) - r) / r).abs())
                        .fold(0.0, f64::max)
                })
                .unwrap_or(f64::NAN);
            println!(
                "  python ot.dist + ot.emd2      {full:.5}   -> rust {:.1}x faster",
                full / rust
            );
            println!("  python ot.emd2 alone          {only:.5}   -> rust (with its cost matrix) {:.1}x faster", only / rust);
            println!("  largest relative difference of the distances: {worst:.1e}");
        }
        Err(err) => println!("  python ot.emd2     -   ({err})"),
    }
}

fn transport(args: &BenchTransportArgs) -> anyhow::Result<ExitCode> {
    if args.remote {
        let r = crate::bench_remote::run(args.seconds)?;
        match args.json {
            true => println!("{}", serde_json::to_string(&r)?),
            false => crate::bench_remote::print(&r),
        }
        return Ok(ExitCode::SUCCESS);
    }
    let r = crate::bench_transport::run(args.seconds, args.repeats)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!("transport overhead (door, one actor on core 0, learner draining on another thread):");
    println!(
        "  macro steps/s without publishing {:.1}, publishing {:.1}: ratio {:.3} (target >= 0.98)",
        r.macro_steps_per_s_without_publishing, r.macro_steps_per_s_publishing, r.publishing_ratio
    );
    println!(
        "weight broadcast ({} f32 parameters, publish -> swapped into the actor's policy), 1000 samples:",
        r.weights_params
    );
    println!(
        "  p50 {:.0} us, p99 {:.0} us, max {:.0} us (target p99 < 1000 us)",
        r.weights_latency_p50_us, r.weights_latency_p99_us, r.weights_latency_max_us
    );
    println!("scaling (env steps/s, actors as threads pinned to cores 0 and 1):");
    println!(
        "  1 actor {:.0}, 2 actors {:.0}: {:.2}x (target >= 1.8x); 2 actors with the learner training {:.0} ({:.0} updates/s)",
        r.env_steps_per_s_1_actor, r.env_steps_per_s_2_actors, r.scaling_2_over_1, r.env_steps_per_s_2_actors_learner_training, r.learner_updates_per_s
    );
    Ok(ExitCode::SUCCESS)
}

fn codebook(args: &BenchCodebookArgs) -> anyhow::Result<ExitCode> {
    tch::set_num_threads(args.threads as i32);
    let python = reference::torch_python();
    let script = reference::reference_script("bench_codebook.py");
    let with_python = !args.no_python && python.is_file();
    if !args.no_python && !with_python {
        eprintln!("no PyTorch reference at {}: run scripts/setup.sh --with-torch-reference (or set HIMAQ_TORCH_PYTHON)", python.display());
    }
    if !args.json {
        println!("seconds per epoch, door windows {}, batch 32, {} threads, mean of {} epochs after a warm-up", args.windows, args.threads, args.epochs);
        println!(
            "{:<22} {:>9} {:>9} {:>13}",
            "model", "rust", "pytorch", "pytorch/rust"
        );
    }
    let mut rows = Vec::new();
    for (levels, precision) in [
        (2, Precision::Float64),
        (1, Precision::Float64),
        (2, Precision::Float32),
        (1, Precision::Float32),
    ] {
        let cfg = CodebookSection {
            levels,
            precision,
            ..CodebookSection::default()
        };
        let shape = CodebookShape::new(Task::Door.obs_dim(), Task::Door.act_dim(), &cfg);
        let rust = codebook_bench::rust_epoch_seconds(
            &shape,
            args.windows,
            cfg.batch_size,
            args.epochs,
            0,
        );
        let python = with_python
            .then(|| {
                codebook_bench::python_epoch_seconds(
                    &python,
                    &script,
                    &shape,
                    args.windows,
                    cfg.batch_size,
                    args.epochs,
                    args.threads,
                )
            })
            .flatten();
        let row = codebook_bench::CodebookBenchRow {
            levels,
            float64: precision == Precision::Float64,
            threads: args.threads,
            windows: args.windows,
            rust_seconds_per_epoch: rust,
            python_seconds_per_epoch: python,
        };
        if !args.json {
            let name = format!(
                "{} {}",
                if levels == 2 {
                    "HiMAQ (H9 K16 a4)"
                } else {
                    "MAQ (H9 K16)"
                },
                if row.float64 { "f64" } else { "f32" }
            );
            let py = python.map_or("-".into(), |p| format!("{p:.3}"));
            let ratio = python.map_or("-".into(), |p| format!("{:.2}x", p / rust));
            println!("{name:<22} {rust:>9.3} {py:>9} {ratio:>13}");
        }
        rows.push(row);
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "benchmark": "codebook", "rows": rows })
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn env(args: &BenchEnvArgs) -> anyhow::Result<ExitCode> {
    let assets_dir = assets::locate(None)?;
    bench::pin_to_core(args.core);
    if !args.json {
        println!(
            "env steps/s on core {}, {} steps per run, best of {} (Rust); frame_skip 5",
            args.core, args.steps, args.repeats
        );
        println!(
            "{:<9} {:>10} {:>10} {:>10} {:>12} {:>11}",
            "task", "raw", "env", "python", "env/raw", "env/python"
        );
    }
    let mut rows = Vec::new();
    for &task in &args.tasks {
        let row = bench::run(task, &assets_dir, args.steps, args.repeats, !args.no_python)?;
        if !args.json {
            let python = row
                .python_steps_per_s
                .map_or("-".into(), |p| format!("{p:.0}"));
            let vs_python = row
                .python_steps_per_s
                .map_or("-".into(), |p| format!("{:.2}x", row.env_steps_per_s / p));
            println!(
                "{:<9} {:>10.0} {:>10.0} {:>10} {:>11.3}x {:>11}   (env overhead {:+.1}%)",
                task.name(),
                row.raw_steps_per_s,
                row.env_steps_per_s,
                python,
                row.env_steps_per_s / row.raw_steps_per_s,
                vs_python,
                100.0 * row.env_overhead()
            );
        }
        rows.push(row);
    }
    let macro_rate = match &args.codebooks {
        Some(run) => Some(macro_actions(args, &assets_dir, run, &rows)?),
        None => None,
    };
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "benchmark": "env", "steps": args.steps, "rows": rows, "macro_actions": macro_rate })
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The actor's loop under the codebooks' macro actions, next to the env under
/// random actions on the same task.
fn macro_actions(
    args: &BenchEnvArgs,
    assets_dir: &std::path::Path,
    run: &std::path::Path,
    rows: &[bench::EnvBenchRow],
) -> anyhow::Result<serde_json::Value> {
    let (codebook, meta) =
        himaq_common::codebook::MacroVqVae::load(&run.join("checkpoints"), tch::Device::Cpu)
            .with_context(|| format!("{} is not a pretraining run", run.display()))?;
    let task: Task = meta
        .task
        .parse()
        .map_err(|_| anyhow::anyhow!("{}: unknown task {}", run.display(), meta.task))?;
    tch::set_num_threads(1);
    let rate = bench::macro_action_rate(task, assets_dir, codebook, args.steps, args.repeats)?;
    let random = rows
        .iter()
        .find(|r| r.task == task)
        .map(|r| r.env_steps_per_s);
    if !args.json {
        println!(
            "{:<9} {:>10.0} env steps/s in the actor's loop under macro actions (random codes, H {}){}",
            task.name(),
            rate,
            meta.horizon,
            random.map_or(String::new(), |r| format!(", {:.2}x the env under random actions", rate / r))
        );
    }
    Ok(
        serde_json::json!({ "task": task.name(), "env_steps_per_s": rate, "horizon": meta.horizon, "vs_random_actions": random.map(|r| rate / r) }),
    )
}
