#!/usr/bin/env bash
# The protocol ablation on door (docs/protocol.md): HiMAQ+RLPD under the `paper`
# preset, then with each of rows 1-4 switched to `ours` alone, then the `paper`
# preset with LayerNorm critics; MAQ+RLPD under `paper` beside it. Every variant
# is a scripts/protocol.sh batch of its own folder, so the whole list is
# resumable: run the same command again after a stop and it goes on where it
# was, finished variants only re-reported. A report over every variant run so
# far is written to <out>/report.
#
# Usage: scripts/ablation.sh [--seeds "1 10 100"] [--steps 300000] [--out DIR]
#                            [--only "VARIANT ..."] [--dry-run]
# Variants, in the order they run: paper, row1, row2, row3, row4, layernorm, maq.
# The paper variant's folder is <out>/paper, which the full protocol can resume to
# 1e6 decisions (scripts/protocol.sh --out <out>/paper --steps 1000000).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

seeds="1 10 100"
steps=300000
out=runs/ablation-door
only="paper row1 row2 row3 row4 layernorm maq"
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seeds) seeds=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --only) only=$2; shift 2 ;;
    --dry-run) extra+=(--dry-run); shift ;;
    -h|--help) sed -n '2,15p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "ablation.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

# protocol.sh arguments of each variant; the codebooks are shared but for row 4,
# whose switch (tch's initialisation) reaches the VQ-VAE too.
variant_args() {
  local common=(--task door --seeds "$seeds" --steps "$steps" "${extra[@]}")
  local shared=(--codebooks "$out/pretrain")
  case "$1" in
    paper) echo "${common[*]@Q} ${shared[*]@Q} --agents himaq-rlpd --out ${out@Q}/paper -- --actors 2" ;;
    row1) echo "${common[*]@Q} ${shared[*]@Q} --agents himaq-rlpd --out ${out@Q}/row1 -- --actors 2 --set sac.updates_per_decision=1.0" ;;
    row2) echo "${common[*]@Q} ${shared[*]@Q} --agents himaq-rlpd --out ${out@Q}/row2 -- --actors 2 --set train.time_limit=bootstrap" ;;
    row3) echo "${common[*]@Q} ${shared[*]@Q} --agents himaq-rlpd --out ${out@Q}/row3 -- --actors 2 --set rlpd.human_transitions=macro" ;;
    row4) echo "${common[*]@Q} --codebooks ${out@Q}/pretrain-tch --pretrain-set run.init=tch --agents himaq-rlpd --out ${out@Q}/row4 -- --actors 2 --set run.init=tch" ;;
    layernorm) echo "${common[*]@Q} ${shared[*]@Q} --agents himaq-rlpd --out ${out@Q}/layernorm -- --actors 2 --set sac.critic_layer_norm=true" ;;
    maq) echo "${common[*]@Q} ${shared[*]@Q} --agents maq-rlpd --out ${out@Q}/paper -- --actors 2" ;;
    *) echo "ablation.sh: unknown variant '$1' (paper row1 row2 row3 row4 layernorm maq)" >&2; exit 2 ;;
  esac
}

for variant in $only; do variant_args "$variant" >/dev/null; done
for variant in $only; do
  printf '\n=== ablation: %s\n' "$variant" >&2
  eval "set -- $(variant_args "$variant")"
  bash "$repo/scripts/protocol.sh" "$@"
done

runs=()
for dir in "$out"/*/; do
  for run in "$dir"*-s*/; do
    [ -f "$run/eval/protocol.done" ] && runs+=("${run%/}")
  done
done
if [ ${#runs[@]} -gt 0 ] && [ ${#extra[@]} -eq 0 ]; then
  "${HIMAQ:-$repo/target/release/himaq}" report "${runs[@]}" --out "$out/report"
fi
