//! The benchmarks run and print their figures (their numbers are read by people,
//! never asserted: these machines are shared and noisy).

use himaq_tests::{binary, run};

#[test]
fn env_bench_prints_every_variant() {
    let (output, stdout, stderr) = run(binary("himaq").args([
        "bench",
        "env",
        "--steps",
        "300",
        "--repeats",
        "1",
        "--tasks",
        "door",
        "--json",
    ]));
    assert!(output.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let row = &report["rows"][0];
    assert_eq!(row["task"], "door");
    for key in ["raw_steps_per_s", "env_steps_per_s", "python_steps_per_s"] {
        assert!(row[key].as_f64().unwrap() > 0.0, "{key}: {row}");
    }
}

#[test]
fn metrics_bench_compares_with_fastdtw() {
    let (output, stdout, stderr) =
        run(binary("himaq").args(["bench", "metrics", "--pairs", "1", "--repeats", "1"]));
    assert!(output.status.success(), "{stderr}");
    assert!(
        stdout.contains("rust fastdtw mode") && stdout.contains("faster"),
        "{stdout}"
    );
}

#[test]
fn remote_transport_bench_measures_the_bridge_beside_shared_memory() {
    let (output, stdout, stderr) =
        run(binary("himaq").args(["bench", "transport", "--remote", "--seconds", "1", "--json"]));
    assert!(output.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|err| panic!("not JSON ({err}): {stdout}\n{stderr}"));
    for key in [
        "local_transitions_per_s",
        "remote_transitions_per_s",
        "bridge_cpu_us_per_transition",
        "env_cpu_us_per_transition",
        "remote_weights_p99_us",
    ] {
        assert!(
            report[key].as_f64().is_some_and(|v| v > 0.0),
            "{key}: {report}"
        );
    }
    // The policy broadcast is the size the aim names (about 1 MB).
    let bytes = report["weights_bytes"].as_u64().unwrap();
    assert!((1_000_000..2_000_000).contains(&bytes), "{report}");
}
