"""Memory and time of the paper's evaluation on Meta-World, by eval_envs_per_task. Writes JSON.

    python benchmarks/eval_memory.py --out benchmarks/results/eval_memory.json

Each setting runs in a fresh process: the resident memory (RSS) after building the evaluator's
envs minus before, and the wall-clock of one evaluation round (10 episodes per task, an untrained
MOORE actor, k = 4) on MT10.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from rllib_moore.provenance import provenance

SETTINGS = [None, 5, 2, 1]  # envs per task (None: one env per episode, all at once)


def rss_mb() -> float:
    """Resident memory of this process in MB (Linux /proc)."""
    with open("/proc/self/status") as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    return kb / 1024


def measure(benchmark: str, envs_per_task: int | None, episodes: int) -> dict:
    """In this process: build the evaluator, one evaluation round; memory and time."""
    import numpy as np
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from rllib_moore.algorithms.evaluation import PerTaskEvaluator
    from rllib_moore.envs import get_task_set
    from rllib_moore.modules.sac_module import MooreSACTorchRLModule

    torch.manual_seed(0)
    task_set = get_task_set(f"metaworld/{benchmark}-rand")
    probe = task_set.make(0)
    module = RLModuleSpec(module_class=MooreSACTorchRLModule, observation_space=probe.observation_space,
                          action_space=probe.action_space, model_config={"method": "moore", "num_experts": 4},
                          inference_only=True).build()
    probe.close()
    before = rss_mb()
    slots = list(range(task_set.num_tasks * episodes))
    evaluator = PerTaskEvaluator(task_set, episodes, slots, seed=0, envs_per_task=envs_per_task)
    built = rss_mb()
    start = time.perf_counter()
    out = evaluator.run(module)
    seconds = time.perf_counter() - start
    return {"envs_per_task": envs_per_task, "envs": len({id(e) for e in evaluator.slot_envs}),
            "env_memory_mb": round(built - before, 1), "rss_after_run_mb": round(rss_mb(), 1),
            "eval_round_s": round(seconds, 2), "episodes": len(slots), "env_steps": out["steps"],
            "return_mean": float(np.mean(out["return"]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--benchmark", default="MT10", choices=["MT10", "MT50"])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one setting, print JSON
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(measure(args.benchmark, None if args.one == "None" else int(args.one), args.episodes)))
        return
    runs = []
    for setting in SETTINGS:
        out = subprocess.run([sys.executable, __file__, "--out", args.out, "--benchmark", args.benchmark,
                              "--episodes", str(args.episodes), "--one", str(setting)],
                             capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(runs[-1], flush=True)
    result = {"provenance": provenance(), "benchmark": args.benchmark, "episodes_per_task": args.episodes, "cpus": os.cpu_count(), "runs": runs}
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
