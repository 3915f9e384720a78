#!/usr/bin/env bash
# Issue 20's MT3 learning check in one report: CARE, FiLM, Soft-Modules, PaCo (seeds 0-2, the sweep
# tuned_examples/sweeps/minigrid_mt3_new_methods.yaml run with `rllib train file`) next to MOORE,
# MOE and MTPPO (seeds 0-4, the session-9 records benchmarks/results/mt3_*_seed*_session9.json).
#   bash docs/results/mt3_new_methods/make_report.sh SWEEP_EXPERIMENT_DIR [OUT] [BOOTSTRAP_REPS]
# SWEEP_EXPERIMENT_DIR: <storage>/mt3-new-methods; only each trial's params.json, result.json,
# provenance.json and final_evaluation.json (the final weights' evaluation, the curve's last point) are read.
set -euo pipefail
sweep=${1:?the sweep experiment directory, e.g. ~/ray_results/mt3-new-methods}
out=${2:-docs/results/mt3_new_methods}
reps=${3:-2000}
runs=$(mktemp -d)/mt3runs
.venv/bin/python benchmarks/results_to_tune.py benchmarks/results/mt3_{moore,moe,mtppo}_seed{0,1,2,3,4}_session9.json --out $runs
mkdir -p $out && rm -f $out/*.png $out/summary.md $out/aggregates.json  # the report's files; README.md and this script stay
.venv/bin/rllib report $runs "$sweep" --out $out --marks 150000,300000,450000,600000 --bootstrap-reps $reps --bootstrap-seed 0
