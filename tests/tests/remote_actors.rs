//! Actors on another host, with real processes, MuJoCo, iceoryx2 and Zenoh: two
//! "hosts" on this machine, each with its own iceoryx2 prefix (so no shared
//! memory is shared), joined over Zenoh on the loopback address. A learner with
//! one local actor accepts one remote actor; peers without the credentials, or
//! naming another run, are refused.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use himaq_tests::{binary, door_demos, pretrain_small};
use serde_json::Value;

/// A process stopped (SIGINT, then SIGKILL) when the test ends, also on a
/// failed assertion.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            // SAFETY: our own child.
            unsafe { libc::kill(self.0.id() as i32, libc::SIGINT) };
            let deadline = Instant::now() + Duration::from_secs(20);
            while self.0.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// `himaq` as a process of "host" `host` (its own iceoryx2 prefix).
fn on_host(host: &str) -> Command {
    let mut command = binary("himaq");
    command.env(
        "HIMAQ_IPC_PREFIX",
        format!("iox2_t{}{host}_", std::process::id()),
    );
    command
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn wait_exit(child: &mut Child, timeout: Duration, log: &Path) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(
            start.elapsed() < timeout,
            "process did not exit in {timeout:?}; its log:\n{}",
            read(log)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

fn spawn_logged(mut command: Command, log: &Path) -> Guard {
    Guard(
        command
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap(),
    )
}

fn actor_host(endpoint: &str, run_id: &str, secret: Option<&Path>, out: &Path) -> Command {
    let mut command = on_host("b");
    command.args([
        "actors",
        "--connect",
        endpoint,
        "--run",
        run_id,
        "--actors",
        "1",
        "--host",
        "hostb",
        "--connect-timeout-s",
        "5",
    ]);
    command.arg("--out").arg(out);
    if let Some(secret) = secret {
        command.arg("--secret-file").arg(secret);
    }
    command
}

fn secret_file(path: &Path, line: &str) {
    std::fs::write(path, line).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

#[test]
fn a_remote_actor_trains_beside_a_local_one() {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 1);
    let secret = tmp.path().join("secret");
    secret_file(&secret, "hostb:correct-horse-battery\n");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());

    // Host a: the learner and one local actor, listening.
    let run = tmp.path().join("run");
    let learner_log = tmp.path().join("learner.log");
    let mut learner = on_host("a");
    learner
        .args([
            "train", "--actors", "1", "--steps", "1000000", "--listen", &endpoint,
        ])
        .arg("--pretrained")
        .arg(&pretrained)
        .arg("--out")
        .arg(&run)
        .args([
            "--set",
            &format!("cluster.secret_file={:?}", secret.display().to_string()),
        ])
        .args([
            "--set",
            "log.interval_s=0.5",
            "--set",
            "train.warmup_decisions=50",
        ])
        .args([
            "--set",
            "runtime.publish_weights_every=20",
            "--set",
            "train.hidden_dim=64",
        ])
        .args([
            "--set",
            "sac.batch_size=32",
            "--set",
            "train.eval_every_decisions=100000",
        ]);
    let mut learner = spawn_logged(learner, &learner_log);
    let started = Instant::now();
    let run_id = loop {
        let runtime: Option<Value> = std::fs::read_to_string(run.join("runtime.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if let Some(id) = runtime.and_then(|r| r["run_id"].as_str().map(String::from)) {
            break id;
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no runtime.json; log:\n{}",
            read(&learner_log)
        );
        std::thread::sleep(Duration::from_millis(100));
    };

    // Host b, with the credentials: one remote actor joins the run.
    let remote = tmp.path().join("remote");
    let remote_log = tmp.path().join("remote.log");
    let mut actors = spawn_logged(
        actor_host(&endpoint, &run_id, Some(&secret), &remote),
        &remote_log,
    );
    let bridged = || -> u64 {
        std::fs::read_to_string(run.join("bridge.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|b| b["transitions"].as_u64())
            .unwrap_or(0)
    };
    let started = Instant::now();
    while bridged() < 200 {
        assert!(
            started.elapsed() < Duration::from_secs(180),
            "no remote transitions; actor host log:\n{}\nlearner log:\n{}",
            read(&remote_log),
            read(&learner_log)
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // Other peers, refused while the run goes on: no credentials, a wrong password,
    // another run's id.
    let wrong = tmp.path().join("wrong");
    secret_file(&wrong, "hostb:wrong\n");
    for (what, secret, id, says) in [
        ("no credentials", None, run_id.as_str(), "Unable to connect"),
        (
            "a wrong password",
            Some(wrong.as_path()),
            run_id.as_str(),
            "Unable to connect",
        ),
        (
            "another run",
            Some(secret.as_path()),
            "otherrun",
            "no learner of run otherrun answered",
        ),
    ] {
        let log = tmp.path().join("refused.log");
        let mut refused = spawn_logged(
            actor_host(&endpoint, id, secret, &tmp.path().join("refused")),
            &log,
        );
        let status = wait_exit(&mut refused.0, Duration::from_secs(60), &log);
        assert!(!status.success(), "{what}: joined\n{}", read(&log));
        assert!(read(&log).contains(says), "{what}: {}", read(&log));
        eprintln!("{what}: refused as expected");
    }
    assert!(
        learner.0.try_wait().unwrap().is_none(),
        "the run ended early"
    );

    // Ctrl-C on the learner host ends the run; host b hears of it, stops its
    // actor and exits cleanly.
    // SAFETY: our own child.
    unsafe { libc::kill(learner.0.id() as i32, libc::SIGINT) };
    let status = wait_exit(&mut learner.0, Duration::from_secs(120), &learner_log);
    assert!(
        status.success(),
        "learner host failed:\n{}",
        read(&learner_log)
    );
    let status = wait_exit(&mut actors.0, Duration::from_secs(60), &remote_log);
    assert!(
        status.success(),
        "actor host failed:\n{}",
        read(&remote_log)
    );
    assert!(
        read(&remote_log).contains("the learner host ended the run"),
        "{}",
        read(&remote_log)
    );

    let metrics: Value = serde_json::from_str(
        read(&run.join("metrics.jsonl"))
            .lines()
            .last()
            .expect("metrics"),
    )
    .unwrap();
    assert_eq!(metrics["corrupt_transitions"], 0, "{metrics}");
    assert_eq!(metrics["order_violations"], 0, "{metrics}");
    for actor in ["0", "1"] {
        let sent = metrics["transitions_per_actor"][actor]
            .as_u64()
            .unwrap_or(0);
        assert!(sent > 0, "actor {actor} was not learnt from: {metrics}");
    }
    let bridge: Value = serde_json::from_str(&read(&run.join("bridge.json"))).unwrap();
    assert!(bridge["transitions"].as_u64().unwrap() > 0, "{bridge}");
    for dropped in [
        "dropped_malformed",
        "dropped_unknown_actor",
        "dropped_wrong_run",
        "dropped_after_gap",
    ] {
        assert_eq!(bridge[dropped], 0, "{dropped}: {bridge}");
    }
    assert_eq!(bridge["hosts"][0]["host"], "hostb", "{bridge}");
    assert_eq!(bridge["hosts"][0]["first_actor_id"], 1, "{bridge}");
    assert!(
        !read(&learner_log).contains("correct-horse-battery")
            && !read(&remote_log).contains("correct-horse-battery"),
        "the password reached a log"
    );
}
