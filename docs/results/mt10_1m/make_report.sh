#!/usr/bin/env bash
# Issue 19's MT10-rand runs to 1M env steps (MOORE, MTSAC; seed 0) -> this folder: rllib report
# (success curve at the evaluated weights' env steps, per-task success, the table at 250k / 500k /
# 750k / 1M), each trial's learning curve with the wall-clock split of every 100k env steps.
#   bash docs/results/mt10_1m/make_report.sh MOORE_TRIAL_DIR MTSAC_TRIAL_DIR [OUT]
# A trial directory is <storage>/<experiment>/<trial>; only its small files are read (no checkpoints).
set -euo pipefail
out=${3:-docs/results/mt10_1m}
mkdir -p $out && rm -f $out/*.png $out/summary.md $out/aggregates.json  # the report's files; README.md and this script stay
for pair in "moore:${1:?MOORE trial dir}" "mtsac:${2:?MTSAC trial dir}"; do
    name=${pair%%:*} trial=${pair#*:}
    .venv/bin/python benchmarks/learning_curve.py "$trial" --out $out/curve_$name.json --table $out/time_$name.md
done
.venv/bin/rllib report "$1" "$2" --out $out --marks 250000,500000,750000,1000000 --bootstrap-reps 2000 --bootstrap-seed 0 \
    --title "Report: MOORE $1, MTSAC $2"
