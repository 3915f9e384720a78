#!/usr/bin/env bash
# Issue 21's MiniGrid reports (docs/results/README.md) from the experiment directories of
# `rllib train file` sweeps: copies each finished trial's small files (copy_trials.sh) into one
# tree, runs `rllib report` on it and keeps the tree as OUT/trials.tar.xz (about 45 kB a trial): the report can be remade from the repo,
# `tar -xJf OUT/trials.tar.xz -C DIR && rllib report DIR/runs ...`, when the runs' machine is gone.
#   bash docs/results/minigrid_report.sh OUT MARKS EXPERIMENT_DIR...
# e.g. the MT3 -> MT5 transfer on the novel tasks (STORAGE: the sweep's --storage-path):
#   bash docs/results/minigrid_report.sh docs/results/transfer_mt3_mt5 100000,200000,300000,400000 \
#       STORAGE/mt5-transfer STORAGE/mt5-scratch
set -euo pipefail
out=${1:?OUT: the report folder, e.g. docs/results/mt5}
marks=${2:?MARKS: the env steps of the table columns, e.g. 250000,500000,750000,1000000}
shift 2
[ $# -gt 0 ] || { echo "give at least one experiment directory, e.g. STORAGE/mt5-comparison" >&2; exit 2; }
runs=$(mktemp -d)/runs
n=$(bash "$(dirname "$0")/copy_trials.sh" "$runs" "$@")
[ "$n" -gt 0 ] || { echo "no finished trial (one with final_evaluation.json) in $*; nothing to report" >&2; exit 2; }
# the title names the experiment directories (storage/experiment), not the temporary copy or this machine's paths
title="Report: $(for d in "$@"; do d=$(cd "$d" && pwd); printf '%s ' "$(basename "$(dirname "$d")")/$(basename "$d")"; done)"
title=${title% }
mkdir -p "$out" && rm -f "$out"/*.png "$out/summary.md" "$out/aggregates.json"  # the report's files; README.md stays
tar -C "$(dirname "$runs")" -cJf "$out/trials.tar.xz" runs
.venv/bin/rllib report "$runs" --out "$out" --marks "$marks" --bootstrap-reps 2000 --bootstrap-seed 0 \
    --title "$title"
