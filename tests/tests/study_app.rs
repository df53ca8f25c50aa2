//! `himaq study`: the human-judgment app on real clips (two behaviour-cloning
//! runs rendered blind from the test demos' starts, and the human demos),
//! through Debian's Chromium driven over WebDriver, over raw HTTP for bad
//! input, and under 50 concurrent participants.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use himaq_tests::{binary, door_demos, pretrain_small, run};

/// The clip folder every test serves: built once per test binary.
fn clips() -> &'static Path {
    static CLIPS: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &CLIPS
        .get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let clips = tmp.path().join("clips");
            let pretrained = tmp.path().join("pretrain");
            pretrain_small(&door_demos(), &pretrained, 2, 1, 2);
            for (name, human) in [("bc-a", true), ("bc-b", false)] {
                let run_dir = tmp.path().join(name);
                let (output, _, stderr) = run(binary("himaq")
                    .args(["train", "--algo", "bc", "--pretrained"])
                    .arg(&pretrained)
                    .args(["--set", "bc.epochs=1", "--set", "bc.hidden_dim=16", "--out"])
                    .arg(&run_dir));
                assert!(output.status.success(), "{stderr}");
                let mut render = binary("himaq");
                render
                    .arg("render")
                    .arg(&run_dir)
                    .args(["--blind", "--from-demos", "--episodes", "2"])
                    .args(["--size", "64x48", "--fps", "50", "--out"])
                    .arg(clips.join(name));
                if human {
                    render.arg("--human");
                }
                let (output, _, stderr) = run(&mut render);
                assert!(output.status.success(), "{stderr}");
                // Blind clips all last a full episode: no clip's length tells
                // who made it.
                let manifest: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(clips.join(name).join("render.json")).unwrap(),
                )
                .unwrap();
                for clip in manifest["clips"].as_array().unwrap() {
                    assert_eq!(clip["frames"], 201, "{clip}");
                }
            }
            (tmp, clips)
        })
        .1
}

/// Two blind BC runs of 2 episodes from the first two test demos' starts,
/// and those 2 demos: 6 Turing trials and 2 ranking trials (3 clips each).
const TRIALS: usize = 8;

/// A running `himaq study serve`.
struct Server {
    child: Child,
    /// The rest of its stdout and its stderr, drained so it never blocks.
    output: Option<std::thread::JoinHandle<String>>,
    /// host:port
    addr: String,
    secret: String,
}

impl Server {
    // The child moves into the Server, whose Drop waits for it.
    #[allow(clippy::zombie_processes)]
    fn start(clips: &Path, db: &Path) -> Server {
        let mut child = binary("himaq")
            .args(["study", "serve", "--listen", "127.0.0.1:0", "--clips"])
            .arg(clips)
            .arg("--db")
            .arg(db)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while stdout.read_line(&mut line).unwrap() > 0 {
            if let Some(url) = line.trim().strip_prefix("admin page: http://") {
                let (addr, secret) = url.split_once("/admin/").unwrap();
                let (addr, secret) = (addr.to_string(), secret.to_string());
                let mut stderr = child.stderr.take().unwrap();
                let output = std::thread::spawn(move || {
                    let mut text = String::new();
                    let _ = stdout.read_to_string(&mut text);
                    let _ = stderr.read_to_string(&mut text);
                    text
                });
                return Server {
                    child,
                    output: Some(output),
                    addr,
                    secret,
                };
            }
            line.clear();
        }
        let mut stderr = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut stderr)
            .unwrap();
        panic!("the server did not start: {stderr}");
    }

    fn admin(&self) -> String {
        format!("/admin/{}", self.secret)
    }

    /// Makes `count` participant links; their tokens.
    fn invite(&self, count: usize) -> Vec<String> {
        let before = tokens(&get(&self.addr, &self.admin()).1);
        let (status, body) = post(
            &self.addr,
            &format!("{}/participants", self.admin()),
            &format!("count={count}&label=test"),
        );
        assert_eq!(status, 303, "{body}");
        let after = tokens(&get(&self.addr, &self.admin()).1);
        after.into_iter().filter(|t| !before.contains(t)).collect()
    }

    /// SIGTERM, and the server exits cleanly.
    fn stop(mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let status = self.child.wait().unwrap();
        let output = self.output.take().unwrap().join().unwrap();
        assert!(status.success(), "{status}: {output}");
        assert!(output.contains("every vote is in the database"), "{output}");
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The participant tokens linked from the admin page.
fn tokens(admin_page: &str) -> Vec<String> {
    let mut found: Vec<String> = admin_page
        .split("/p/")
        .skip(1)
        .map(|rest| rest.chars().take_while(char::is_ascii_hexdigit).collect())
        .filter(|t: &String| t.len() == 32)
        .collect();
    found.dedup();
    found
}

/// One raw HTTP/1.1 exchange: the whole response, as text.
fn exchange_raw(addr: &str, request: &[u8]) -> String {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    stream.write_all(request).unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).unwrap();
    String::from_utf8_lossy(&response).into_owned()
}

