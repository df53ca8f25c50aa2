#!/usr/bin/env bash
# The paper's protocol on one task, as a resumable batch: for every seed, the
# codebooks (pretrained once per seed and level count, shared by the agents that
# use them), then each agent's run to the budget, its evaluation (latest and best
# policy and the codebook's random codes, 100 episodes each) and `himaq report`
# over every run evaluated so far.
#
# Run it again after a stop (Ctrl-C, a reboot, a session's end) and it goes on
# where it was: finished pretraining runs are reused, stopped training runs are
# resumed with `himaq train --resume`, finished ones are only evaluated again
# when they have trained since. Nothing is deleted: a folder that never reached
# its first checkpoint is moved aside (`*.incomplete-<time>`) and started afresh.
#
# Usage: scripts/protocol.sh [options] [-- himaq train flags for new runs]
#   --task T          door (default), hammer, pen or relocate
#   --seeds "S ..."   "1 10 100" (the paper's)
#   --agents "A ..."  "himaq-rlpd maq-rlpd himaq-sac himaq-iql"; an agent is
#                     himaq|maq (2 or 1 codebook levels) - rlpd|sac|iql
#   --protocol P      paper (MAQ's code, the default) or ours (docs/protocol.md)
#   --steps N         macro decisions per run, 1000000 (MAQ's count)
#   --episodes N      evaluation episodes per policy, 100 (MAQ's)
#   --out DIR         runs/protocol-<task>
#   --codebooks DIR   where the codebooks are kept and looked for, <out>/pretrain
#                     (batches that share codebooks name the same folder)
#   --pretrain-set K=V  a configuration override of the codebook pretraining
#                     (repeatable; give such codebooks a --codebooks of their own)
#   --dry-run         print the commands that would run, run none
# Flags after `--` go to every new `himaq train`, e.g.
#   scripts/protocol.sh --seeds "1 10" -- --set sac.critic_layer_norm=true --actors 2
# (a resumed run keeps the configuration it was started with).
#
# The `himaq` binary: $HIMAQ if set, else set-up and a release build of this
# checkout. Demos come from where `himaq` looks for them (HIMAQ_DEMOS, config).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

task=door
seeds="1 10 100"
agents="himaq-rlpd maq-rlpd himaq-sac himaq-iql"
steps=1000000
episodes=100
out=
codebooks_root=
protocol=paper
pretrain_flags=()
dry_run=0
train_flags=()
while [ $# -gt 0 ]; do
  case "$1" in
    --task) task=$2; shift 2 ;;
    --seeds) seeds=$2; shift 2 ;;
    --agents) agents=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --protocol) protocol=$2; shift 2 ;;
    --codebooks) codebooks_root=$2; shift 2 ;;
    --pretrain-set) pretrain_flags+=(--set "$2"); shift 2 ;;
    --dry-run) dry_run=1; shift ;;
    --) shift; train_flags=("$@"); break ;;
    -h|--help) sed -n '2,33p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "protocol.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
out=${out:-runs/protocol-$task}
codebooks_root=${codebooks_root:-$out/pretrain}
case "$protocol" in
  paper|ours) ;;
  *) echo "protocol.sh: --protocol is paper or ours, not '$protocol'" >&2; exit 2 ;;
esac
case "$steps$episodes" in
  *[!0-9]*) echo "protocol.sh: --steps and --episodes take whole numbers" >&2; exit 2 ;;
esac

if [ -n "${HIMAQ:-}" ]; then
  himaq=$HIMAQ
elif [ "$dry_run" = 1 ]; then
  himaq=himaq
else
  (cd "$repo" && bash scripts/setup.sh && cargo build --release --workspace --bins)
  himaq=$repo/target/release/himaq
fi

# `himaq train` takes Ctrl-C as "checkpoint and exit 0"; bash would then carry on
# with the next command, so remember the interrupt and stop after that command.
interrupted=0
trap 'interrupted=1' INT
stop_if_interrupted() {
  if [ "$interrupted" = 1 ]; then
    echo "protocol.sh: interrupted; run the same command again to go on" >&2
    exit 130
  fi
}

say() { printf '\n== %s\n' "$*" >&2; }
run() {
  printf '+' >&2; printf ' %q' "$@" >&2; printf '\n' >&2
  if [ "$dry_run" = 0 ]; then "$@"; fi
  stop_if_interrupted
}
# A folder that holds a started but unusable run is kept, under another name.
move_aside() {
  local aside
  aside="$1.incomplete-$(date +%Y%m%d-%H%M%S)"
  echo "protocol.sh: $1 never finished its first stage; moved to $aside" >&2
  run mv "$1" "$aside"
}
# Macro decisions a run has checkpointed (0 when it has no checkpoint): the first
# `macro_decisions` of checkpoints/resume/state.json is the run's counter.
decisions_done() {
  local state=$1/checkpoints/resume/state.json
  [ -f "$state" ] || { echo 0; return; }
  sed -n 's/^ *"macro_decisions": *\([0-9][0-9]*\).*/\1/p' "$state" | head -n 1
}

