"""Per-update time of every method on MT10: the MTSAC update (twin critics, actor, per-task alpha,
target update) on a task-balanced batch of 1280 rows (128 per task), side by side with MOORE. Writes JSON.

    python benchmarks/methods_update.py --out benchmarks/results/methods_update.json

One learner per method, each with the network of tuned_examples/sweeps/mt10_methods.yaml (MOORE
and MOE k = 4, multi-head; MTSAC one expert, single head, the task id in the state; CARE k = 4;
FiLM; Soft-Modules 2 x 2 x 256, single head; PaCo K = 5 with its maskout), all on the same replay
of random transitions (the update's cost does not depend on their values). The methods are timed
in turn within every round (interleaved: each round's load is the same for all), each round
`--updates-per-call` updates in one Learner.update, as MTSAC.training_step calls it. The ratio to
MOORE is the median over rounds of each round's time / MOORE's time in that round.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics

import numpy as np
import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

from rllib_moore.algorithms import MTSACConfig
from rllib_moore.algorithms.replay import TaskBalancedReplay
from rllib_moore.envs.multitask import register_envs, task_set_of
from rllib_moore.provenance import provenance
from timing import timed

TASK_SET = "metaworld/MT10-rand"
# The sweep's network of each method (tuned_examples/sweeps/mt10_methods.yaml).
METHODS = {
    "moore": {"method": "moore", "num_experts": 4, "heads": "multi"},
    "moe": {"method": "moe", "num_experts": 4, "heads": "multi"},
    "mtsac": {"method": "single_expert", "heads": "single", "task_id_in_input": True},
    "care": {"method": "care", "num_experts": 4, "heads": "multi"},
    "film": {"method": "film", "heads": "multi"},
    "soft_modules": {"method": "soft_modules", "heads": "single"},
    "paco": {"method": "paco", "num_parameter_sets": 5},
}


def learner_config(model_config: dict, threads: int) -> MTSACConfig:
    """The MT10 MTSAC config of one method, seed 0."""
    cfg = MTSACConfig().environment(TASK_SET).rl_module(model_config=model_config)
    cfg.update_from_dict({"learner_num_threads": threads, "seed": 0})
    cfg.validate()
    return cfg


def random_replay(num_tasks: int, obs_dim: int, act_dim: int, per_task: int, seed: int = 0) -> TaskBalancedReplay:
    """A replay of `per_task` random transitions of every task."""
    rng = np.random.default_rng(seed)
    replay = TaskBalancedReplay(num_tasks, per_task, obs_dim, act_dim, seed=seed)
    n = num_tasks * per_task
    replay.add(
        np.repeat(np.arange(num_tasks), per_task),
        **{Columns.OBS: rng.normal(size=(n, obs_dim)), Columns.NEXT_OBS: rng.normal(size=(n, obs_dim)),
           Columns.ACTIONS: rng.uniform(-1, 1, (n, act_dim)), Columns.REWARDS: rng.uniform(0, 10, n),
           Columns.TERMINATEDS: np.zeros(n)},
    )
    return replay


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--updates-per-call", type=int, default=5)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    args = parser.parse_args()
    if args.methods[0] != "moore":
        args.methods = ["moore", *[m for m in args.methods if m != "moore"]]  # the ratios' reference
    torch.set_num_threads(args.threads)
    register_envs()
    env = task_set_of(learner_config(METHODS["moore"], args.threads)).make(0)
    spaces = {DEFAULT_MODULE_ID: (env.observation_space, env.action_space)}
    obs_dim, act_dim = env.observation_space["obs"].shape[0], env.action_space.shape[0]
    num_tasks = int(env.observation_space["task_id"].n)
    learners, configs = {}, {}
    for method in args.methods:
        configs[method] = learner_config(METHODS[method], args.threads)
        learners[method] = configs[method].build_learner(spaces=spaces)
    per_task = configs["moore"].batch_size_per_task  # 128
    rows = per_task * num_tasks
    replay = random_replay(num_tasks, obs_dim, act_dim, 4 * per_task)

    def update(method: str, num_batches: int) -> None:
        batch = replay.sample(per_task, num_batches=num_batches)
        learners[method].update(batch=MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(batch)}, env_steps=rows * num_batches),
                                minibatch_size=rows, num_epochs=1, shuffle_batch_per_epoch=False)

    for method in args.methods:
        update(method, 2)  # warm up
    times = {m: [] for m in args.methods}
    for _ in range(args.rounds):
        for method in args.methods:
            times[method].append(timed(lambda: update(method, args.updates_per_call)) / args.updates_per_call)

    def parameters(method: str) -> dict[str, int]:
        module = learners[method].module[DEFAULT_MODULE_ID].unwrapped()
        count = lambda *nets: sum(p.numel() for net in nets for p in net.parameters())  # noqa: E731
        return {"actor": count(module.actor), "critics": count(module.critic, module.critic_twin)}

    per_method = {}
    for method in args.methods:
        ratios = [t / m for t, m in zip(times[method], times["moore"])]
        per_method[method] = {
            "model_config": METHODS[method], "parameters": parameters(method),
            "median_s": statistics.median(times[method]), "ratio_to_moore": statistics.median(ratios),
            "ratio_to_moore_all": ratios, "all_s": times[method],
        }
    results = {
        "provenance": provenance(),
        "machine": {"platform": platform.platform(), "threads": args.threads, "torch": torch.__version__,
                    "note": "CPU shared with other runs while this ran: the ratios hold, the absolute times are contended"},
        "setting": {"task_set": TASK_SET, "batch": rows, "batch_size_per_task": per_task,
                    "updates_per_call": args.updates_per_call, "rounds": args.rounds, "update": "critics + actor + alpha + targets"},
        "methods": per_method,
    }
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps({m: {k: v[k] for k in ("median_s", "ratio_to_moore", "parameters")} for m, v in per_method.items()}, indent=2))


if __name__ == "__main__":
    main()