/// One raw HTTP/1.1 exchange: the status and the body.
fn exchange(addr: &str, request: &[u8]) -> (u16, String) {
    let text = exchange_raw(addr, request);
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status in {text:?}"));
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

fn get(addr: &str, path: &str) -> (u16, String) {
    exchange(
        addr,
        format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
}

fn post(addr: &str, path: &str, form: &str) -> (u16, String) {
    exchange(
        addr,
        format!(
            "POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
             Content-Type: application/x-www-form-urlencoded\r\nContent-Length: {}\r\n\r\n{form}",
            form.len()
        )
        .as_bytes(),
    )
}

/// What a participant's page asks: the trial id and, for a ranking, the clip ids.
enum Page {
    Turing(String),
    Ranking(String, Vec<String>),
    Done,
}

fn read_page(body: &str) -> Page {
    if body.contains("id=\"done\"") {
        return Page::Done;
    }
    let trial = body
        .split("name=\"trial\" value=\"")
        .nth(1)
        .and_then(|rest| rest.split('"').next())
        .unwrap_or_else(|| panic!("no trial in {body}"))
        .to_string();
    if body.contains("answer-human") {
        return Page::Turing(trial);
    }
    let clips = body
        .split("name=\"rank.")
        .skip(1)
        .map(|rest| rest.split('"').next().unwrap().to_string())
        .collect();
    Page::Ranking(trial, clips)
}

/// The answer a scripted participant gives (`k` varies it).
fn answer(page: &Page, k: usize) -> Option<String> {
    match page {
        Page::Done => None,
        Page::Turing(trial) => Some(format!(
            "trial={trial}&answer={}",
            if k.is_multiple_of(2) {
                "human"
            } else {
                "agent"
            }
        )),
        Page::Ranking(trial, clips) => {
            let n = clips.len();
            let ranks: Vec<String> = clips
                .iter()
                .enumerate()
                .map(|(i, clip)| format!("rank.{clip}={}", (i + k) % n + 1))
                .collect();
            Some(format!("trial={trial}&{}", ranks.join("&")))
        }
    }
}

/// Answers every trial of `token` over HTTP; the votes stored.
fn take_part(addr: &str, token: &str, k: usize) -> usize {
    let mut votes = 0;
    loop {
        let (status, body) = get(addr, &format!("/p/{token}"));
        assert_eq!(status, 200, "{body}");
        let Some(form) = answer(&read_page(&body), k + votes) else {
            return votes;
        };
        let (status, body) = post(addr, &format!("/p/{token}/vote"), &form);
        assert_eq!(status, 303, "{body}");
        votes += 1;
    }
}

fn export(db: &Path, out: &Path) -> String {
    let (output, stdout, stderr) = run(binary("himaq")
        .args(["study", "export", "--db"])
        .arg(db)
        .arg("--out")
        .arg(out));
    assert!(output.status.success(), "{stderr}");
    stdout
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).unwrap().lines().count()
}

#[tokio::test(flavor = "current_thread")]
async fn a_participant_completes_turing_and_ranking_trials_in_chromium() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(clips(), &tmp.path().join("study.sqlite"));
    let token = server.invite(1).remove(0);
    let (driver, webdriver) = start_chromedriver();
    let browser = connect_browser(&webdriver, tmp.path()).await;
    let shots = std::env::var_os("HIMAQ_STUDY_SCREENSHOTS").map(PathBuf::from);

    let link = format!("http://{}/p/{token}", server.addr);
    browser.goto(&link).await.unwrap();
    let (mut turing, mut ranking) = (0, 0);
    for trial in 0..TRIALS {
        let progress = text(&browser, "#progress").await;
        assert_eq!(progress, format!("Trial {} of {TRIALS}", trial + 1));
        if let Ok(human) = browser.find(css("#answer-human")).await {
            if turing == 0 {
                screenshot(&browser, shots.as_deref(), "study-turing.png").await;
            }
            let choice = if turing % 2 == 0 {
                human
            } else {
                browser.find(css("#answer-agent")).await.unwrap()
            };
            choice.click().await.unwrap();
            turing += 1;
        } else {
            let selects = browser.find_all(css("select")).await.unwrap();
            assert_eq!(
                selects.len(),
                3,
                "a ranking trial: two agents and the human"
            );
            for (i, select) in selects.iter().enumerate() {
                select.select_by_value(&(i + 1).to_string()).await.unwrap();
            }
            if ranking == 0 {
                screenshot(&browser, shots.as_deref(), "study-ranking.png").await;
            }
            browser
                .find(css("#submit-ranking"))
                .await
                .unwrap()
                .click()
                .await
                .unwrap();
            ranking += 1;
        }
        next_page(&browser, &progress).await;
        if trial == 2 {
            // Stopping and coming back: the link resumes at the next trial.
            browser.goto(&link).await.unwrap();
        }
    }
    assert_eq!((turing, ranking), (6, 2));
    let done = text(&browser, "#done").await;
    assert!(done.contains("All 8 trials"), "{done}");

    browser
        .goto(&format!("http://{}{}", server.addr, server.admin()))
        .await
        .unwrap();
    let votes = text(&browser, "#vote-count").await;
    assert_eq!(votes, TRIALS.to_string());
    let turing_table = text(&browser, "#turing").await;
    assert!(
        turing_table.contains("BC") && turing_table.contains("human (demos)"),
        "{turing_table}"
    );
    let ranking_table = text(&browser, "#ranking").await;
    assert!(ranking_table.contains("mean rank"), "{ranking_table}");
    screenshot(&browser, shots.as_deref(), "study-admin.png").await;
    browser.close().await.unwrap();
    drop(driver);
    server.stop();
}

