"""The networks of two checkouts timed in one process, call by call in alternation (A B A B ...):
what a change to rllib_moore/modules costs at the shapes of an MT3 MTPPO iteration and an MT10
MTSAC update, robust to a shared host's drift (each pair of calls sees the same load). Writes JSON.

    git worktree add /tmp/seam_base <base commit>
    python benchmarks/seam.py --base /tmp/seam_base --out benchmarks/results/seam_ab_network.json

Per workload: the best of a few calls per round, rounds alternating which side goes first; the
medians, the minima and the median of the per-round ratios are reported. Workloads (the same weights and inputs in both checkouts, outputs compared):
- mt3_learner_minibatch: the PPO module's actor and critic, forward + backward, 768 MT3 views of
  random rollouts (the learner's minibatch: distinct rows and windows, grouped heads, compiled mix);
- mt3_gae_forward: the critic without autograd on 6000 views (GAE's pass over the train batch);
- mt3_sampling_step: the env runner's action inputs for 3 rows (the numpy actor);
- mt10_sac_update: the SAC module's forward_train + backward on a 1280-row batch, k = 4.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import statistics
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from timing import timed

from rllib_moore.provenance import provenance  # of this checkout (the 'after' side), taken before the copies load

REPO = Path(__file__).resolve().parents[1]
PROVENANCE = provenance()


def load(root: str) -> dict:
    """rllib_moore's modules imported from the checkout at root, as a separate copy (sys.modules cleared before and after)."""
    def drop() -> dict:
        return {n: sys.modules.pop(n) for n in [n for n in sys.modules if n == "rllib_moore" or n.startswith("rllib_moore.")]}

    drop()
    sys.path.insert(0, root)
    try:
        names = ("envs", "modules.ppo_module", "modules.sac_module", "modules.action_sampling")
        loaded = {name: importlib.import_module(f"rllib_moore.{name}") for name in names}
    finally:
        sys.path.remove(root)
        drop()
    assert Path(loaded["envs"].__file__).is_relative_to(root), f"rllib_moore was not imported from {root}"
    return loaded


