#!/usr/bin/env bash
# Copies the small files of every finished trial (one with final_evaluation.json) of experiment
# directories into DEST/<experiment>/<trial>/: params.json, result.json, final_evaluation.json,
# provenance.json; no checkpoints. Prints how many trials it copied.
#   bash docs/results/copy_trials.sh DEST EXPERIMENT_DIR...
set -euo pipefail
dest=${1:?DEST: the folder to copy into}
shift
[ $# -gt 0 ] || { echo "give at least one experiment directory, e.g. STORAGE/mt5-comparison" >&2; exit 2; }
copied=0
for experiment in "$@"; do
    [ -d "$experiment" ] || { echo "no experiment directory '$experiment'; give <storage>/<experiment> of the sweep" >&2; exit 2; }
    for trial in "$experiment"/*/; do
        [ -f "$trial/final_evaluation.json" ] || continue
        copy=$dest/$(basename "$experiment")/$(basename "$trial")
        mkdir -p "$copy"
        for f in params.json result.json final_evaluation.json provenance.json; do
            if [ -f "$trial/$f" ]; then cp "$trial/$f" "$copy/"; fi
        done
        copied=$((copied + 1))
    done
done
echo "$copied"
