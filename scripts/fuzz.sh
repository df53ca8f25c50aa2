#!/usr/bin/env bash
# Fuzzes the readers of untrusted files with cargo fuzz (libFuzzer), a fixed
# budget per target; not part of CI. Targets (fuzz/fuzz_targets/):
#   pickle_demos  the restricted pickle reader on demonstration files
#   pickle_torch  the same reader on PyTorch policy files (torch globals, legacy storages)
#   wire_messages the decoders of transitions and weights (what crosses processes)
#   properties    property tests (proptest) of the readers behind C++ and C libraries,
#                 where libFuzzer would spend its time in libtorch or libhdf5: the
#                 checkpoint loader, the D4RL/Minari loaders' validation and the config
#                 loader, each run for --seconds with as many cases as fit
# Built with optimisations and debug assertions (overflow checks on).
# Seeds: fuzz/corpus/<target>/ (small, in the repository) and, for pickle_torch,
# DAPG's policies in data/policies/. The working corpus grows in the cache
# (~/.cache/himaq/fuzz/<target>); crashes land in fuzz/artifacts/<target>/, and
# each one found becomes a regression test (common/src/demos/pickle/tests.rs).
#
# Usage: scripts/fuzz.sh [--seconds 600] [TARGET ...]
# Needs a nightly toolchain (rustup toolchain install nightly); installs
# cargo-fuzz into the cache when it is not on PATH.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cache=${HIMAQ_CACHE:-$HOME/.cache/himaq}
seconds=600
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) seconds=$2; shift 2 ;;
    -h|--help) sed -n '2,15p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "fuzz.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    *) targets+=("$1"); shift ;;
  esac
done
[ ${#targets[@]} -gt 0 ] || targets=(pickle_demos pickle_torch wire_messages properties)

if ! rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  echo "fuzz.sh: cargo fuzz needs a nightly toolchain: rustup toolchain install nightly" >&2
  exit 2
fi
export PATH="$cache/tools/bin:$PATH"
if ! command -v cargo-fuzz >/dev/null; then
  echo "installing cargo-fuzz into $cache/tools" >&2
  cargo install --root "$cache/tools" cargo-fuzz
fi

# Each property test for about `seconds`: a calibration run of 200 cases gives
# the rate, then one run of as many cases as the budget holds.
run_properties() {
  local package test filter cases start took
  for test in "himaq-learner damaged_but_sealed" "himaq-common any_layout" "himaq-common any_input"; do
    read -r package filter <<<"$test"
    cargo build --release -p "$package" --lib --tests >/dev/null 2>&1 || true
    start=$(date +%s%3N)
    PROPTEST_CASES=200 cargo test --release -q -p "$package" --lib "$filter" >/dev/null 2>&1 ||
      { echo "properties: $filter fails at 200 cases (cargo test -p $package --lib $filter)" >&2; exit 1; }
    took=$(($(date +%s%3N) - start + 1))
    cases=$((200 * 1000 * seconds / took))
    [ "$cases" -ge 200 ] || cases=200
    echo "=== properties: $filter, $cases cases per test (about $seconds s)" >&2
    PROPTEST_CASES=$cases cargo test --release -q -p "$package" --lib "$filter" >"$cache/fuzz/properties-$filter.log" 2>&1 ||
      { echo "properties: a finding in $filter (see $cache/fuzz/properties-$filter.log)" >&2; tail -30 "$cache/fuzz/properties-$filter.log" >&2; exit 1; }
    echo "properties: $filter, $cases cases per test, no panic" >&2
  done
}

mkdir -p "$cache/fuzz"
cd "$repo/fuzz"
for target in "${targets[@]}"; do
  if [ "$target" = properties ]; then
    (cd "$repo" && run_properties)
    continue
  fi
  work="$cache/fuzz/$target"
  mkdir -p "$work"
  max_len=65536
  if [ "$target" = pickle_torch ]; then
    cp -n "$repo"/data/policies/*.pickle "$work"/ 2>/dev/null || true
    max_len=100000
  fi
  echo "=== $target: $seconds s" >&2
  log="$work.log"
  seeds=()
  [ -d "corpus/$target" ] && seeds=("corpus/$target")
  cargo +nightly fuzz run -O --debug-assertions "$target" "$work" "${seeds[@]}" -- \
    -max_total_time="$seconds" -max_len="$max_len" -print_final_stats=1 -timeout=10 -rss_limit_mb=2048 \
    >"$log" 2>&1 || { echo "$target: a finding (see $log and fuzz/artifacts/$target/)" >&2; tail -30 "$log" >&2; exit 1; }
  runs=$(grep -m1 'stat::number_of_executed_units' "$log" | awk '{print $2}')
  units=$(ls "$work" | wc -l)
  echo "$target: $runs executions in $seconds s, no crash, hang or leak; working corpus $units inputs" >&2
done
