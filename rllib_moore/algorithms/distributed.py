"""Several learners as one: sums and gradient averages over RLlib's learner processes.

With `num_learners > 1` RLlib starts one process per learner and joins them in a
torch.distributed process group (gloo on CPUs, NCCL on GPUs). These helpers are identities
with one learner, so a learner calls them unconditionally.
"""

from __future__ import annotations

import torch
import torch.distributed as dist


def num_learner_processes() -> int:
    """How many learners train together (1 without a process group)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def sum_over_learners(t: torch.Tensor) -> torch.Tensor:
    """t summed over every learner, in place (every learner must call this, in the same order)."""
    if num_learner_processes() > 1:
        dist.all_reduce(t)
    return t


def max_over_learners(t: torch.Tensor) -> torch.Tensor:
    """t's elementwise maximum over every learner, in place."""
    if num_learner_processes() > 1:
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return t


def average_over_learners(tensors: list[torch.Tensor]) -> list[torch.Tensor]:
    """Each tensor's mean over the learners, in one all_reduce of their concatenation."""
    learners = num_learner_processes()
    if learners == 1 or not tensors:
        return tensors
    flat = sum_over_learners(torch.cat([t.reshape(-1) for t in tensors])) / learners
    return [chunk.view_as(t) for chunk, t in zip(torch.split(flat, [t.numel() for t in tensors]), tensors)]


def broadcast_from_first_learner(tensors: list[torch.Tensor]) -> None:
    """Copies the first learner's values of these tensors to every learner (in place)."""
    if num_learner_processes() > 1:
        for t in tensors:
            dist.broadcast(t.data, src=0)
