#!/usr/bin/env bash
# benchmarks/results/mt3_{moore,moe,mtppo}_seed{0..4}_session9.json -> docs/results/mt3 (rllib report, rliable).
set -euo pipefail
runs=$(mktemp -d)/mt3runs  # the records laid out as trial directories (params.json, result.json)
.venv/bin/python benchmarks/results_to_tune.py benchmarks/results/mt3_{moore,moe,mtppo}_seed{0,1,2,3,4}_session9.json --out $runs
out=${1:-docs/results/mt3}
mkdir -p $out && rm -f $out/*.png $out/summary.md $out/aggregates.json  # the report's files; README.md and this script stay
.venv/bin/rllib report $runs --out $out --marks 150000,300000,450000,600000 --bootstrap-reps 2000 --bootstrap-seed 0
