//! Actors on another host, with real processes, MuJoCo, iceoryx2 and Zenoh: two
//! "hosts" on this machine, each with its own iceoryx2 prefix (so no shared
//! memory is shared), joined over Zenoh on the loopback address. A learner with
//! one local actor accepts one remote actor; peers without the credentials, or
//! naming another run, are refused; the link is cut and restored through a
//! proxy this test owns; the actor host is killed with `kill -9`.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use himaq_tests::{binary, door_demos, pids_of, pretrain_small, StopOnDrop};
use serde_json::Value;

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
    himaq_tests::wait_exit_or(child, timeout, || format!("its log:\n{}", read(log)))
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

fn spawn_logged(mut command: Command, log: &Path) -> StopOnDrop {
    StopOnDrop(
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

/// A learner host (host a: the learner and one local actor) listening on
/// `endpoint` with `secret`, and what a test needs of it.
struct LearnerHost {
    guard: StopOnDrop,
    run: PathBuf,
    log: PathBuf,
    run_id: String,
}

impl LearnerHost {
    fn start(tmp: &Path, pretrained: &Path, endpoint: &str, secret: &Path) -> Self {
        Self::start_with(tmp, pretrained, endpoint, secret, &[])
    }

    /// [`Self::start`] with more `--set KEY=VALUE`s.
    fn start_with(
        tmp: &Path,
        pretrained: &Path,
        endpoint: &str,
        secret: &Path,
        sets: &[String],
    ) -> Self {
        let run = tmp.join("run");
        let log = tmp.join("learner.log");
        let mut command = on_host("a");
        command
            .args([
                "train", "--actors", "1", "--steps", "1000000", "--listen", endpoint,
            ])
            .arg("--pretrained")
            .arg(pretrained)
            .arg("--out")
            .arg(&run)
            .arg("--secret-file")
            .arg(secret);
        for set in [
            "log.interval_s=0.5",
            "train.warmup_decisions=50",
            "runtime.publish_weights_every=20",
            "train.hidden_dim=64",
            "sac.batch_size=32",
            "train.eval_every_decisions=100000",
            "cluster.host_timeout_ms=2000",
        ] {
            command.args(["--set", set]);
        }
        for set in sets {
            command.args(["--set", set]);
        }
        let guard = spawn_logged(command, &log);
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
                read(&log)
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        Self {
            guard,
            run,
            log,
            run_id,
        }
    }

    fn bridge(&self) -> Value {
        std::fs::read_to_string(self.run.join("bridge.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(Value::Null)
    }

    fn metrics(&self) -> Value {
        read(&self.run.join("metrics.jsonl"))
            .lines()
            .last()
            .and_then(|l| serde_json::from_str(l).ok())
            .unwrap_or(Value::Null)
    }

    /// Waits until `done` holds of the bridge's stats and the learner's log,
    /// failing with both hosts' logs.
    fn wait_for(&self, what: &str, other_log: &Path, done: impl Fn(&Value, &str) -> bool) {
        let started = Instant::now();
        while !done(&self.bridge(), &read(&self.log)) {
            assert!(
                started.elapsed() < Duration::from_secs(180),
                "timed out waiting for {what}; bridge {}\nactor host log:\n{}\nlearner log:\n{}",
                self.bridge(),
                read(other_log),
                read(&self.log)
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Ctrl-C: the run ends cleanly.
    fn stop(&mut self) {
        assert!(
            self.guard.0.try_wait().unwrap().is_none(),
            "the run ended early:\n{}",
            read(&self.log)
        );
        // SAFETY: our own child.
        unsafe { libc::kill(self.guard.0.id() as i32, libc::SIGINT) };
        let status = wait_exit(&mut self.guard.0, Duration::from_secs(120), &self.log);
        assert!(
            status.success(),
            "learner host failed:\n{}",
            read(&self.log)
        );
    }

    /// Intact, ordered transitions from the local actor and the remote one.
    fn check_clean_stream(&self) {
        let metrics = self.metrics();
        assert_eq!(metrics["corrupt_transitions"], 0, "{metrics}");
        assert_eq!(metrics["order_violations"], 0, "{metrics}");
        for actor in ["0", "1"] {
            let sent = metrics["transitions_per_actor"][actor]
                .as_u64()
                .unwrap_or(0);
            assert!(sent > 0, "actor {actor} was not learnt from: {metrics}");
        }
        let bridge = self.bridge();
        assert_eq!(bridge["hosts"][0]["host"], "hostb", "{bridge}");
        assert_eq!(bridge["hosts"][0]["first_actor_id"], 1, "{bridge}");
    }
}

fn bridged(bridge: &Value) -> u64 {
    bridge["transitions"].as_u64().unwrap_or(0)
}

/// The runs of this file share the two cores: one at a time.
static ONE_RUN: Mutex<()> = Mutex::new(());

fn setup() -> (tempfile::TempDir, PathBuf, PathBuf, String) {
    let demos = door_demos();
    let tmp = tempfile::tempdir().unwrap();
    let pretrained = tmp.path().join("pretrain");
    pretrain_small(&demos, &pretrained, 2, 1, 1);
    let secret = tmp.path().join("secret");
    secret_file(&secret, "hostb:correct-horse-battery\n");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    (tmp, pretrained, secret, endpoint)
}

#[test]
fn a_remote_actor_trains_beside_a_local_one() {
    let _one = ONE_RUN.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, pretrained, secret, endpoint) = setup();
    let mut learner = LearnerHost::start(tmp.path(), &pretrained, &endpoint, &secret);

    // Host b, with the credentials: one remote actor joins the run.
    let remote_log = tmp.path().join("remote.log");
    let mut actors = spawn_logged(
        actor_host(
            &endpoint,
            &learner.run_id,
            Some(&secret),
            &tmp.path().join("remote"),
        ),
        &remote_log,
    );
    learner.wait_for("remote transitions", &remote_log, |b, _| bridged(b) >= 200);

    // Other peers, refused while the run goes on: no credentials, a wrong
    // password, another run's id.
    let wrong = tmp.path().join("wrong");
    secret_file(&wrong, "hostb:wrong\n");
    let run_id = learner.run_id.clone();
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

    for dropped in [
        "dropped_malformed",
        "dropped_unknown_actor",
        "dropped_wrong_run",
    ] {
        assert_eq!(
            learner.bridge()[dropped],
            0,
            "{dropped}: {}",
            learner.bridge()
        );
    }
    send_what_no_actor_host_would(&endpoint, &secret, &learner.run_id, &pretrained);
    learner.wait_for("the bad messages counted", &remote_log, |b, _| {
        b["dropped_malformed"].as_u64() >= Some(3)
            && b["dropped_unknown_actor"].as_u64() >= Some(1)
            && b["dropped_wrong_run"].as_u64() >= Some(1)
    });

    // Ctrl-C on the learner host ends the run; host b hears of it, stops its
    // actor and exits cleanly.
    learner.stop();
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
    learner.check_clean_stream();
    assert_eq!(
        learner.bridge()["dropped_after_gap"],
        0,
        "{}",
        learner.bridge()
    );
    assert!(
        !read(&learner.log).contains("correct-horse-battery")
            && !read(&remote_log).contains("correct-horse-battery"),
        "the password reached a log"
    );
}

/// An authenticated peer that sends the learner host junk, a transition that
/// fails its checksum, one from an actor id no host holds, one under another
/// run's key, and a junk heartbeat: each dropped and counted, none trained on
/// (the learner's own counters stay at zero corrupt).
fn send_what_no_actor_host_would(endpoint: &str, secret: &Path, run_id: &str, pretrained: &Path) {
    use himaq_common::messages::{EpisodeId, Transition, TransitionFlags};
    use zenoh::Wait;
    let horizon = himaq_common::codebook::CodebookMeta::read(&pretrained.join("checkpoints"))
        .unwrap()
        .shape()
        .horizon;
    let transition = |actor: u32| {
        let t = Transition {
            actor_id: actor,
            episode_id: EpisodeId::new(actor, 0, 0).0,
            step: 0,
            code: 0,
            policy_version: 0,
            reward: 0.0,
            flags: TransitionFlags::default(),
            executed: horizon as u32,
            horizon: horizon as u32,
            state: vec![0.0; 39],
            next_state: vec![0.0; 39],
            actions: vec![0.0; horizon * 28],
        };
        let mut bytes = vec![0; Transition::wire_len(39, horizon, 28)];
        t.encode_into(&mut bytes);
        bytes
    };
    let credentials = himaq_bridge::secret::read_one(secret).unwrap();
    let session = himaq_bridge::link::connect(
        endpoint,
        Some(&credentials),
        &Default::default(),
        Duration::from_secs(10),
    )
    .unwrap();
    let keys = himaq_bridge::keys::Keys::new(run_id).unwrap();
    let mut corrupt = transition(1);
    corrupt[60] ^= 0x10;
    for (key, bytes) in [
        (keys.transitions.clone(), b"not a transition".to_vec()),
        (keys.transitions.clone(), corrupt),
        (keys.transitions.clone(), transition(99)),
        ("himaq/otherrun/transitions".to_string(), transition(1)),
        (keys.health.clone(), b"{not json".to_vec()),
    ] {
        session.put(&key, bytes).wait().unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    session.close().wait().unwrap();
}

/// A TCP relay between the actor host and the learner host that the test can
/// slow down (each chunk held for a delay: a long, narrow link) and cut (every
/// connection closed, new ones refused) and restore: a link that drops and
/// comes back. (`tc netem` would shape a real interface, but the kernels these
/// tests run on may lack it; TCP turns loss into delay anyway.)
struct Relay {
    port: u16,
    open: Arc<AtomicBool>,
    delay_ms: Arc<AtomicU64>,
    links: Arc<Mutex<Vec<std::net::TcpStream>>>,
}

/// Copies `from` into `into`, holding each chunk for the relay's delay.
fn relay_copy(mut from: std::net::TcpStream, mut into: std::net::TcpStream, delay_ms: &AtomicU64) {
    use std::io::{Read, Write};
    let mut buf = vec![0; 64 << 10];
    while let Ok(n) = from.read(&mut buf) {
        if n == 0 {
            break;
        }
        let delay = delay_ms.load(Ordering::SeqCst);
        if delay > 0 {
            std::thread::sleep(Duration::from_millis(delay));
        }
        if into.write_all(&buf[..n]).is_err() {
            break;
        }
    }
    let _ = into.shutdown(std::net::Shutdown::Both);
}

impl Relay {
    fn start(to: u16) -> Self {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let open = Arc::new(AtomicBool::new(true));
        let delay_ms = Arc::new(AtomicU64::new(0));
        let links = Arc::new(Mutex::new(Vec::new()));
        let (accept_open, accept_links, accept_delay) =
            (open.clone(), links.clone(), delay_ms.clone());
        std::thread::spawn(move || {
            for incoming in listener.incoming().flatten() {
                if !accept_open.load(Ordering::SeqCst) {
                    continue; // dropped: the peer sees its connection closed
                }
                let Ok(outgoing) = std::net::TcpStream::connect(("127.0.0.1", to)) else {
                    continue;
                };
                let mut links = accept_links.lock().unwrap();
                links.push(incoming.try_clone().unwrap());
                links.push(outgoing.try_clone().unwrap());
                for (from, into) in [
                    (incoming.try_clone().unwrap(), outgoing.try_clone().unwrap()),
                    (outgoing, incoming),
                ] {
                    let delay = accept_delay.clone();
                    std::thread::spawn(move || relay_copy(from, into, &delay));
                }
            }
        });
        Self {
            port,
            open,
            delay_ms,
            links,
        }
    }

    fn slow_down(&self, delay: Duration) {
        self.delay_ms
            .store(delay.as_millis() as u64, Ordering::SeqCst);
    }

    fn cut(&self) {
        self.open.store(false, Ordering::SeqCst);
        for link in self.links.lock().unwrap().drain(..) {
            let _ = link.shutdown(std::net::Shutdown::Both);
        }
    }

    fn restore(&self) {
        self.open.store(true, Ordering::SeqCst);
    }
}

#[test]
fn the_link_drops_and_comes_back_then_the_actor_host_is_killed() {
    let _one = ONE_RUN.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, pretrained, secret, endpoint) = setup();
    let mut learner = LearnerHost::start(tmp.path(), &pretrained, &endpoint, &secret);
    let port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
    let relay = Relay::start(port);
    let remote_log = tmp.path().join("remote.log");
    let mut actors = spawn_logged(
        actor_host(
            &format!("tcp/127.0.0.1:{}", relay.port),
            &learner.run_id,
            Some(&secret),
            &tmp.path().join("remote"),
        ),
        &remote_log,
    );
    learner.wait_for("remote transitions", &remote_log, |b, _| bridged(b) >= 200);

    // The learner takes nothing for 8 s (SIGSTOP: as a long checkpoint would):
    // backpressure reaches host b across the link, which holds (Zenoh's
    // default would close a link blocked for 5 s), and nothing is lost.
    let learner_pid = pids_of(&format!(
        "himaq-learner --run-dir {}",
        learner.run.display()
    ));
    assert_eq!(learner_pid.len(), 1, "{learner_pid:?}");
    let before = bridged(&learner.bridge());
    // SAFETY: a pid of our own child's child.
    unsafe { libc::kill(learner_pid[0], libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(8));
    // SAFETY: as above.
    unsafe { libc::kill(learner_pid[0], libc::SIGCONT) };
    learner.wait_for("transitions after the pause", &remote_log, |b, _| {
        bridged(b) > before + 300
    });
    let bridge = learner.bridge();
    assert_eq!(bridge["dropped_after_gap"], 0, "{bridge}");
    assert_eq!(bridge["lost_in_flight"], 0, "{bridge}");
    assert!(
        !read(&remote_log).contains("lost the learner host"),
        "{}",
        read(&remote_log)
    );

    // A slow link (every chunk held 30 ms each way): transitions still come in
    // order, none lost, and the remote actor acts with broadcast weights.
    relay.slow_down(Duration::from_millis(30));
    let before = bridged(&learner.bridge());
    learner.wait_for("transitions over a slow link", &remote_log, |b, _| {
        bridged(b) > before + 300
    });
    let remote_policy = |m: &Value| m["policy_version_per_actor"]["1"].as_u64().unwrap_or(0);
    learner.wait_for(
        "the remote actor on broadcast weights",
        &remote_log,
        |_, _| remote_policy(&learner.metrics()) > 0,
    );
    assert_eq!(
        learner.bridge()["dropped_after_gap"],
        0,
        "{}",
        learner.bridge()
    );
    relay.slow_down(Duration::ZERO);

    // The link drops for 4 s: the learner host reports host b silent and
    // trains on; the Zenoh client reconnects once the link is back.
    relay.cut();
    learner.wait_for("host b reported silent", &remote_log, |_, log| {
        log.contains("actor host silent")
    });
    let before = bridged(&learner.bridge());
    std::thread::sleep(Duration::from_secs(2));
    relay.restore();
    learner.wait_for("host b back", &remote_log, |b, log| {
        log.contains("actor host heard from again") && bridged(b) > before + 200
    });
    assert!(
        actors.0.try_wait().unwrap().is_none(),
        "{}",
        read(&remote_log)
    );

    // kill -9 of host b's launcher (its bridge and actor die with it): the
    // learner host reports it silent and trains on with its own actor.
    // SAFETY: our own child.
    unsafe { libc::kill(actors.0.id() as i32, libc::SIGKILL) };
    let _ = actors.0.wait();
    // Reported silent: in bridge.json at once, in the log unless a congested
    // link had already dropped enough heartbeats to report it so (heartbeats
    // may be dropped; transitions never are).
    learner.wait_for("host b silent again", &remote_log, |b, log| {
        b["hosts"][0]["alive"] == false && log.contains("actor host silent")
    });
    let local = |m: &Value| m["transitions_per_actor"]["0"].as_u64().unwrap_or(0);
    let local_before = local(&learner.metrics());
    learner.wait_for("the local actor going on", &remote_log, |_, _| {
        local(&learner.metrics()) > local_before + 200
    });
    learner.stop();
    learner.check_clean_stream();
    let bridge = learner.bridge();
    eprintln!(
        "after the cut: lost in flight {}, dropped after a gap {}",
        bridge["lost_in_flight"], bridge["dropped_after_gap"]
    );
}

/// PEM files for mutual TLS on loopback: a CA, the learner host's certificate
/// (naming 127.0.0.1) and an actor host's, made by openssl.
struct Pki {
    ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
}

fn make_pki(dir: &Path) -> Pki {
    let openssl = |args: &[&str]| {
        let out = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl (Debian's openssl package) runs");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    openssl(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=himaq test CA",
    ]);
    for (name, cn, ext) in [
        (
            "server",
            "127.0.0.1",
            "subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth\n",
        ),
        ("client", "hostb", "extendedKeyUsage=clientAuth\n"),
    ] {
        std::fs::write(dir.join(format!("{name}.ext")), ext).unwrap();
        openssl(&[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            &format!("{name}.key"),
            "-out",
            &format!("{name}.csr"),
            "-subj",
            &format!("/CN={cn}"),
        ]);
        openssl(&[
            "x509",
            "-req",
            "-in",
            &format!("{name}.csr"),
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            &format!("{name}.pem"),
            "-days",
            "2",
            "-extfile",
            &format!("{name}.ext"),
        ]);
        std::fs::set_permissions(
            dir.join(format!("{name}.key")),
            std::fs::Permissions::from_mode(0o600),
        )
        .unwrap();
    }
    Pki {
        ca: dir.join("ca.pem"),
        server: (dir.join("server.pem"), dir.join("server.key")),
        client: (dir.join("client.pem"), dir.join("client.key")),
    }
}

#[test]
fn a_remote_actor_over_mutual_tls() {
    let _one = ONE_RUN.lock().unwrap_or_else(|e| e.into_inner());
    let (tmp, pretrained, secret, endpoint) = setup();
    let pki = make_pki(tmp.path());
    let endpoint = endpoint.replace("tcp/", "tls/");
    let path = |p: &Path| format!("{:?}", p.display().to_string());
    let mut learner = LearnerHost::start_with(
        tmp.path(),
        &pretrained,
        &endpoint,
        &secret,
        &[
            format!("cluster.tls_certificate={}", path(&pki.server.0)),
            format!("cluster.tls_private_key={}", path(&pki.server.1)),
            format!("cluster.tls_ca={}", path(&pki.ca)),
        ],
    );
    let with_tls = |command: &mut Command, client_certificate: bool| {
        command.arg("--tls-ca").arg(&pki.ca);
        if client_certificate {
            command
                .arg("--tls-certificate")
                .arg(&pki.client.0)
                .arg("--tls-private-key")
                .arg(&pki.client.1);
        }
    };

    // Without a client certificate the CA signed: refused.
    let log = tmp.path().join("refused.log");
    let mut command = actor_host(
        &endpoint,
        &learner.run_id,
        Some(&secret),
        &tmp.path().join("refused"),
    );
    with_tls(&mut command, false);
    let mut refused = spawn_logged(command, &log);
    let status = wait_exit(&mut refused.0, Duration::from_secs(60), &log);
    assert!(
        !status.success() && read(&log).contains("Unable to connect"),
        "joined without a client certificate\n{}",
        read(&log)
    );

    // With it: the remote actor trains beside the local one.
    let remote_log = tmp.path().join("remote.log");
    let mut command = actor_host(
        &endpoint,
        &learner.run_id,
        Some(&secret),
        &tmp.path().join("remote"),
    );
    with_tls(&mut command, true);
    let mut actors = spawn_logged(command, &remote_log);
    learner.wait_for("remote transitions over TLS", &remote_log, |b, _| {
        bridged(b) >= 200
    });
    learner.stop();
    let status = wait_exit(&mut actors.0, Duration::from_secs(60), &remote_log);
    assert!(
        status.success(),
        "actor host failed:\n{}",
        read(&remote_log)
    );
    learner.check_clean_stream();
}
