//! `himaq doctor`: one line per dependency, a fix for each failure.

use std::path::Path;
use std::process::ExitCode;
use std::time::Duration;

use himaq_actor::{assets, mujoco};
use himaq_common::{demos, torch_runtime, Task};
use serde::Serialize;

use crate::cli::DoctorArgs;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
enum Status {
    Ok,
    Warn,
    Fail,
}

#[derive(Debug, Serialize)]
struct Check {
    name: &'static str,
    status: Status,
    detail: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    fix: Option<String>,
}

impl Check {
    fn ok(name: &'static str, detail: impl Into<String>) -> Self {
        Self {
            name,
            status: Status::Ok,
            detail: detail.into(),
            fix: None,
        }
    }
    fn problem(
        name: &'static str,
        status: Status,
        detail: impl Into<String>,
        fix: impl Into<String>,
    ) -> Self {
        Self {
            name,
            status,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
}

/// Set-up installs every native dependency; it is the fix for most failures.
const SETUP_FIX: &str =
    "run scripts/setup.sh (it installs libtorch, MuJoCo and the Adroit models into $HIMAQ_CACHE)";
/// Below this much free /dev/shm, iceoryx2's segments for many actors do not fit.
const SHM_MIN_FREE_BYTES: u64 = 512 << 20;

pub fn run(args: &DoctorArgs) -> anyhow::Result<ExitCode> {
    let assets_dir = assets::locate(None);
    let checks = vec![
        check_libtorch(),
        check_cuda(),
        check_assets(&assets_dir),
        check_mujoco(&assets_dir),
        check_iceoryx2(),
        check_shm(Path::new("/dev/shm")),
        check_demos(args.demos.as_deref()),
        check_rendering(&assets_dir),
    ];
    let mut checks = checks;
    if args.listen.is_some() || args.connect.is_some() || args.secret_file.is_some() {
        checks.push(check_cluster(args));
    }
    let failed = checks.iter().any(|check| check.status == Status::Fail);
    if args.json {
        println!("{}", serde_json::json!({ "ok": !failed, "checks": checks }));
    } else {
        for check in &checks {
            let mark = match check.status {
                Status::Ok => "ok  ",
                Status::Warn => "warn",
                Status::Fail => "FAIL",
            };
            println!("{mark} {:<9} {}", check.name, check.detail);
            if let Some(fix) = &check.fix {
                println!("     {:<9} fix: {fix}", "");
            }
        }
        println!(
            "{}",
            if failed {
                "doctor: some checks failed"
            } else {
                "doctor: all checks passed"
            }
        );
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn check_libtorch() -> Check {
    match std::panic::catch_unwind(|| torch_runtime::smoke_test(tch::Device::Cpu)) {
        Ok(Ok(report)) => Check::ok(
            "libtorch",
            format!(
                "{} {} route ({} threads, {} CUDA devices), forward/backward/Adam step ok (loss {:.3} -> {:.3})",
                torch_runtime::LIBTORCH_VERSION,
                torch_runtime::TORCH_ROUTE,
                report.threads,
                report.cuda_devices,
                report.loss_before,
                report.loss_after
            ),
        ),
        Ok(Err(message)) => Check::problem("libtorch", Status::Fail, message, SETUP_FIX),
        Err(_) => Check::problem("libtorch", Status::Fail, "libtorch panicked during a training step", SETUP_FIX),
    }
}

/// What `run.device = "cuda"` would get: the route, the driver and card, and a
/// training step on the card where there is one.
fn check_cuda() -> Check {
    const SWITCH: &str = "run scripts/setup.sh --cuda, then build again (the CPU route stays in the cache: --cpu switches back)";
    let gpu = torch_runtime::gpu_facts();
    let card = |facts: &torch_runtime::GpuFacts| {
        format!(
            "{} ({} MiB, driver {})",
            facts.name, facts.memory_mib, facts.driver
        )
    };
    match (torch_runtime::TORCH_ROUTE, &gpu) {
        ("cpu", Ok(facts)) => Check::problem(
            "cuda",
            Status::Warn,
            format!(
                "{} is here but this build links the CPU route: run.device = \"cuda\" fails",
                card(facts)
            ),
            SWITCH,
        ),
        ("cpu", Err(why)) => Check::ok(
            "cuda",
            format!("CPU route, no GPU wanted ({why}); run.device = \"cuda\" would fail"),
        ),
        (_, _) if tch::Cuda::is_available() => {
            let step = std::panic::catch_unwind(|| torch_runtime::smoke_test(tch::Device::Cuda(0)));
            let facts = gpu.as_ref().map_or_else(|why| why.clone(), card);
            match step {
                Ok(Ok(report)) => Check::ok(
                    "cuda",
                    format!(
                        "CUDA route, {} device(s), cuDNN {}: {facts}; a training step on cuda:0 ok (loss {:.3} -> {:.3})",
                        tch::Cuda::device_count(),
                        if tch::Cuda::cudnn_is_available() { "yes" } else { "no" },
                        report.loss_before,
                        report.loss_after
                    ),
                ),
                Ok(Err(message)) => Check::problem("cuda", Status::Fail, format!("{facts}: {message}"), SETUP_FIX),
                Err(_) => Check::problem("cuda", Status::Fail, format!("{facts}: libtorch panicked during a training step on cuda:0"), SETUP_FIX),
            }
        }
        (_, Ok(facts)) => Check::problem(
            "cuda",
            Status::Fail,
            format!("CUDA route and {} but libtorch sees no CUDA device", card(facts)),
            "check that the driver supports CUDA 13 (nvidia-smi's 'CUDA Version'), or run scripts/setup.sh --cpu",
        ),
        (_, Err(why)) => Check::problem(
            "cuda",
            Status::Warn,
            format!("CUDA route but no GPU ({why}): run.device = \"cuda\" fails, \"auto\" uses the CPU"),
            "on a machine without a GPU, run scripts/setup.sh --cpu and build again",
        ),
    }
}

fn check_assets(dir: &Result<std::path::PathBuf, assets::AssetsError>) -> Check {
    match dir {
        Ok(dir) => Check::ok(
            "assets",
            format!(
                "{} (door, hammer, pen, relocate models and meshes)",
                dir.display()
            ),
        ),
        Err(err) => Check::problem("assets", Status::Fail, err.to_string(), SETUP_FIX),
    }
}

fn check_mujoco(assets_dir: &Result<std::path::PathBuf, assets::AssetsError>) -> Check {
    let version = match mujoco::check_version() {
        Ok(version) => version,
        Err(err) => return Check::problem("mujoco", Status::Fail, err.to_string(), SETUP_FIX),
    };
    let Ok(dir) = assets_dir else {
        return Check::problem(
            "mujoco",
            Status::Fail,
            format!("{version}, but no Adroit models to load"),
            SETUP_FIX,
        );
    };
    let mut loaded = Vec::new();
    for task in Task::ALL {
        match mujoco::Model::from_xml(&dir.join(task.model_file())) {
            Ok(model) => loaded.push(format!("{task} (nq {}, nu {})", model.nq(), model.nu())),
            Err(err) => return Check::problem("mujoco", Status::Fail, err.to_string(), SETUP_FIX),
        }
    }
    Check::ok("mujoco", format!("{version}; loaded {}", loaded.join(", ")))
}

/// Offscreen rendering (`himaq render`): an EGL context, a door frame, and
/// ffmpeg to encode it. Training does not need it, so a failure only warns.
fn check_rendering(assets_dir: &Result<std::path::PathBuf, assets::AssetsError>) -> Check {
    const FIX: &str = "run scripts/setup.sh (it installs Debian's libegl1, libegl-mesa0, libgl1-mesa-dri and ffmpeg)";
    let Ok(dir) = assets_dir else {
        return Check::problem(
            "render",
            Status::Warn,
            "no Adroit models to render",
            SETUP_FIX,
        );
    };
    let frame = (|| -> anyhow::Result<(String, f64)> {
        let mut env = himaq_actor::env::AdroitEnv::new(Task::Door, dir)?;
        env.reset(Some(0));
        let model = env.simulation_mut().model_mut();
        let mut renderer = mujoco::render::Renderer::new(model, "vil_camera", 64, 48)?;
        let started = std::time::Instant::now();
        renderer.render(env.simulation_mut(), "");
        Ok((renderer.gl_renderer(), started.elapsed().as_secs_f64()))
    })();
    let (gl, seconds) = match frame {
        Ok(done) => done,
        Err(err) => {
            return Check::problem(
                "render",
                Status::Warn,
                himaq_common::logging::error_chain(err.chain()),
                FIX,
            )
        }
    };
    let ffmpeg = std::process::Command::new("ffmpeg")
        .arg("-version")
        .output();
    match ffmpeg {
        Ok(out) if out.status.success() => {
            let version = String::from_utf8_lossy(&out.stdout);
            let version = version.lines().next().unwrap_or("ffmpeg").to_string();
            Check::ok(
                "render",
                format!(
                    "EGL on {gl}, a first door frame in {:.0} ms; {version}",
                    seconds * 1e3
                ),
            )
        }
        _ => Check::problem(
            "render",
            Status::Warn,
            format!("EGL on {gl}, but no ffmpeg to write videos"),
            FIX,
        ),
    }
}

fn check_iceoryx2() -> Check {
    match iceoryx2_round_trip() {
        Ok(elapsed) => Check::ok(
            "iceoryx2",
            format!("publish/subscribe round trip between two nodes in {:.0} us, cleaned up", elapsed.as_secs_f64() * 1e6),
        ),
        Err(err) => Check::problem(
            "iceoryx2",
            Status::Fail,
            format!("round trip failed: {err}"),
            "check that /dev/shm and /tmp/iceoryx2 are writable by this user, and that no stale run holds them",
        ),
    }
}

/// "HIMAQ" in ASCII: the value the round trip sends.
const DOCTOR_PROBE: u64 = 0x0048_494d_4151;

fn iceoryx2_round_trip() -> Result<Duration, Box<dyn std::error::Error>> {
    use iceoryx2::prelude::*;
    // iceoryx2 notes on its console that it runs on default settings; only its
    // errors matter here (IOX2_LOG_LEVEL still wins).
    set_log_level_from_env_or(LogLevel::Error);
    let make_node = || {
        NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
    };
    let (sender, receiver) = (make_node()?, make_node()?);
    let name = format!("himaq/doctor/{}", std::process::id());
    let name: ServiceName = name.as_str().try_into()?;
    let pub_service = sender
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .open_or_create()?;
    let sub_service = receiver
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .open()?;
    let publisher = pub_service.publisher_builder().create()?;
    let subscriber = sub_service.subscriber_builder().create()?;
    let started = std::time::Instant::now();
    publisher.send_copy(DOCTOR_PROBE)?;
    loop {
        if let Some(sample) = subscriber.receive()? {
            if *sample != DOCTOR_PROBE {
                return Err(format!("received {} instead of the sent value", *sample).into());
            }
            return Ok(started.elapsed());
        }
        if started.elapsed() > Duration::from_secs(2) {
            return Err("nothing received within 2 s".into());
        }
        std::thread::yield_now();
    }
}

fn check_shm(path: &Path) -> Check {
    match free_bytes(path) {
        Ok(free) if free >= SHM_MIN_FREE_BYTES => {
            Check::ok("shm", format!("{} has {:.1} GiB free", path.display(), free as f64 / (1u64 << 30) as f64))
        }
        Ok(free) => Check::problem(
            "shm",
            Status::Fail,
            format!("{} has only {} MiB free", path.display(), free >> 20),
            "enlarge /dev/shm (e.g. mount -o remount,size=2G /dev/shm, or docker run --shm-size=2g)",
        ),
        Err(err) => Check::problem("shm", Status::Fail, format!("cannot stat {}: {err}", path.display()), "mount a tmpfs at /dev/shm"),
    }
}

fn free_bytes(path: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c_path = std::ffi::CString::new(path.as_os_str().as_bytes())?;
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: c_path is a valid NUL-terminated string and stat a valid out-pointer.
    if unsafe { libc::statvfs(c_path.as_ptr(), &mut stat) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(stat.f_bavail as u64 * stat.f_frsize as u64)
}

fn check_demos(explicit: Option<&Path>) -> Check {
    let mut found = Vec::new();
    let mut missing = Vec::new();
    for task in Task::ALL {
        match demos::locate(task, explicit) {
            Ok(source) => found.push(format!(
                "{task}: {} ({})",
                source.path.display(),
                source.format
            )),
            Err(demos::LocateDemosError::NotFound { .. }) => missing.push(task.name()),
            Err(err) => {
                return Check::problem(
                    "demos",
                    Status::Fail,
                    err.to_string(),
                    "pass an existing file or folder with --demos / HIMAQ_DEMOS",
                )
            }
        }
    }
    if missing.is_empty() {
        return Check::ok("demos", found.join("; "));
    }
    let detail = if found.is_empty() {
        format!("none found for {}", missing.join(", "))
    } else {
        format!("{}; none for {}", found.join("; "), missing.join(", "))
    };
    // Missing demos only stop pretraining on that task, so this is a warning.
    Check::problem(
        "demos",
        Status::Warn,
        detail,
        format!(
            "record expert demonstrations with `himaq demos record --task <task>` (DAPG's shipped policies), or get <task>-v0_demos.pickle from hand_dapg (dapg/demonstrations/) or D4RL's <task>-human-v1.hdf5 and put it in {}, or set HIMAQ_DEMOS",
            demos::default_dir().display()
        ),
    )
}

/// The credentials file, then the endpoint: listened on (a learner host) or
/// reached and accepted (an actor host).
fn check_cluster(args: &DoctorArgs) -> Check {
    const NAME: &str = "cluster";
    let credentials = match args.secret_file.as_deref().map(himaq_bridge::secret::read) {
        None => None,
        Some(Ok(entries)) => Some(entries),
        Some(Err(err)) => {
            return Check::problem(
                NAME,
                Status::Fail,
                err.to_string(),
                "one user:password line per peer, chmod 600",
            );
        }
    };
    let users = credentials.as_ref().map_or(0, Vec::len);
    if let Some(endpoint) = &args.listen {
        if credentials.is_none() && args.tls.tls_ca.is_none() {
            return Check::problem(NAME, Status::Fail, "a listening learner needs --secret-file (or --tls-ca for mutual TLS)", "give the file of user:password lines its peers present (or set cluster.allow_unauthenticated on a trusted network)");
        }
        return match himaq_bridge::link::probe_listen(endpoint, args.secret_file.as_deref(), &args.tls.files()) {
            Ok(()) => Check::ok(NAME, format!("can listen on {endpoint}; {users} user(s) may join")),
            Err(err) => Check::problem(NAME, Status::Fail, err.to_string(), "free the port or pick another, and open it (TCP) in the firewall for the actor hosts"),
        };
    }
    if let Some(endpoint) = &args.connect {
        let presented = credentials.as_ref().and_then(|c| c.first());
        return match himaq_bridge::link::probe_connect(endpoint, presented, &args.tls.files(), Duration::from_secs(5)) {
            Ok(()) => Check::ok(NAME, format!("reached {endpoint} and was accepted")),
            Err(err) => Check::problem(NAME, Status::Fail, err.to_string(), "start `himaq train --listen` there, open its port, and use a user:password line of its cluster.secret_file"),
        };
    }
    Check::ok(
        NAME,
        format!("credentials file well-formed and private ({users} user(s))"),
    )
}
