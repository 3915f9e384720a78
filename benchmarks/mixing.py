"""The fused expert mix (rllib_moore/modules/fast/mixing.py) against the eager one, and writes JSON.

    python benchmarks/mixing.py --out benchmarks/results/mixing.json

1. Gram-Schmidt + mix + tanh, forward + backward, at the learners' shapes (MT3 and MT7 MTPPO
   minibatches, the MT10 MTSAC batch), eager and compiled in alternation: medians.
2. One MT3 MTPPO learner update (8 epochs over one 6000-row batch, the tuned example's network
   and learner_num_threads 2), on the same sampled episodes, eager and compiled in alternation.
Also the one-off compile time of each. Eager here = mixing.mix_experts, compiled = CompiledMix (rllib_moore/modules/fast/mixing.py)
(in the learner: its networks' CompiledMix with min_rows above every batch for eager).
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
import torch

from rllib_moore.modules import FastPaths, mixing
from rllib_moore.modules.fast.mixing import CompiledMix
from rllib_moore.provenance import provenance
from timing import timed

SHAPES = {  # name: (rows, k, d)
    "MT3 MTPPO minibatch (k=2, CNN)": (768, 2, 1024),
    "MT7 MTPPO minibatch (k=4, CNN)": (1792, 4, 1024),
    "MT10 MTSAC batch (k=4, MLP)": (1280, 4, 400),
}
EAGER_ONLY = 10**12  # a CompiledMix.min_rows that no batch reaches
COMPILED_MIN_ROWS = FastPaths().compiled_min_rows


def kernel_times(rows: int, k: int, d: int, rounds: int, reps: int) -> dict:
    """Median ms of mix_experts forward + backward, eager and compiled (alternating rounds)."""
    u = torch.randn(rows, k * d).view(rows, k, d).requires_grad_()
    w = torch.randn(rows, k)
    grad = torch.randn(rows, d)

    mixes = {"eager": mixing.mix_experts, "compiled": CompiledMix(COMPILED_MIN_ROWS)}

    def step(name):
        mixes[name](u, w, True).backward(grad)

    compile_s = timed(lambda: step("compiled"))  # the first call compiles (or loads Inductor's cache)
    times = {"eager": [], "compiled": []}
    for _ in range(rounds):
        for name in times:
            step(name)
            times[name] += [timed(lambda: step(name)) * 1e3 for _ in range(reps)]
    eager, compiled = float(np.median(times["eager"])), float(np.median(times["compiled"]))
    return {"eager_ms": eager, "compiled_ms": compiled, "ratio": compiled / eager, "first_call_s": compile_s}


def learner_update_times(rounds: int) -> dict:
    """Seconds of one MT3 MTPPO learner update on the same episodes, eager and compiled."""
    import ray

    from rllib_moore.algorithms import MTPPOConfig
    from rllib_moore.envs import register_envs

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    register_envs()
    config = MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "moore", "num_experts": 2})
    config = config.update_from_dict({"evaluation_interval": None, "seed": 0, "learner_num_threads": 2})
    algo = config.build_algo()
    config = algo.config  # validated: the batch sizes derived from the task count
    try:
        episodes = algo.env_runner.sample(num_timesteps=config.train_batch_size_per_learner)

        def update():
            algo.learner_group.update(episodes=episodes, num_epochs=config.num_epochs,
                                      minibatch_size=config.minibatch_size, shuffle_batch_per_epoch=True)

        module = algo.learner_group._learner.module["default_policy"]
        compiled_mixes = [module.actor._compiled_mix, module.critic._compiled_mix]  # the learner's CompiledMix

        first = timed(update)
        times = {"eager": [], "compiled": []}
        for _ in range(rounds):
            for name in times:
                for mix in compiled_mixes:
                    mix.min_rows = EAGER_ONLY if name == "eager" else COMPILED_MIN_ROWS
                times[name].append(timed(update))
    finally:
        algo.stop()
        ray.shutdown()
    eager, compiled = float(np.median(times["eager"])), float(np.median(times["compiled"]))
    return {"eager_s": eager, "compiled_s": compiled, "ratio": compiled / eager, "first_update_s": first,
            "all_s": times}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--reps", type=int, default=10, help="timed calls per kernel round")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(2)
    record = {"provenance": provenance(), "machine": {"cpus": 2, "processor": platform.processor() or platform.machine(), "torch": torch.__version__},
              "kernel_forward_backward": {}, "mt3_learner_update": None}
    for name, shape in SHAPES.items():
        record["kernel_forward_backward"][name] = kernel_times(*shape, rounds=args.rounds, reps=args.reps)
        print(name, record["kernel_forward_backward"][name], flush=True)
    record["mt3_learner_update"] = learner_update_times(args.rounds)
    print("MT3 learner update", record["mt3_learner_update"], flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
