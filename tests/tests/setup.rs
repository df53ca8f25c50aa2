//! scripts/setup.sh: idempotence and clear errors for bad set-up states. These
//! cases stop before any download, so they run offline and fast.

use std::process::Command;

use himaq_tests::{repo_root, run};

fn setup() -> Command {
    let mut cmd = Command::new("bash");
    cmd.arg(repo_root().join("scripts/setup.sh"));
    cmd
}

#[test]
fn a_second_run_installs_nothing() {
    // The test command ran set-up already, so everything is in place.
    let (output, _, stderr) = run(&mut setup());
    assert!(output.status.success(), "{stderr}");
    assert!(
        !stderr.contains("installing"),
        "set-up reinstalled something:\n{stderr}"
    );
    assert!(stderr.contains("ready:"), "{stderr}");
}

#[test]
fn a_wrong_libtorch_version_is_an_error_naming_the_fix() {
    let cache = tempfile::tempdir().unwrap();
    let torch = cache.path().join("libtorch/torch");
    std::fs::create_dir_all(&torch).unwrap();
    std::fs::write(torch.join("build-version"), "2.12.0\n").unwrap();
    let (output, _, stderr) = run(setup().env("HIMAQ_CACHE", cache.path()));
    assert!(!output.status.success());
    assert!(
        stderr.contains("version 2.12.0") && stderr.contains("needs 2.13.0"),
        "{stderr}"
    );
    assert!(stderr.contains("rm -rf"), "{stderr}");
}

#[test]
fn a_non_writable_cache_is_an_error_naming_the_variable() {
    let (output, _, stderr) = run(setup().env("HIMAQ_CACHE", "/proc/himaq-cache"));
    assert!(!output.status.success());
    assert!(
        stderr.contains("/proc/himaq-cache is not writable") && stderr.contains("HIMAQ_CACHE"),
        "{stderr}"
    );
}

#[test]
fn a_wrong_version_of_the_cuda_route_is_an_error_too() {
    let cache = tempfile::tempdir().unwrap();
    let torch = cache.path().join("libtorch-cuda/torch");
    std::fs::create_dir_all(&torch).unwrap();
    std::fs::write(torch.join("build-version"), "2.11.0\n").unwrap();
    let (output, _, stderr) = run(setup().arg("--cuda").env("HIMAQ_CACHE", cache.path()));
    assert!(!output.status.success());
    assert!(
        stderr.contains("libtorch-cuda is version 2.11.0"),
        "{stderr}"
    );
}

#[test]
fn an_unknown_option_lists_the_routes() {
    let (output, _, stderr) = run(setup().arg("--gpu"));
    assert!(!output.status.success());
    assert!(
        stderr.contains("unknown option --gpu") && stderr.contains("--cpu | --cuda"),
        "{stderr}"
    );
}
