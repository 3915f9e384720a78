#!/usr/bin/env bash
# Packs the finished trials' small files of sweep storages into docs/results/in_progress/<storage>.tar.xz
# (a finished trial has final_evaluation.json; no checkpoints). From the repository root:
#   bash docs/results/in_progress/pack.sh STORAGE...   e.g. RESULTS/transfer_mt3_mt5 RESULTS/transfer_mt5_mt7
set -euo pipefail
[ $# -gt 0 ] || { echo "give at least one sweep storage (its --storage-path), e.g. RESULTS/transfer_mt3_mt5" >&2; exit 2; }
here=$(cd "$(dirname "$0")" && pwd)
for storage in "$@"; do
    [ -d "$storage" ] || { echo "no storage directory '$storage'; give a sweep's --storage-path" >&2; exit 2; }
    name=$(basename "$storage")
    tree=$(mktemp -d)/$name
    n=$(bash "$here/../copy_trials.sh" "$tree" "$storage"/*/)
    [ "$n" -gt 0 ] || { echo "$name: no finished trial yet; nothing packed"; continue; }
    tar -C "$(dirname "$tree")" -cJf "$here/$name.tar.xz" "$name"
    echo "$name: $n finished trials -> $here/$name.tar.xz"
done
