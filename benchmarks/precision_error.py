"""How far one MT10 MOORE-SAC update in bf16 is from fp32's, on the same batch and weights, for each
part that could run in bf16 (the evidence behind what modules/precision.py keeps in float32). JSON.

    python benchmarks/precision_error.py --out benchmarks/results/precision_error.json

Variants: "bf16" (as shipped: experts in bf16, Gram-Schmidt and heads in float32), "bf16_heads"
(the heads in bf16 too), "bf16_gram_schmidt" (Gram-Schmidt's dot products and norms in bf16).
Two weight settings: the initial weights, and "q_300", the critics' head biases set to 300 with
rewards that make the soft targets about 300 (the Q scale of a trained Meta-World critic, where
the TD errors are small against Q). Per variant: each loss's relative error, each optimiser's
gradient relative error ||g - g_fp32|| / ||g_fp32||; as the scale of what is harmless, the same
for fp32 on a second batch (the minibatch noise every update has).
"""

from __future__ import annotations

import argparse
import contextlib
import json

import numpy as np
import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns

from rllib_moore.algorithms import MTSACConfig
from rllib_moore.envs import TASK_ID, get_task_set, register_envs
from rllib_moore.modules import heads, mixing, network
from rllib_moore.modules.fast import network as fast_network
from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.provenance import provenance

TASKS, LOSSES = 10, ("critic_loss", "actor_loss", "alpha_loss")


def learner(precision: str, per_task: int):
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(
        model_config={"method": "moore", "num_experts": 4, "heads": "multi"})
    cfg.update_from_dict({"learner_precision": precision, "seed": 0, "batch_size_per_task": per_task})
    cfg.validate()
    return cfg.build_learner(env=get_task_set("metaworld/MT10-rand").make(0))


def batch(per_task: int, seed: int, reward: float) -> dict:
    """per_task random transitions of every task, grouped by task; rewards reward +- 1."""
    rng = np.random.default_rng(seed)
    n = TASKS * per_task
    columns = {Columns.OBS: rng.normal(size=(n, 39)), Columns.NEXT_OBS: rng.normal(size=(n, 39)),
               Columns.ACTIONS: rng.uniform(-1, 1, (n, 4)), Columns.REWARDS: reward + rng.uniform(-1, 1, n),
               Columns.TERMINATEDS: np.zeros(n)}
    out = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in columns.items()}
    out[TASK_ID] = torch.arange(TASKS).repeat_interleave(per_task)
    return {DEFAULT_MODULE_ID: out}


def step(lrn, data: dict) -> tuple[dict, dict]:
    """(losses, gradient per optimiser) of one update's forward and backward."""
    torch.manual_seed(0)
    with lrn.forward_precision():
        fwd = lrn.module.forward_train(data)
    total = lrn.compute_losses(fwd_out=fwd, batch=data)
    losses = {k: float(lrn.metrics.peek((DEFAULT_MODULE_ID, k)).detach()) for k in LOSSES}
    grads = lrn.compute_gradients(total)
    per_opt = {name: torch.cat([grads[r].flatten() for r in lrn._optimizer_parameters[o] if r in grads])
               for name, o in lrn.get_optimizers_for_module(DEFAULT_MODULE_ID)}
    return losses, per_opt


@contextlib.contextmanager
def bf16_part(part: str | None):
    """The float32 region of `part` ("heads", "gram_schmidt") switched off inside the block."""
    saved = []
    if part == "heads":
        for cls, name in ((heads.MultiHead, "forward"), (fast_network, "forward_grouped")):
            saved.append((cls, name, getattr(cls, name)))
            setattr(cls, name, getattr(cls, name).__wrapped__)
    if part == "gram_schmidt":
        for module in (mixing, network):
            saved.append((module, "gram_schmidt", module.gram_schmidt))
            module.gram_schmidt = gram_schmidt.__wrapped__
    try:
        yield
    finally:
        for owner, name, value in saved:
            setattr(owner, name, value)


def compare(ref: tuple[dict, dict], other: tuple[dict, dict]) -> dict:
    (la, ga), (lb, gb) = ref, other
    return {"loss_relative_error": {k: abs(lb[k] - la[k]) / max(abs(la[k]), 1e-12) for k in LOSSES},
            "gradient_relative_error": {k: float((gb[k] - ga[k]).norm() / ga[k].norm()) for k in ga},
            "losses": lb}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--per-task", type=int, default=128)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    register_envs()
    fp32, bf16 = learner("fp32", args.per_task), learner("bf16", args.per_task)
    results = {"provenance": provenance(), "setting": {"task_set": "metaworld/MT10-rand", "num_experts": 4,
                                                         "batch": TASKS * args.per_task}, "weights": {}}
    for weights, q in (("initial", None), ("q_300", 300.0)):
        if q is not None:  # critics and targets at Q ~ 300; rewards so that r + gamma Q' ~ 300
            for lrn in (fp32, bf16):
                module = lrn.module[DEFAULT_MODULE_ID]
                for net in (module.critic, module.critic_twin, module.target_critic, module.target_critic_twin):
                    with torch.no_grad():
                        net.head.biases[-1].fill_(q)
        reward = 0.0 if q is None else q * (1 - fp32.config.gamma)
        data, other = batch(args.per_task, 0, reward), batch(args.per_task, 1, reward)
        ref = step(fp32, data)
        entry = {"fp32_losses": ref[0], "fp32_other_batch": compare(ref, step(fp32, other))}
        for variant, part in (("bf16", None), ("bf16_heads", "heads"), ("bf16_gram_schmidt", "gram_schmidt")):
            with bf16_part(part):
                entry[variant] = compare(ref, step(bf16, data))
        results["weights"][weights] = entry
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results["weights"], indent=1))


if __name__ == "__main__":
    main()
