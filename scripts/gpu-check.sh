#!/usr/bin/env bash
# The learner on a GPU, checked in one go on a machine with an NVIDIA card:
# set-up's CUDA route and a build against it, `himaq doctor`, the CUDA tests
# (one RLPD update on both devices within 1e-5; a checkpoint from either device
# continuing on the other), `himaq bench learner --device cuda` (CPU and card side
# by side), then a 100k-decision door run on the card that is resumed on the CPU
# for 10k more. Everything it prints goes to <out>/gpu-check.log too.
#
# Usage: scripts/gpu-check.sh [--out DIR] [--steps 100000] [--actors N]
# Needs: the registry (set-up downloads about 4 GB once) or a cache that has the
# CUDA route already (HIMAQ_CACHE), Rust, and the door demos (shipped).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"

out=runs/gpu-check
steps=100000
actors=$(($(nproc) > 2 ? $(nproc) - 2 : 1))
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    --actors) actors=$2; shift 2 ;;
    -h|--help) sed -n '2,12p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "gpu-check.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"
exec > >(tee -a "$out/gpu-check.log") 2>&1

step() { printf '\n=== gpu-check: %s (%s)\n' "$1" "$(date -u +%H:%M:%S)"; }

step "set-up, CUDA route"
bash scripts/setup.sh --cuda
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
cargo build --release --workspace --bins
himaq=target/release/himaq

step "doctor"
"$himaq" doctor || true

step "CUDA tests"
cargo test --release -p himaq-learner --test cuda -- --nocapture
cargo test --release -p himaq-common --lib torch_runtime

step "learner benchmark, CPU beside the card"
"$himaq" bench learner --device cuda --seconds 5 | tee "$out/bench-learner.txt"

step "door, $steps macro decisions on the card, then resumed on the CPU"
run=$out/door-cuda
if [ ! -f "$run/config.toml" ]; then
  "$himaq" train --task door --steps "$steps" --actors "$actors" --out "$run" \
    --set run.device=cuda
else
  "$himaq" train --resume "$run" --steps "$steps" --set run.device=cuda || true
fi
"$himaq" train --resume "$run" --steps $((steps + 10000)) --set run.device=cpu
"$himaq" eval "$run"

step "back to the CPU route for this checkout"
bash scripts/setup.sh --cpu
echo "gpu-check: done; figures in $out/gpu-check.log, $out/bench-learner.txt and $run"
