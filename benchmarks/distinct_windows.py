"""ConvExperts' forward on distinct 4x4 windows against the dense convolution, on MiniGrid views.

The views come from random-action rollouts of the MT3 tasks (resets included). For each batch
size: the fraction of distinct windows, and the median ms of the forward (no grad) and of the
forward + backward, dense and on windows interleaved in one process, with the learner's 2 torch
threads. These set FastPaths.distinct_windows_min_rows (rllib_moore/modules/fast/settings.py).

    python benchmarks/distinct_windows.py --out benchmarks/results/distinct_windows.json
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
import torch

from rllib_moore.envs import get_task_set
from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.fast.conv import distinct_windows
from rllib_moore.modules.fast.network import ConvPaths, FastPaths
from rllib_moore.provenance import provenance
from timing import median_time


def mt3_views(count: int, seed: int = 0) -> torch.Tensor:
    """count views [count, 3, 7, 7] of random MT3 rollouts, the tasks in turn."""
    task_set = get_task_set("minigrid/MT3")
    rng = np.random.default_rng(seed)
    envs = [task_set.make(task) for task in range(task_set.num_tasks)]
    obs = [env.reset(seed=seed + task)[0] for task, env in enumerate(envs)]
    views = []
    while len(views) < count:
        for task, env in enumerate(envs):
            views.append(obs[task]["obs"])
            obs[task], _, terminated, truncated, _ = env.step(int(rng.integers(7)))
            if terminated or truncated:
                obs[task], _ = env.reset()
    return torch.from_numpy(np.stack(views[:count]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    views = mt3_views(6000)
    experts = ConvExperts(2, (3, 7, 7))

    fast = FastPaths()

    def on_windows(x: torch.Tensor) -> torch.Tensor:
        return ConvPaths(fast)(experts, x)  # the windows where they repeat enough, else dense

    forwards = {"dense": experts, "windows": on_windows}
    rows_out = []
    for rows in (64, 128, 192, 256, 768, 2000, 6000):
        x = views[torch.randperm(len(views))[:rows]]
        windows, index = distinct_windows(x, max_fraction=1.0)
        grad = torch.randn(rows, 2, 1024)
        repeats = 5 if rows > 2000 else 20
        times = {f"{name}_{kind}": [] for name in forwards for kind in ("no_grad_ms", "fwd_bwd_ms")}
        for _ in range(args.rounds):
            for name, forward in forwards.items():
                with torch.no_grad():
                    times[f"{name}_no_grad_ms"].append(1e3 * median_time(lambda: forward(x), repeats))
                if rows <= 2000:
                    times[f"{name}_fwd_bwd_ms"].append(1e3 * median_time(lambda: forward(x).backward(grad), repeats))
        row = {"rows": rows, "windows": len(index), "distinct_windows": len(windows),
               "distinct_fraction": len(windows) / len(index), "window_path_taken": distinct_windows(x, fast.distinct_windows_max_fraction) is not None}
        row.update({name: float(np.median(t)) for name, t in times.items() if t})
        print(row, flush=True)
        rows_out.append(row)
    record = {"provenance": provenance(), "machine": {"processor": platform.processor() or platform.machine(), "torch": torch.__version__,
                          "threads": args.threads}, "k": 2, "batches": rows_out}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
