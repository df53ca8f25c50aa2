//! What the test suites of several crates share (never used by training).

/// Cases per property test: `PROPTEST_CASES` when set (`scripts/fuzz.sh` sets
/// many), else `default`, small enough for CI.
pub fn property_cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}
