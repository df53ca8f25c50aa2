#!/usr/bin/env bash
# The main job on its default: set-up (idempotent), a release build, then `himaq`.
# With no arguments it runs `himaq doctor` until `himaq train` lands; any arguments
# are passed to `himaq` instead (e.g. scripts/run.sh config show).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo build --release --workspace --bins
if [ $# -eq 0 ]; then
  set -- doctor
fi
exec target/release/himaq "$@"
