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