/// Waits until the browser shows the page after the one whose progress line
/// said `before`: a later trial, or the thank-you page. (A click returns
/// before the form's navigation is done; the old page's elements are still
/// there to be found.)
async fn next_page(browser: &fantoccini::Client, before: &str) {
    let began = Instant::now();
    loop {
        if browser.find(css("#done")).await.is_ok() {
            return;
        }
        if let Ok(element) = browser.find(css("#progress")).await {
            if element.text().await.is_ok_and(|now| now != before) {
                return;
            }
        }
        assert!(
            began.elapsed() < Duration::from_secs(30),
            "no page after `{before}`"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The text of the element `selector` finds.
async fn text(browser: &fantoccini::Client, selector: &str) -> String {
    browser
        .find(css(selector))
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

fn css(selector: &str) -> fantoccini::Locator<'_> {
    fantoccini::Locator::Css(selector)
}

/// chromedriver and the Chromium it starts, in a process group of their
/// own: dropped (the test passed or panicked), the whole group is killed.
struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        // SAFETY: kill(2) on the process group our own child leads.
        unsafe { libc::kill(-(self.0.id() as i32), libc::SIGKILL) };
        let _ = self.0.wait();
    }
}

/// Debian's chromedriver on a free port; its address.
fn start_chromedriver() -> (Driver, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let driver = Driver(
        Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("chromedriver runs (scripts/setup.sh installs chromium-driver)"),
    );
    let began = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            began.elapsed() < Duration::from_secs(20),
            "chromedriver did not listen"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    (driver, format!("http://127.0.0.1:{port}"))
}

async fn connect_browser(webdriver: &str, profile: &Path) -> fantoccini::Client {
    // Headless Chromium on a closed network: no GPU, no sandbox (root in
    // CI), none of its background connections.
    let options = serde_json::json!({
        "binary": "/usr/bin/chromium",
        "args": [
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--window-size=1100,800",
            format!("--user-data-dir={}", profile.join("chromium").display()),
        ],
    });
    let mut capabilities = serde_json::Map::new();
    capabilities.insert("browserName".into(), "chrome".into());
    capabilities.insert("goog:chromeOptions".into(), options);
    fantoccini::ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(capabilities)
        .connect(webdriver)
        .await
        .expect("Chromium starts under chromedriver")
}

async fn screenshot(browser: &fantoccini::Client, dir: Option<&Path>, name: &str) {
    let png = browser.screenshot().await.unwrap();
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join(name), png).unwrap();
    }
}

