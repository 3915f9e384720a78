"""MT10 MOORE-SAC speed on this machine: the whole SAC update against the fp32 matmul rate, and
sampling with the policy in the loop against raw Meta-World stepping. Writes JSON.

    python benchmarks/metaworld_sac.py --out benchmarks/results/metaworld.json [--ray-num-gpus 1]
    python benchmarks/metaworld_sac.py --out benchmarks/results/metaworld_precision.json --precision fp32 bf16

Every figure is a median over interleaved rounds (the machine is shared and noisy):
- update: replay sampling + one RLlib Learner.update over `--updates-per-call` task-balanced
  batches (actor, twin critics, per-task alpha, target update), as MTSAC.training_step does;
  FLOPs counted by torch.utils.flop_counter (every matmul, forward and backward); with several
  `--precision`s (learner_precision), one learner each, same initial weights, same batches, in
  turn within every round; `bf16_speedup` is the median over rounds of fp32's time / bf16's;
- matmul: torch.mm at the experts' hidden-layer shape [1280, 400] x [400, 400], same threads, in
  fp32 and in bf16 (each precision's update is reported against its own dtype's rate);
- sampling: MultiTaskEnvRunner.sample (policy in the loop, RLlib episodes) against stepping the
  same 10 wrapped task envs with random actions.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics

import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from torch.utils.flop_counter import FlopCounterMode

from rllib_moore.algorithms import MTSACConfig
from rllib_moore.algorithms.replay import TaskBalancedReplay
from rllib_moore.envs.multitask import register_envs, task_set_of
from rllib_moore.provenance import provenance
from timing import timed

SCHEDULE_ENV_STEPS = 20_000_000  # MT10: 2M vector steps, 2M updates (docs/authors_settings.md, Meta-World: MTSAC settings)


MATMUL_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}  # learner_precision -> torch.mm's dtype


def config(threads: int, gpus: int, num_experts: int, precision: str = "fp32") -> MTSACConfig:
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(
        model_config={"method": "moore", "num_experts": num_experts, "heads": "multi"})
    cfg.update_from_dict({"learner_num_threads": threads, "num_gpus_per_learner": gpus, "seed": 0,
                          "learner_precision": precision})
    cfg.validate()
    return cfg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--ray-num-gpus", type=int, default=0, help="1: the learner on the GPU")
    parser.add_argument("--num-experts", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--updates-per-call", type=int, default=10)
    parser.add_argument("--sample-vector-steps", type=int, default=200)
    parser.add_argument("--precision", nargs="+", default=["fp32"], choices=sorted(MATMUL_DTYPES),
                        help="learner_precision(s), timed in turn within every round")
    parser.add_argument("--skip-sampling", action="store_true",
                        help="fill the replay with one round of sampling and time the updates only")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    register_envs()
    cfg = config(args.threads, args.ray_num_gpus, args.num_experts)
    task_set = task_set_of(cfg)
    n = task_set.num_tasks

    # Sampling: the env runner MTSAC uses (in the driver), and raw stepping of the same envs.
    algo = cfg.copy(copy_frozen=False).env_runners(num_env_runners=0).evaluation(evaluation_interval=None).build_algo()
    runner = algo.env_runner
    raw_envs = [task_set.make(t) for t in range(n)]
    for t, env in enumerate(raw_envs):
        env.reset(seed=t)
        env.action_space.seed(t)

    def raw_steps() -> None:
        for _ in range(args.sample_vector_steps):
            for env in raw_envs:
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    env.reset()

    replay = TaskBalancedReplay(n, 100_000, raw_envs[0].observation_space["obs"].shape[0],
                                raw_envs[0].action_space.shape[0])
    steps = args.sample_vector_steps * n
    policy_times, raw_times = [], []
    for _ in range(1 if args.skip_sampling else args.rounds):
        episodes = []
        policy_times.append(timed(lambda: episodes.extend(runner.sample(num_timesteps=steps, explore=True))))
        raw_times.append(timed(raw_steps))
        replay.add_episodes(episodes)

    # The update: the algorithm's learner for the first precision (on the GPU with --ray-num-gpus 1),
    # a learner of the same config and initial weights for each other one.
    learners = {args.precision[0]: algo.learner_group._learner}
    spaces = {DEFAULT_MODULE_ID: (runner.module.observation_space, runner.module.action_space)}
    for precision in args.precision[1:]:
        learners[precision] = config(args.threads, args.ray_num_gpus, args.num_experts, precision).build_learner(
            spaces=spaces)
        learners[precision].module.set_state(learners[args.precision[0]].module.get_state())
    rows = cfg.batch_size_per_task * n

    def update(precision: str, num_batches: int) -> None:
        learner = learners[precision]
        batch = replay.sample(cfg.batch_size_per_task, num_batches=num_batches)
        learner.update(batch=MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(batch)}, env_steps=rows * num_batches),
                       minibatch_size=rows, num_epochs=1, shuffle_batch_per_epoch=False)
        if learner._device.type == "cuda":
            torch.cuda.synchronize()

    for precision in args.precision:
        update(precision, 2)  # warm up
    a, w = torch.randn(rows, 400), torch.randn(400, 400)
    mm_flops = 2 * rows * 400 * 400
    update_times = {p: [] for p in args.precision}
    mm_times = {p: [] for p in args.precision}
    for _ in range(args.rounds):
        for precision in args.precision:
            update_times[precision].append(
                timed(lambda: update(precision, args.updates_per_call)) / args.updates_per_call)
            a_p, w_p = a.to(MATMUL_DTYPES[precision]), w.to(MATMUL_DTYPES[precision])
            mm_times[precision].append(timed(lambda: [torch.mm(a_p, w_p) for _ in range(50)]) / 50)
    with FlopCounterMode(display=False) as counter:  # after the timing: its hooks cost time
        update(args.precision[0], 1)
    flops_per_update = counter.get_total_flops()  # the same matmuls in every precision

    def update_figures(precision: str) -> dict:
        t = statistics.median(update_times[precision])
        rate, mm_rate = flops_per_update / t, mm_flops / statistics.median(mm_times[precision])
        return {"median_s": t, "updates_per_s": 1 / t, "flops_per_update": flops_per_update,
                "gflops_per_s": rate / 1e9, "cpu_matmul_gflops_per_s": mm_rate / 1e9,
                "cpu_matmul_dtype": str(MATMUL_DTYPES[precision]), "fraction_of_cpu_matmul_rate": rate / mm_rate,
                "all_s": update_times[precision], "matmul_all_s": mm_times[precision]}

    figures = {p: update_figures(p) for p in args.precision}
    t_update = figures[args.precision[-1]]["median_s"]  # the schedule at the last precision given
    t_policy = statistics.median(policy_times) / steps
    t_raw = statistics.median(raw_times) / steps
    vector_steps = SCHEDULE_ENV_STEPS // n
    results = {
        "provenance": provenance(),
        "machine": {"platform": platform.platform(), "threads": args.threads,
                    "learner_device": str(learners[args.precision[0]]._device), "torch": torch.__version__},
        "setting": {"task_set": "metaworld/MT10-rand", "method": "moore", "num_experts": args.num_experts,
                    "batch": rows, "updates_per_call": args.updates_per_call, "rounds": args.rounds,
                    "precisions": args.precision},
        "update": figures[args.precision[0]] if len(args.precision) == 1 else figures,
        "sampling": {
            "policy_env_steps_per_s": 1 / t_policy, "raw_env_steps_per_s": 1 / t_raw,
            "fraction_of_raw": t_raw / t_policy,
            "policy_all_s": policy_times, "raw_all_s": raw_times, "env_steps_per_round": steps,
        },
        "schedule_20M_env_steps": {
            "learner_precision": args.precision[-1],
            "updates": vector_steps,
            "hours_updates": vector_steps * t_update / 3600,
            "hours_sampling": SCHEDULE_ENV_STEPS * t_policy / 3600,
            "hours_total_sequential": (vector_steps * t_update + SCHEDULE_ENV_STEPS * t_policy) / 3600,
        },
    }
    if {"fp32", "bf16"} <= set(args.precision):
        results["bf16_speedup"] = {  # per round, fp32's time / bf16's (interleaved: the same load)
            "median": statistics.median(f / b for f, b in zip(update_times["fp32"], update_times["bf16"])),
            "all": [f / b for f, b in zip(update_times["fp32"], update_times["bf16"])],
            "matmul_median": statistics.median(f / b for f, b in zip(mm_times["fp32"], mm_times["bf16"])),
        }
    algo.stop()
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps({k: v for k, v in results.items() if k != "machine"}, indent=2))


if __name__ == "__main__":
    main()
