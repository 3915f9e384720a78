"""Scaling on this machine: sampling with 1 and 2 env runners (MT10, MT7), and one training
iteration with 1 and 2 CPU learners (MTSAC on MT10, MTPPO on MT3). Writes JSON.

    python benchmarks/scaling.py --out benchmarks/results/scaling.json

Medians over interleaved rounds. Env runners sample with the policy in the loop, each with one
sub-env per task; the rate counts the env steps of all runners over the wall-clock of the round.
Learners are RLlib's distributed learners (gloo; MTSAC through torch DDP, MTPPO averaging its own
gradients), one CPU and one torch thread each; one learner runs in the driver, with one torch
thread, and for MTPPO also with two (what a 2-core machine would otherwise use).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import ray

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.envs import register_envs
from rllib_moore.provenance import provenance
from timing import timed

SAC_SMALL = {"learning_starts_per_task": 10, "steps_per_iteration": 20, "eval_episodes_per_task": 1,
             "replay_capacity_per_task": 10_000}


def sac_config(**overrides) -> MTSACConfig:
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(model_config={"method": "moore", "num_experts": 4})
    return cfg.update_from_dict({**SAC_SMALL, "evaluation_interval": None, "seed": 0, **overrides})


def ppo_config(env: str, k: int, **overrides) -> MTPPOConfig:
    cfg = MTPPOConfig().environment(env).rl_module(model_config={"method": "moore", "num_experts": k})
    return cfg.update_from_dict({"evaluation_interval": None, "seed": 0, **overrides})


def sampling_rate(make_config, runners: int, vector_steps: int, rounds: int) -> list[float]:
    """Env steps per second of all env runners sampling `vector_steps` each, once per round."""
    algo = make_config(num_env_runners=runners, learner_num_threads=1).build_algo()
    group = algo.env_runner_group
    n = algo.config.num_envs_per_env_runner
    rates = []
    try:
        group.foreach_env_runner(lambda r: r.sample(num_timesteps=n * 5), local_env_runner=False)  # warm up
        for _ in range(rounds):
            start = time.perf_counter()
            group.foreach_env_runner(lambda r: r.sample(num_timesteps=n * vector_steps), local_env_runner=False)
            rates.append(runners * n * vector_steps / (time.perf_counter() - start))
    finally:
        algo.stop()
    return rates


def iteration_times(config, rounds: int) -> list[float]:
    """Wall-clock of `rounds` training iterations after one warm-up iteration."""
    algo = config.build_algo()
    try:
        algo.train()
        return [timed(algo.train) for _ in range(rounds)]
    finally:
        algo.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--vector-steps", type=int, default=200)
    args = parser.parse_args()
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    register_envs()
    results: dict = {"provenance": provenance(), "machine": {"cpus": os.cpu_count()}, "sampling": {}, "learners": {}}
    samplers = {
        "MT10 (MTSAC, k=4)": lambda **kw: sac_config(**kw),
        "MT7 (MTPPO, k=4)": lambda **kw: ppo_config("minigrid/MT7", 4, **kw),
    }
    for name, make in samplers.items():
        one = sampling_rate(make, 1, args.vector_steps, args.rounds)
        two = sampling_rate(make, 2, args.vector_steps, args.rounds)
        results["sampling"][name] = {
            "env_steps_per_s_1_runner": statistics.median(one), "env_steps_per_s_2_runners": statistics.median(two),
            "ratio": statistics.median(two) / statistics.median(one), "all_1": one, "all_2": two,
        }
    learners = {
        "MT10 MTSAC iteration (20 vector steps, 20 updates of 1280)": lambda n, threads=1: sac_config(
            num_learners=n, num_cpus_per_learner=1, learner_num_threads=threads, learning_starts_per_task=1),
        "MT3 MTPPO iteration (2000 vector steps, 64 minibatches of 768)": lambda n, threads=1: ppo_config(
            "minigrid/MT3", 2, num_learners=n, num_cpus_per_learner=1, learner_num_threads=threads),
    }
    for name, make in learners.items():
        times = {n: iteration_times(make(n), args.rounds) for n in (0, 2)}  # 0: one learner in the driver
        results["learners"][name] = {
            "s_1_learner": statistics.median(times[0]), "s_2_learners": statistics.median(times[2]),
            "speedup": statistics.median(times[0]) / statistics.median(times[2]),
            "all_1": times[0], "all_2": times[2],
        }
        if name.startswith("MT3"):
            two_threads = iteration_times(make(0, threads=2), args.rounds)
            results["learners"][name] |= {
                "s_1_learner_2_threads": statistics.median(two_threads), "all_1_2_threads": two_threads,
                "speedup_over_2_threads": statistics.median(two_threads) / statistics.median(times[2]),
            }
    ray.shutdown()
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
