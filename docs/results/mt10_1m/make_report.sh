#!/usr/bin/env bash
# Issue 19's MT10-rand runs to 1M env steps (MOORE, MTSAC; seed 0) -> this folder: rllib report
# (success curve at the evaluated weights' env steps, per-task success, the table at 250k / 500k /
# 750k / 1M), each trial's learning curve with the wall-clock split of every 100k env steps.
#   bash docs/results/mt10_1m/make_report.sh MOORE_TRIAL_DIR MTSAC_TRIAL_DIR [OUT]
# A trial directory is <storage>/<experiment>/<trial>; only its small files are read (no checkpoints).
set -euo pipefail
out=${3:-docs/results/mt10_1m}
runs=$(mktemp -d)/mt10runs
mkdir -p $out && rm -f $out/*.png $out/summary.md $out/aggregates.json  # the report's files; README.md and this script stay
for pair in "moore:${1:?MOORE trial dir}" "mtsac:${2:?MTSAC trial dir}"; do
    name=${pair%%:*} trial=${pair#*:}
    mkdir -p $runs/$name/$(basename "$trial")
    for f in params.json result.json progress.csv provenance.json final_evaluation.json; do
        [ -f "$trial/$f" ] && cp "$trial/$f" $runs/$name/$(basename "$trial")/
    done
    .venv/bin/python benchmarks/learning_curve.py "$trial" --out $out/curve_$name.json --table $out/time_$name.md
done
title="Report: MOORE $1, MTSAC $2"  # the trial directories, not the temporary copy
.venv/bin/rllib report $runs --out $out --marks 250000,500000,750000,1000000 --bootstrap-reps 2000 --bootstrap-seed 0 \
    --title "$title"
