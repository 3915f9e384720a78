"""The env runners' forward in numpy (rllib_moore/modules/fast/numpy_network.py) against torch's.

1. The actor's forward (no autograd, one thread) at the batch sizes of sampling (one row per
   task) and of the evaluation (up to 16 rows per task), MT3 (k = 2) and MT7 (k = 4), the two
   forms interleaved; these set FastPaths.numpy_max_rows (rllib_moore/modules/fast/settings.py).
2. What a weight sync costs the numpy actor: a new snapshot and its probe against the torch forward.
3. An MT3 env runner sampling 2000 vector steps (the tuned example's batch), numpy_inference
   on and off in alternation, in one process.

    python benchmarks/numpy_inference.py --out benchmarks/results/numpy_inference.json
    python benchmarks/numpy_inference.py --only snapshot --out benchmarks/results/numpy_snapshot.json
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.fast.network import FastPaths, build_network
from rllib_moore.modules.fast.numpy_network import NumpyNetwork
from rllib_moore.provenance import provenance
from timing import median_time, timed


def median_us(fn, repeats: int) -> float:
    return median_time(fn, repeats, warmup=20) * 1e6


def forward_times(rounds: int) -> list[dict]:
    """Median us of the actor's forward, torch and numpy, per (tasks, k, rows)."""
    rows = []
    torch.manual_seed(0)
    for num_tasks, k in ((3, 2), (7, 4)):
        net = build_network(ConvExperts(k, (3, 7, 7)), num_tasks, 7, NetworkConfig(num_experts=k))
        numpy_net = NumpyNetwork(net, FastPaths())
        for batch in (num_tasks, 4 * num_tasks, 16 * num_tasks, 256):
            x = torch.randint(0, 11, (batch, 3, 7, 7)).float()
            task_id = torch.arange(batch) % num_tasks
            x_np, task_np = x.numpy(), task_id.numpy()
            with torch.no_grad():
                error = float(np.abs(numpy_net(x_np, task_np) - net(x, task_id).numpy()).max())
                times = {"torch": [], "numpy": []}
                repeats = 20 if batch >= 100 else 200
                for _ in range(rounds):
                    times["torch"].append(median_us(lambda: net(x, task_id), repeats))
                    times["numpy"].append(median_us(lambda: numpy_net(x_np, task_np), repeats))
            row = {"num_tasks": num_tasks, "k": k, "rows": batch, "max_abs_difference": error,
                   "torch_us": float(np.median(times["torch"])), "numpy_us": float(np.median(times["numpy"]))}
            row["numpy_over_torch"] = row["numpy_us"] / row["torch_us"]
            print(row, flush=True)
            rows.append(row)
    return rows


def snapshot_times(rounds: int) -> list[dict]:
    """Median us of a new numpy snapshot (at every weight sync): taking it, and its probe."""
    rows = []
    torch.manual_seed(0)
    fast = FastPaths()
    for num_tasks, k in ((3, 2), (7, 4)):
        net = build_network(ConvExperts(k, (3, 7, 7)), num_tasks, 7, NetworkConfig(num_experts=k))
        snapshot = NumpyNetwork(net, fast)
        times = {"take": [], "probe": []}
        for _ in range(rounds):
            times["take"].append(median_us(lambda: NumpyNetwork(net, fast), 50))
            times["probe"].append(median_us(lambda: snapshot.check(net, fast.numpy_probe_rows, fast.numpy_probe_tolerance), 50))
        row = {"num_tasks": num_tasks, "k": k, "probe_rows": max(fast.numpy_probe_rows, num_tasks),
               "take_us": float(np.median(times["take"])), "probe_us": float(np.median(times["probe"])),
               "probe_difference": snapshot.check(net, fast.numpy_probe_rows, fast.numpy_probe_tolerance)}
        print(row, flush=True)
        rows.append(row)
    return rows


def sampling_times(rounds: int) -> dict:
    """Seconds for an MT3 env runner to sample 2000 vector steps, numpy_inference on and off."""
    import ray

    from rllib_moore.algorithms import MTPPOConfig
    from rllib_moore.envs import register_envs

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    register_envs()
    algos = {}
    try:
        for flag in (True, False):
            config = MTPPOConfig().environment("minigrid/MT3").rl_module(
                model_config={"method": "moore", "num_experts": 2, "numpy_inference": flag})
            algos[flag] = config.update_from_dict({"evaluation_interval": None, "seed": 0}).build_algo()
        steps = algos[True].config.train_batch_size_per_learner
        times = {"numpy": [], "torch": []}
        for _ in range(rounds):
            for flag, name in ((True, "numpy"), (False, "torch")):
                times[name].append(timed(lambda: algos[flag].env_runner.sample(num_timesteps=steps)))
    finally:
        for algo in algos.values():
            algo.stop()
        ray.shutdown()
    result = {name: float(np.median(t)) for name, t in times.items()}
    return {"env_steps": steps, "numpy_s": result["numpy"], "torch_s": result["torch"],
            "numpy_over_torch": result["numpy"] / result["torch"], "all_s": times}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--only", choices=("snapshot",), help="measure only this part")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    record = {"provenance": provenance(), "machine": {"processor": platform.processor() or platform.machine(), "torch": torch.__version__,
                          "numpy": np.__version__}}
    with threadpool_limits(limits=1, user_api="blas"):
        record["snapshot_at_weight_sync"] = snapshot_times(args.rounds)
        if args.only is None:
            record["actor_forward"] = forward_times(args.rounds)
    if args.only is None:
        record["mt3_sampling_2000_vector_steps"] = sampling_times(args.rounds)
        print(record["mt3_sampling_2000_vector_steps"], flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
