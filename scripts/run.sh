#!/usr/bin/env bash
# The main job on its default: set-up (idempotent), a release build, then
# `himaq train` — HiMAQ+RLPD on door with the door demos, the codebooks pretrained
# first, one actor per core, 1e6 macro decisions. Any arguments are passed to
# `himaq` instead (e.g. scripts/run.sh train --steps 20000, scripts/run.sh doctor).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo build --release --workspace --bins
if [ $# -eq 0 ]; then
  set -- train
fi
exec target/release/himaq "$@"
