#!/usr/bin/env bash
# The finished trials of the MT3 comparison sweep -> docs/results/mt3_comparison.
set -euo pipefail
src=${SRC:-/work/runs/mt3/mt3-comparison}  # the sweep's experiment directory
dst=/tmp/mt3_done/mt3-comparison  # its finished trials' results, without checkpoints
rm -rf /tmp/mt3_done && mkdir -p $dst
for d in $src/MTPPO_*; do
  if [ "$(wc -l < $d/result.json)" -ge 100 ]; then
    mkdir -p $dst/$(basename $d) && cp $d/params.json $d/result.json $d/progress.csv $dst/$(basename $d)/
  fi
done
ls $dst
ckpt() { ls -d $src/*method=$1,seed=0_*/checkpoint_* | sort | tail -1; }
out=${1:-docs/results/mt3_comparison}
mkdir -p $out && rm -f $out/*.png $out/summary.md $out/moe_checkpoint.md  # the report's files; README.md and this script stay
.venv/bin/rllib report $dst --out $out --marks 150000,300000,450000,600000 --checkpoint "$(ckpt moore)"
.venv/bin/rllib report $dst --out /tmp/moe_ckpt_report --marks 600000 --checkpoint "$(ckpt moe)" > /dev/null
sed -n '/^## Checkpoint/,$p' /tmp/moe_ckpt_report/summary.md > $out/moe_checkpoint.md
cp /tmp/moe_ckpt_report/task_weights_pca.png $out/moe_task_weights_pca.png
