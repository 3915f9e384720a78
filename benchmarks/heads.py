"""Multi-head output functions: MultiHead's two forms, grouped by task and every head on every
sample (batched matmuls over the stacked weights). Writes JSON with the median forward (no
autograd) and forward+backward times, which set FastPaths.all_heads_max_rows_x_heads
(rllib_moore/modules/fast/network.py). MultiHead.forward is the every-head form.

    python benchmarks/heads.py --out benchmarks/results/heads.json
"""

from __future__ import annotations

import argparse
import functools
import json

import torch

from rllib_moore.modules.fast.heads import forward_grouped
from rllib_moore.modules.fast.network import FastPaths
from rllib_moore.modules.heads import MultiHead
from rllib_moore.provenance import provenance
from timing import median_time


def median_ms(fn, repeats: int) -> float:
    return median_time(fn, repeats) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (env runners use 1, the learner 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for num_tasks in (3, 7):
        head = MultiHead(num_tasks, 1024, 7, hidden=128)
        for batch in (3, 7, 16, 48, 768):
            v = torch.randn(batch, 1024)
            task_id = torch.arange(batch) % num_tasks  # one row per task and vector step, as the env runners sample
            assert torch.allclose(forward_grouped(head, v, task_id), head(v, task_id), atol=1e-5)
            repeats = 30 if batch == 768 else 300
            row = {"num_tasks": num_tasks, "batch": batch}
            for name in ("forward_grouped", "forward_all_heads"):
                fn = functools.partial(forward_grouped, head) if name == "forward_grouped" else head.forward
                with torch.no_grad():
                    row[f"{name}_ms"] = median_ms(lambda: fn(v, task_id), repeats)
                row[f"{name}_with_backward_ms"] = median_ms(lambda: fn(v, task_id).sum().backward(), repeats)
            row["all_heads_over_grouped_forward"] = row["forward_all_heads_ms"] / row["forward_grouped_ms"]
            rows.append(row)
            print(row, flush=True)
    with open(args.out, "w") as f:
        json.dump({"provenance": provenance(), "threads": args.threads, "all_heads_max_rows_x_heads": FastPaths().all_heads_max_rows_x_heads, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
