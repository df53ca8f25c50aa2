#!/usr/bin/env bash
# Copies the small files of finished runs into the repository's results/, so that
# the figures they back survive the machine: config.toml, provenance.jsonl (git
# revision and machine of each sitting), metrics.jsonl, eval/*.json and *.md, the
# best round's evaluation.json, plots/*.svg, and the codebooks' pretraining
# config.toml, summary.json and metrics.jsonl. No checkpoint, no replay.
#
# Usage: scripts/archive.sh --to results/<task>/<batch> [--revision REV] RUN...
#   --revision REV  for a run folder without provenance.jsonl (started by an
#                   older build): the git revision that produced it
# Each RUN goes to <to>/<RUN's folder name>/; an archive.json beside its files
# says when and from where it was archived.
set -euo pipefail
to=
revision=
runs=()
while [ $# -gt 0 ]; do
  case "$1" in
    --to) to=$2; shift 2 ;;
    --revision) revision=$2; shift 2 ;;
    -h|--help) sed -n '2,12p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "archive.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    *) runs+=("$1"); shift ;;
  esac
done
[ -n "$to" ] || { echo "archive.sh: --to DIR is needed" >&2; exit 2; }
[ ${#runs[@]} -gt 0 ] || { echo "archive.sh: no run folder given" >&2; exit 2; }

copy() { # source-file destination-folder
  if [ -f "$1" ]; then
    mkdir -p "$2"
    cp "$1" "$2/"
  fi
}

for run in "${runs[@]}"; do
  run=${run%/}
  [ -f "$run/config.toml" ] || { echo "archive.sh: $run is not a run folder (no config.toml)" >&2; exit 1; }
  dest=$to/$(basename "$run")
  rm -rf "$dest"
  mkdir -p "$dest"
  for f in config.toml provenance.jsonl metrics.jsonl summary.json source.json; do
    copy "$run/$f" "$dest"
  done
  for f in "$run"/eval/*.json "$run"/eval/*.md; do copy "$f" "$dest/eval"; done
  for f in "$run"/plots/*.svg; do copy "$f" "$dest/plots"; done
  copy "$run/checkpoints/best/evaluation.json" "$dest/checkpoints/best"
  pretrained=$(sed -n 's/^pretrained = "\(.*\)"$/\1/p' "$run/config.toml" | head -n 1)
  if [ -n "$pretrained" ] && [ -d "$pretrained" ]; then
    for f in config.toml provenance.jsonl summary.json metrics.jsonl; do
      copy "$pretrained/$f" "$dest/pretrain"
    done
  fi
  if [ ! -f "$run/provenance.jsonl" ] && [ -n "$revision" ]; then
    recorded="\"$revision\""
  else
    recorded=null
  fi
  cat >"$dest/archive.json" <<JSON
{
  "archived": "$(date -u +%Y-%m-%dT%H:%M:%SZ)",
  "from": "$(cd "$run" && pwd)",
  "git_revision_given": $recorded,
  "cpu": "$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1)",
  "cores": $(nproc)
}
JSON
  echo "archived $run -> $dest ($(du -sh "$dest" | cut -f1))"
done