#[test]
fn bad_requests_get_clear_errors_and_lose_no_vote() {
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("study.sqlite");
    let server = Server::start(clips(), &db);
    let token = server.invite(1).remove(0);
    let addr = &server.addr;
    let vote = format!("/p/{token}/vote");

    let first = read_page(&get(addr, &format!("/p/{token}")).1);
    let form = answer(&first, 0).unwrap();
    assert_eq!(post(addr, &vote, &form).0, 303);
    // A replayed vote is refused and the first one stands.
    let (status, body) = post(addr, &vote, &form);
    assert_eq!(status, 409);
    assert!(body.contains("already answered"), "{body}");

    assert!(body.contains("Go on to your next trial"), "{body}");
    let second_body = get(addr, &format!("/p/{token}")).1;
    let second = read_page(&second_body);
    let trial = match &second {
        Page::Turing(t) | Page::Ranking(t, _) => t.clone(),
        Page::Done => unreachable!(),
    };
    // Trials are answered in the order drawn: any other unanswered one is
    // refused.
    let first_trial = match &first {
        Page::Turing(t) | Page::Ranking(t, _) => t.clone(),
        Page::Done => unreachable!(),
    };
    let later = (1..=TRIALS)
        .map(|t| t.to_string())
        .find(|t| *t != trial && *t != first_trial)
        .unwrap();
    let (status, body) = post(addr, &vote, &format!("trial={later}&answer=human"));
    assert_eq!(status, 409, "{body}");
    assert!(body.contains("not the next one"), "{body}");
    // A clip carries no modification time (it would tell the render order).
    let clip = second_body
        .split("/clip/")
        .nth(1)
        .and_then(|rest| rest.split('"').next())
        .unwrap();
    let response = exchange_raw(
        addr,
        format!("GET /p/{token}/clip/{clip} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")
            .as_bytes(),
    );
    let head = response
        .split("\r\n\r\n")
        .next()
        .unwrap()
        .to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 200"), "{head}");
    assert!(head.contains("content-type: video/mp4"), "{head}");
    assert!(!head.contains("last-modified"), "{head}");
    for (form, status, says) in [
        (String::from("trial=1"), 400, "neither an answer nor ranks"),
        ("answer=human".into(), 400, "no trial"),
        (
            format!("trial={trial}&answer=robot"),
            400,
            "neither human nor agent",
        ),
        (
            "trial=999999&answer=human".into(),
            404,
            "not one of this participant",
        ),
        (
            format!("trial={trial}&rank.a=1&rank.b=1"),
            400,
            "each rank from 1 to 2 once",
        ),
        ("%zz=%%".into(), 400, "malformed vote"),
    ] {
        let (got, body) = post(addr, &vote, &form);
        assert_eq!(got, status, "{form}: {body}");
        assert!(body.contains(says), "{form}: {body}");
    }
    // The answer of the wrong kind for this trial.
    let wrong = match &second {
        Page::Turing(t) => format!("trial={t}&rank.x=1"),
        Page::Ranking(t, _) => format!("trial={t}&answer=human"),
        Page::Done => unreachable!(),
    };
    let (status, body) = post(addr, &vote, &wrong);
    assert_eq!(status, 400, "{body}");

    // Oversized, unknown, outside the folder, not a form, not HTTP.
    let big = "a".repeat(64 * 1024);
    let (status, body) = post(addr, &vote, &big);
    assert_eq!(status, 413, "{body}");
    assert_eq!(
        post(addr, "/p/0123456789abcdef0123456789abcdef/vote", &form).0,
        404
    );
    assert_eq!(get(addr, "/p/nobody").0, 404);
    assert_eq!(
        get(addr, &format!("/p/{token}/clip/..%2F..%2Fstudy.sqlite")).0,
        404
    );
    assert_eq!(
        get(addr, &format!("/p/{token}/clip/../../../etc/passwd")).0,
        404
    );
    assert_eq!(get(addr, "/admin/wrong-secret").0, 404);
    assert_eq!(
        post(addr, "/admin/wrong-secret/participants", "count=5").0,
        404
    );
    let (status, _) = post(addr, &format!("{}/participants", server.admin()), "count=0");
    assert_eq!(status, 400);
    let (status, _) = exchange(
        addr,
        format!("POST {vote} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: 2\r\n\r\n{{}}").as_bytes(),
    );
    assert_eq!(status, 415);
    let (status, _) = exchange(addr, b"NOT HTTP AT ALL\r\n\r\n");
    assert_eq!(status, 400);

    // The one vote is stored, and stays stored across a restart.
    server.stop();
    let out = tmp.path().join("export");
    export(&db, &out);
    assert_eq!(
        lines(&out.join("votes.csv")),
        2,
        "a header and the one vote"
    );
    let server = Server::start(clips(), &db);
    let (status, body) = get(&server.addr, &format!("/p/{token}"));
    assert_eq!(status, 200);
    assert!(body.contains(&format!("Trial 2 of {TRIALS}")), "{body}");
    server.stop();
}