def mt3_views(envs, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n observations of random MT3 rollouts, a third per task: [n, 3, 7, 7], [n]."""
    task_set = envs.get_task_set("minigrid/MT3")
    rng = np.random.default_rng(0)
    views, tasks = [], []
    for task in range(task_set.num_tasks):
        env = task_set.make(task)
        obs, _ = env.reset(seed=task)
        for _ in range(n // task_set.num_tasks + 1):
            views.append(obs["obs"])
            tasks.append(obs["task_id"])
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(7)))
            if terminated or truncated:
                obs, _ = env.reset()
        env.close()
    order = rng.permutation(len(views))[:n]
    return np.stack(views)[order], np.array(tasks)[order]


def build(module_class, obs_space, action_space, model_config: dict, state: dict | None):
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    torch.manual_seed(0)
    module = RLModuleSpec(module_class=module_class, observation_space=obs_space, action_space=action_space,
                          model_config=model_config).build()
    if state is not None:
        module.load_state_dict(state)
    return module


def workloads(copy: dict, views, tasks, state: dict) -> dict:
    """name -> (a function to time, its output to compare) for one checkout."""
    ppo_space = gym.spaces.Dict({"obs": gym.spaces.Box(0.0, 255.0, (3, 7, 7), np.float32), "task_id": gym.spaces.Discrete(3)})
    ppo = build(copy["modules.ppo_module"].MoorePPOTorchRLModule, ppo_space, gym.spaces.Discrete(7),
                {"method": "moore", "num_experts": 2}, state.get("ppo"))
    state.setdefault("ppo", ppo.state_dict())
    x, t = torch.from_numpy(views), torch.from_numpy(tasks).long()
    mb = {"obs": {"obs": x[:768], "task_id": t[:768]}}

    def learner_minibatch():
        ppo.zero_grad(set_to_none=True)
        logits = ppo.actor(mb["obs"]["obs"], mb["obs"]["task_id"])
        values = ppo.critic(mb["obs"]["obs"], mb["obs"]["task_id"])
        (logits.square().mean() + values.square().mean()).backward()
        return logits.detach()

    def gae_forward():
        with torch.no_grad():
            return ppo.critic(x, t)

    step_obs = [{"obs": views[i], "task_id": tasks[i]} for i in range(3)]

    def sampling_step():
        return copy["modules.action_sampling"].exploration_dist_inputs(ppo, step_obs, torch.device("cpu"))

    sac_space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (39,), np.float32), "task_id": gym.spaces.Discrete(10)})
    sac = build(copy["modules.sac_module"].MooreSACTorchRLModule, sac_space, gym.spaces.Box(-1.0, 1.0, (4,), np.float32),
                {"method": "moore", "num_experts": 4, "heads": "multi"}, state.get("sac"))
    state.setdefault("sac", sac.state_dict())
    g = torch.Generator().manual_seed(0)
    rows = 1280
    sac_batch = {"obs": torch.randn(rows, 39, generator=g), "new_obs": torch.randn(rows, 39, generator=g),
                 "actions": torch.rand(rows, 4, generator=g) * 2 - 1,
                 "task_id": torch.arange(10).repeat_interleave(rows // 10)}  # the replay's batches are grouped by task

    def sac_update():
        sac.zero_grad(set_to_none=True)
        torch.manual_seed(1)
        out = sac._forward_train(sac_batch)
        (out["q1"].square().mean() + out["q2"].square().mean() + (out["new_action_logp"] - out["q_new_action"]).mean()).backward()
        return out["q1"].detach()

    return {"mt3_learner_minibatch": learner_minibatch, "mt3_gae_forward": gae_forward,
            "mt3_sampling_step": sampling_step, "mt10_sac_update": sac_update}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="a checkout (worktree) of the base commit")
    parser.add_argument("--after", default=str(REPO), help="the checkout to compare (default: this one)")
    parser.add_argument("--rounds", type=int, default=40, help="alternating rounds")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    copies = {"base": load(args.base), "after": load(args.after)}
    views, tasks = mt3_views(copies["after"]["envs"], 6000)
    state: dict = {}
    runs = {side: workloads(copy, views, tasks, state) for side, copy in copies.items()}
    record = {"provenance": PROVENANCE, "machine": {"processor": platform.processor() or platform.machine(), "torch": torch.__version__,
                          "threads": args.threads}, "base": args.base, "after": args.after, "workloads": {}}
    for name in runs["base"]:
        outputs = {side: runs[side][name]() for side in runs}  # warm-up (the compile), and the outputs compared
        for _ in range(2):
            for side in runs:
                runs[side][name]()
        repeats = 200 if name == "mt3_sampling_step" else 3
        times = {side: [] for side in runs}
        for i in range(args.rounds):
            for side in (("base", "after") if i % 2 == 0 else ("after", "base")):  # each side first in half the rounds
                times[side].append(min(timed(runs[side][name]) for _ in range(repeats)))
        ratios = [a / b for a, b in zip(times["after"], times["base"])]
        row = {"base_ms": 1e3 * statistics.median(times["base"]), "after_ms": 1e3 * statistics.median(times["after"]),
               "base_min_ms": 1e3 * min(times["base"]), "after_min_ms": 1e3 * min(times["after"]),
               "after_over_base_median_of_pairs": statistics.median(ratios),
               "after_over_base_of_minima": min(times["after"]) / min(times["base"]),
               "max_abs_output_difference": float((outputs["after"] - outputs["base"]).abs().max()),
               "base_all_s": times["base"], "after_all_s": times["after"]}
        print(name, {k: v for k, v in row.items() if not k.endswith("all_s")}, flush=True)
        record["workloads"][name] = row
    Path(args.out).write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