# Sets $levels and $algo from an agent's name.
agent_parts() {
  case "$1" in
    himaq-rlpd|himaq-sac|himaq-iql) levels=2 ;;
    maq-rlpd|maq-sac|maq-iql) levels=1 ;;
    *) echo "protocol.sh: unknown agent '$1' (himaq|maq - rlpd|sac|iql, e.g. maq-rlpd)" >&2; exit 2 ;;
  esac
  algo=${1#*-}
}
for agent in $agents; do agent_parts "$agent"; done
for seed in $seeds; do
  case "$seed" in
    ''|*[!0-9]*) echo "protocol.sh: seed '$seed' is not a whole number" >&2; exit 2 ;;
  esac
done

# Sets $codebooks to the folder of the task's codebooks with $1 levels for seed $2,
# pretraining them first when they are missing (not in a $(...) subshell: an
# interrupt there would not stop this script).
declare -A pretrained_here=()
pretrain_codebooks() {
  codebooks=$codebooks_root/$task-l$1-s$2
  [ "$protocol" = paper ] || codebooks=$codebooks-$protocol
  if [ ! -f "$codebooks/checkpoints/codebook.json" ] && [ -z "${pretrained_here[$codebooks]:-}" ]; then
    if [ -e "$codebooks" ]; then move_aside "$codebooks"; fi
    say "pretraining $task codebooks, $1 level(s), seed $2"
    run "$himaq" pretrain --task "$task" --levels "$1" --seed "$2" --protocol "$protocol" \
      --out "$codebooks" "${pretrain_flags[@]}"
    pretrained_here[$codebooks]=1
    if [ "$dry_run" = 0 ] && [ ! -f "$codebooks/checkpoints/codebook.json" ]; then
      echo "protocol.sh: pretraining stopped before writing $codebooks/checkpoints/codebook.json" >&2
      exit 1
    fi
  fi
}

train_to_budget() { # agent seed
  local agent=$1 seed=$2 dir flags=()
  agent_parts "$agent"
  case "$algo" in
    rlpd|iql)
      pretrain_codebooks "$levels" "$seed"
      flags=(--pretrained "$codebooks")
      ;;
    # The paper's SAC codebooks are smaller (H 8, K 8, alpha 2): the run
    # pretrains its own inside its folder.
    sac) flags=(--levels "$levels" --set codebook.horizon=8 --set codebook.k=8 --set codebook.alpha=2) ;;
  esac
  dir=$out/$agent-s$seed
  if [ -f "$dir/config.toml" ] && [ ! -f "$dir/checkpoints/resume/state.json" ]; then
    move_aside "$dir"
  fi
  if [ ! -f "$dir/config.toml" ]; then
    say "$agent, seed $seed: new run"
    run "$himaq" train --task "$task" --algo "$algo" --seed "$seed" --steps "$steps" \
      --protocol "$protocol" --out "$dir" "${flags[@]}" "${train_flags[@]}"
  elif [ "$(decisions_done "$dir")" -lt "$steps" ]; then
    say "$agent, seed $seed: resuming at $(decisions_done "$dir") of $steps decisions"
    run "$himaq" train --resume "$dir" --steps "$steps"
  fi
  # `himaq train` exits 0 when stopped (it checkpoints first), and a signal
  # may not reach this script (a background job ignores SIGINT): the counter
  # says whether the run got to its budget.
  if [ "$dry_run" = 0 ] && [ "$(decisions_done "$dir")" -lt "$steps" ]; then
    echo "protocol.sh: $dir stopped at $(decisions_done "$dir") of $steps decisions; run the same command again to go on" >&2
    exit 130
  fi
  # Evaluate when the checkpoint is newer than the last complete evaluation (the
  # stamp is touched last): the latest policy (himaq eval writes eval/latest.*),
  # IQL's offline-stage policy (eval/offline.*), the codebook with codes drawn at
  # random (eval/random-codes.*, the floor without RL: a report row of its own)
  # and the best (eval/eval.*, which the report reads).
  local stamp=$dir/eval/protocol.done
  if [ "$dry_run" = 1 ] || [ "$dir/checkpoints/resume/state.json" -nt "$stamp" ]; then
    say "$agent, seed $seed: evaluating"
    run "$himaq" eval "$dir" --episodes "$episodes" --checkpoint latest
    if [ -f "$dir/checkpoints/offline/policy.safetensors" ]; then
      run "$himaq" eval "$dir" --episodes "$episodes" --checkpoint offline
    fi
    run "$himaq" eval "$dir" --episodes "$episodes" --random-codes
    run "$himaq" eval "$dir" --episodes "$episodes"
    run touch "$stamp"
    report
  fi
}

# The report over every run of the batch evaluated so far (by this call or an
# earlier one), so that a stopped batch has one.
reported=0
report() {
  local evaluated=() seed agent
  reported=1
  for seed in $seeds; do
    for agent in $agents; do
      if [ "$dry_run" = 1 ] || [ -f "$out/$agent-s$seed/eval/protocol.done" ]; then
        evaluated+=("$out/$agent-s$seed")
      fi
    done
  done
  say "report over ${#evaluated[@]} run(s)"
  if [ ${#evaluated[@]} -gt 0 ]; then
    run "$himaq" report "${evaluated[@]}" --out "$out/report"
  fi
}

for seed in $seeds; do
  for agent in $agents; do
    train_to_budget "$agent" "$seed"
  done
done
# A call that evaluated something has reported after its last evaluation, over
# every run evaluated so far; only a call with nothing to evaluate reports here.
[ "$reported" = 1 ] || report