#[test]
fn fifty_concurrent_participants_lose_no_vote() {
    const PARTICIPANTS: usize = 50;
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("study.sqlite");
    let server = Server::start(clips(), &db);
    let tokens = server.invite(PARTICIPANTS);
    assert_eq!(tokens.len(), PARTICIPANTS);
    let began = Instant::now();
    let stored: usize = std::thread::scope(|scope| {
        let handles: Vec<_> = tokens
            .iter()
            .enumerate()
            .map(|(k, token)| {
                let addr = server.addr.clone();
                scope.spawn(move || take_part(&addr, token, k))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).sum()
    });
    assert_eq!(stored, PARTICIPANTS * TRIALS);
    assert!(
        began.elapsed() < Duration::from_secs(120),
        "bounded in time"
    );
    let admin = get(&server.addr, &server.admin()).1;
    assert!(
        admin.contains(&format!(
            "<span id=\"vote-count\">{}</span>",
            PARTICIPANTS * TRIALS
        )),
        "{admin}"
    );
    // The server's own export and the offline one agree, vote for vote.
    let served = get(
        &server.addr,
        &format!("{}/export/votes.csv", server.admin()),
    )
    .1;
    server.stop();
    let out = tmp.path().join("export");
    let stdout = export(&db, &out);
    assert!(stdout.contains("6 files"), "{stdout}");
    assert_eq!(lines(&out.join("votes.csv")), 1 + PARTICIPANTS * TRIALS);
    assert_eq!(
        served,
        std::fs::read_to_string(out.join("votes.csv")).unwrap()
    );
    let turing = std::fs::read_to_string(out.join("turing.csv")).unwrap();
    // Every participant judged each of the 6 clips once: 4 BC, 2 human.
    assert!(
        turing.contains(&format!("BC,false,{},", 4 * PARTICIPANTS)),
        "{turing}"
    );
    assert!(
        turing.contains(&format!("human,true,{},", 2 * PARTICIPANTS)),
        "{turing}"
    );
    let svg = std::fs::read_to_string(out.join("heatmap.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{svg}");
}

#[test]
fn captioned_clips_other_clips_and_files_outside_the_folder_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let serve = |clips: &Path, db: &Path| {
        run(binary("himaq")
            .args(["study", "serve", "--listen", "127.0.0.1:0", "--clips"])
            .arg(clips)
            .arg("--db")
            .arg(db))
    };
    let copy = tmp.path().join("clips");
    copy_tree(&clips().join("bc-a"), &copy.join("bc-a"));
    let manifest_path = copy.join("bc-a/render.json");
    let manifest = std::fs::read_to_string(&manifest_path).unwrap();

    let captioned = manifest.replace("\"blind\": true", "\"blind\": false");
    std::fs::write(&manifest_path, &captioned).unwrap();
    let (output, _, stderr) = serve(&copy, &tmp.path().join("a.sqlite"));
    assert!(!output.status.success());
    assert!(
        stderr.contains("captions that give the answer away"),
        "{stderr}"
    );

    let outside = manifest.replace("\"agent-0.mp4\"", "\"../../escape.mp4\"");
    std::fs::write(tmp.path().join("escape.mp4"), b"not in the folder").unwrap();
    std::fs::write(&manifest_path, &outside).unwrap();
    let (output, _, stderr) = serve(&copy, &tmp.path().join("b.sqlite"));
    assert!(!output.status.success());
    assert!(stderr.contains("outside the clip folder"), "{stderr}");

    let expert = manifest.replace("\"who\": \"human\"", "\"who\": \"expert (DAPG policy)\"");
    assert_ne!(expert, manifest);
    std::fs::write(&manifest_path, &expert).unwrap();
    let (output, _, stderr) = serve(&copy, &tmp.path().join("e.sqlite"));
    assert!(!output.status.success());
    assert!(stderr.contains("not human"), "{stderr}");

    // Another run rendered at another size would stand out.
    std::fs::write(&manifest_path, &manifest).unwrap();
    copy_tree(&clips().join("bc-b"), &copy.join("bc-b"));
    let other = copy.join("bc-b/render.json");
    let resized = std::fs::read_to_string(&other)
        .unwrap()
        .replace("\"width\": 64", "\"width\": 96");
    std::fs::write(&other, resized).unwrap();
    let (output, _, stderr) = serve(&copy, &tmp.path().join("f.sqlite"));
    assert!(!output.status.success());
    assert!(stderr.contains("render door differently"), "{stderr}");
    std::fs::remove_dir_all(copy.join("bc-b")).unwrap();

    std::fs::write(&manifest_path, "{ not json").unwrap();
    let (output, _, stderr) = serve(&copy, &tmp.path().join("c.sqlite"));
    assert!(!output.status.success());
    assert!(stderr.contains("is not a render.json"), "{stderr}");

    // A study is served only with the clips it was made for.
    std::fs::write(&manifest_path, &manifest).unwrap();
    let db = tmp.path().join("d.sqlite");
    let server = Server::start(clips(), &db);
    server.stop();
    let (output, _, stderr) = serve(&copy, &db);
    assert!(!output.status.success());
    assert!(stderr.contains("was made for other clips"), "{stderr}");

    let junk = tmp.path().join("junk.sqlite");
    std::fs::write(&junk, b"not a database").unwrap();
    let (output, _, stderr) = run(binary("himaq").args(["study", "export", "--db"]).arg(&junk));
    assert!(!output.status.success());
    assert!(stderr.contains("junk.sqlite"), "{stderr}");
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}
