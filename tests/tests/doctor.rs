//! `himaq doctor` against the real libtorch, MuJoCo, models and iceoryx2.

use himaq_tests::{binary, run};
use serde_json::Value;

/// The detail line of the check called `name`.
fn detail<'a>(report: &'a Value, name: &str) -> &'a str {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no {name} check in {report}"))["detail"]
        .as_str()
        .unwrap()
}

#[test]
fn doctor_is_green_on_a_set_up_machine() {
    let (output, stdout, stderr) = run(binary("himaq").args(["doctor", "--json"]));
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("not JSON ({err}): {stdout}\n{stderr}"));
    assert!(output.status.success(), "doctor failed: {stdout}\n{stderr}");
    assert_eq!(report["ok"], true);
    let names: Vec<&str> = report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["libtorch", "cuda", "assets", "mujoco", "iceoryx2", "shm", "demos", "render"]
    );
    for check in report["checks"].as_array().unwrap() {
        // Demos for three tasks are missing here; a card beside the CPU route
        // is a warning.
        if check["name"] != "demos" && check["name"] != "cuda" {
            assert_eq!(check["status"], "ok", "{check}");
        }
    }
    // Set-up installs EGL, Mesa and ffmpeg: rendering works without a display.
    let render = detail(&report, "render");
    assert!(
        render.contains("EGL on") && render.contains("ffmpeg"),
        "{render}"
    );
    let route = detail(&report, "libtorch");
    assert!(
        route.contains("2.13.0 cpu route") || route.contains("2.13.0 cuda route"),
        "{route}"
    );
    let mujoco = detail(&report, "mujoco");
    assert!(
        mujoco.contains("4.0.1") && mujoco.contains("relocate"),
        "{mujoco}"
    );
}

#[test]
fn doctor_finds_the_door_demos_given_by_environment() {
    let (_, stdout, _) = run(binary("himaq")
        .args(["doctor", "--json"])
        .env("HIMAQ_DEMOS", himaq_tests::door_demos()));
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let detail = detail(&report, "demos");
    assert!(
        detail.contains("door-v0_demos.pickle") && detail.contains("hand_dapg pickle"),
        "{detail}"
    );
}

#[test]
fn doctor_finds_the_shipped_door_demos_with_nothing_set() {
    let home = tempfile::tempdir().unwrap();
    let (_, stdout, _) = run(binary("himaq")
        .args(["doctor", "--json"])
        .env_remove("HIMAQ_DEMOS")
        .env_remove("XDG_DATA_HOME")
        .env("HOME", home.path()));
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let detail = detail(&report, "demos");
    assert!(
        detail.contains("data/demos/door-v0_demos.pickle"),
        "{detail}"
    );
}

#[test]
fn doctor_names_the_fix_for_a_missing_assets_folder() {
    let (output, stdout, _) = run(binary("himaq")
        .arg("doctor")
        .env("HIMAQ_ASSETS", "/nonexistent/adroit_hand"));
    assert!(!output.status.success());
    assert!(
        stdout.contains("FAIL assets") && stdout.contains("/nonexistent/adroit_hand"),
        "{stdout}"
    );
    assert!(stdout.contains("fix: run scripts/setup.sh"), "{stdout}");
}

#[test]
fn doctor_refuses_a_demo_path_that_does_not_exist() {
    let (output, stdout, _) =
        run(binary("himaq").args(["doctor", "--demos", "/nonexistent/demos"]));
    assert!(!output.status.success());
    assert!(
        stdout.contains("FAIL demos") && stdout.contains("/nonexistent/demos does not exist"),
        "{stdout}"
    );
}

/// `himaq doctor --json` with `args`: the report and the cluster check.
fn cluster_check(args: &[&str]) -> Value {
    let (_, stdout, stderr) = run(binary("himaq").args(["doctor", "--json"]).args(args));
    let report: Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("not JSON ({err}): {stdout}\n{stderr}"));
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "cluster")
        .unwrap_or_else(|| panic!("no cluster check in {report}"))
        .clone()
}

#[test]
fn doctor_checks_the_cluster_endpoint_and_credentials() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let secret = dir.path().join("secret");
    std::fs::write(&secret, "hostb:pw\n").unwrap();
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).unwrap();
    let secret_arg = secret.to_str().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let listen = cluster_check(&["--listen", &endpoint, "--secret-file", secret_arg]);
    assert_eq!(listen["status"], "ok", "{listen}");
    // Nothing listens there now: unreachable, said so, with the fix.
    let connect = cluster_check(&["--connect", &endpoint, "--secret-file", secret_arg]);
    assert_eq!(connect["status"], "fail", "{connect}");
    assert!(
        connect["fix"]
            .as_str()
            .unwrap()
            .contains("himaq train --listen"),
        "{connect}"
    );
    let bare = cluster_check(&["--listen", &endpoint]);
    assert_eq!(bare["status"], "fail", "{bare}");
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o644)).unwrap();
    let exposed = cluster_check(&["--listen", &endpoint, "--secret-file", secret_arg]);
    assert!(
        exposed["detail"].as_str().unwrap().contains("chmod 600"),
        "{exposed}"
    );
}
