"""MultiHead's outputs on the CPU at training batch sizes, faster: samples grouped by task.

MultiHead.forward computes every head for every sample; forward_grouped sorts the samples by task
(one argsort), runs each group through its task's layers and puts the results back in order.
benchmarks/heads.py measures it faster on the CPU at training batch sizes. Grouping needs the group
sizes on the host, a device sync on an accelerator: modules/fast/network.py picks it on the CPU only.
"""

from __future__ import annotations

import torch

from rllib_moore.modules.heads import MultiHead
from rllib_moore.modules.precision import float32_under_autocast


def is_grouped(task_id: torch.Tensor) -> bool:
    """Whether the task ids are in ascending order, each task's samples one contiguous run."""
    return bool((task_id[1:] >= task_id[:-1]).all())


@float32_under_autocast
def forward_grouped(head: MultiHead, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
    """head(v, task_id)'s values with the samples grouped by task, each group through its own head (group sizes on the host)."""
    counts = torch.bincount(task_id, minlength=head.num_tasks).tolist()
    if len(counts) > head.num_tasks:
        raise ValueError(
            f"task id {len(counts) - 1} has no head ({head.num_tasks} heads); "
            f"use a module built for this task set"
        )
    if not task_id.numel():
        return v.new_empty(0, head.out_dim)
    # Per task, its [in, out] weight and [1, out] bias of every layer (views: unbind's
    # backward is one stack per parameter, not T zero-filled copies).
    weights = list(zip(*(w.unbind(0) for w in head.weights)))
    biases = list(zip(*(b.unbind(0) for b in head.biases)))
    grouped = is_grouped(task_id)  # e.g. the SAC replay's batches, or sorted by the fast network
    order = None if grouped else torch.argsort(task_id, stable=True)
    groups = torch.split(v if grouped else v[order], counts)
    outs = torch.cat([_layers(g, weights[t], biases[t]) for t, (g, n) in enumerate(zip(groups, counts)) if n])
    if grouped:
        return outs
    out = v.new_empty(v.shape[0], head.out_dim)
    out[order] = outs
    return out


def _layers(x: torch.Tensor, weights, biases) -> torch.Tensor:
    """x @ W + b per layer ([in, out] weights, [1, out] biases), tanh between the layers."""
    for i, (w, b) in enumerate(zip(weights, biases)):
        x = torch.addmm(b, torch.tanh(x) if i else x, w)
    return x
