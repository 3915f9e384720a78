"""Runs one seed of a MiniGrid tuned example and writes JSON: wall-clock, env steps per second,
and the evaluation return (mean and per task) at every iteration.

    python benchmarks/minigrid_ppo.py --file tuned_examples/minigrid_mt3_moore.yaml --seed 0 \
        --out benchmarks/results/mt3_moore_seed0.json

The JSON is rewritten after every iteration, so a cut run keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from rllib_moore.provenance import provenance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--file", default="tuned_examples/minigrid_mt3_moore.yaml")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=None, help="default: the file's stop")
    parser.add_argument("--local-mode", action="store_true", help="evaluation in the driver, after training")
    parser.add_argument("--num-cpus", type=int, default=2)
    parser.add_argument("--learner-threads", type=int, default=None, help="override the file's learner_num_threads")
    parser.add_argument("--num-env-runners", type=int, default=None, help="sampling env runners (default: the file's)")
    parser.add_argument("--num-learners", type=int, default=None,
                        help="RLlib learners, one CPU and --learner-threads threads each (default: the file's)")
    parser.add_argument("--restore", default=None,
                        help="start from this checkpoint (of the same file): times late iterations, whose "
                             "evaluation episodes are short")
    parser.add_argument("--config", default=None,
                        help="JSON of config keys to override, merged as `rllib train file --config` does, "
                             "e.g. '{\"model_config\": {\"compiled_mixing\": false}}'")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    import ray
    import torch

    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.spec import Overrides, load_experiments, param_space, parse_json_object
    from rllib_moore.envs import register_envs

    config_override = parse_json_object("--config", args.config, '{"seed": 1}') if args.config else None
    (name, spec), = load_experiments(args.file, Overrides(config=config_override)).items()
    space = param_space(spec, Path.cwd() / "ray_results", local_mode=args.local_mode)
    config = ALGORITHMS[spec["run"]].get_default_config().update_from_dict(space)
    config.debugging(seed=args.seed)
    if args.learner_threads:
        config.learner_num_threads = args.learner_threads
    if args.num_env_runners is not None:
        config.env_runners(num_env_runners=args.num_env_runners)
    if args.num_learners is not None:
        config.learners(num_learners=args.num_learners)
    iterations = args.iterations or spec.get("stop", {}).get("training_iteration", 100)

    ray.init(address="local", num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    register_envs()
    algo = config.build_algo()
    if args.restore:
        algo.restore_from_path(Path(args.restore).resolve())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "provenance": provenance(),
        "experiment": name, "file": args.file, "seed": args.seed, "iterations_planned": iterations,
        "machine": {"cpus": args.num_cpus, "processor": platform.processor() or platform.machine(),
                    "torch": torch.__version__},
        "model_config": dict(config.model_config), "local_mode": args.local_mode,
        "learner_num_threads": config.learner_num_threads, "num_env_runners": config.num_env_runners,
        "num_learners": config.num_learners,
        "restored_from": args.restore, "config_override": args.config, "iterations": [],
    }
    start = time.perf_counter()
    eval_steps = 0
    for _ in range(iterations):
        result = algo.train()
        ev = result["evaluation"]["env_runners"]
        eval_steps += int(ev["num_env_steps_sampled"])
        record["iterations"].append({
            "iteration": result["training_iteration"],
            "wall_s": time.perf_counter() - start,
            "time_this_iter_s": result["time_this_iter_s"],
            "env_steps": int(result["num_env_steps_sampled_lifetime"]),
            "eval_env_steps": int(ev["num_env_steps_sampled"]),
            "eval_return_mean": ev["episode_return_mean"],
            "eval_return_per_task": {k: v["episode_return_mean"] for k, v in ev["per_task"].items()},
            "train_return_per_task": {
                k: v["episode_return_mean"] for k, v in result["env_runners"].get("per_task", {}).items()
            },
            "entropy_per_task": result["learners"]["default_policy"].get("entropy_per_task", {}),
            "timers_s": {k: v for k, v in result["timers"].items() if isinstance(v, float)},
        })
        record["summary"] = summarise(record["iterations"], eval_steps)
        out.write_text(json.dumps(record, indent=1))
        last = record["iterations"][-1]
        print(f"it {last['iteration']} {last['env_steps']} steps eval {last['eval_return_mean']:.3f} "
              f"{last['time_this_iter_s']:.1f} s (total {last['wall_s']:.0f} s)", flush=True)
    algo.stop()
    ray.shutdown()


def summarise(its: list[dict], eval_steps: int) -> dict:
    """Wall-clock, steps per second, and the learning figures of the issue."""
    wall = its[-1]["wall_s"]
    steps = its[-1]["env_steps"]
    at_450k = min(its, key=lambda r: abs(r["env_steps"] - 450_000))
    return {
        "wall_s": wall,
        "iterations_done": len(its),
        "median_iteration_s": float(np.median([r["time_this_iter_s"] for r in its])),
        "train_env_steps": steps,
        "eval_env_steps": eval_steps,
        "train_env_steps_per_s": steps / wall,
        "all_env_steps_per_s": (steps + eval_steps) / wall,
        "eval_return_at_450k": {"env_steps": at_450k["env_steps"], "mean": at_450k["eval_return_mean"],
                                "per_task": at_450k["eval_return_per_task"]},
        "eval_return_last10_mean": float(np.mean([r["eval_return_mean"] for r in its[-10:]])),
    }


if __name__ == "__main__":
    main()
