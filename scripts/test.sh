#!/usr/bin/env bash
# The test command: set-up (idempotent), then build and run every test.
# Tests that need the real door demonstrations read the copy shipped in
# data/demos/ (or HIMAQ_DEMOS, a demo file or a folder of files named by task).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
# The integration tests run the real binaries, so build them first.
cargo build --release --workspace --bins
cargo test --release --workspace "$@"
