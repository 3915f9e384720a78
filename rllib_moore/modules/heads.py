"""Output functions f_theta: one per task (multi-head) or one shared (single-head)."""

from __future__ import annotations

import torch
from torch import nn


def _mlp(in_dim: int, hidden: int | None, out_dim: int) -> nn.Module:
    if hidden is None:
        return nn.Linear(in_dim, out_dim)
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, out_dim))


def _linears(head: nn.Module) -> list[nn.Linear]:
    """The Linear layers of an `_mlp` head, in order (tanh between them)."""
    return [head] if isinstance(head, nn.Linear) else [m for m in head if isinstance(m, nn.Linear)]


def is_grouped(task_id: torch.Tensor) -> bool:
    """Whether the task ids are in ascending order, each task's samples one contiguous run."""
    return bool((task_id[1:] >= task_id[:-1]).all())


class MultiHead(nn.Module):
    """One output function per task, chosen by each sample's task id.

    On the CPU, samples are grouped by task (one argsort), each group goes through its
    task's head, and the results are put back in order. benchmarks/heads.py measures this
    against one batched matmul over all heads: grouping is faster on the CPU at training batch
    sizes, because the batched form computes every head for every sample. Grouping needs the
    group sizes on the host, though, so on an accelerator, where that is a device sync in
    every forward, the batched form runs instead.
    """

    def __init__(self, num_tasks: int, in_dim: int, out_dim: int, hidden: int | None = 128):
        super().__init__()
        self.heads = nn.ModuleList(_mlp(in_dim, hidden, out_dim) for _ in range(num_tasks))
        self.out_dim = out_dim

    @staticmethod
    def groups_by_task(v: torch.Tensor) -> bool:
        """Whether forward groups the samples by task (on the CPU) or runs every head on all."""
        return v.device.type == "cpu"

    def forward(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v [B, d], task_id [B] -> [B, out]."""
        if not self.groups_by_task(v):
            return self.forward_all_heads(v, task_id)
        return self.forward_grouped(v, task_id)

    def forward_all_heads(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """Every head on every sample as batched matmuls, then each sample's own: no host sync."""
        x = v.expand(len(self.heads), *v.shape)  # [T, B, d]
        layers = list(zip(*(_linears(head) for head in self.heads)))  # per depth: T Linears
        for depth, linears in enumerate(layers):
            weight = torch.stack([layer.weight for layer in linears]).transpose(1, 2)  # [T, in, out]
            bias = torch.stack([layer.bias for layer in linears]).unsqueeze(1)  # [T, 1, out]
            x = torch.baddbmm(bias, x, weight)  # [T, B, out]
            if depth < len(layers) - 1:
                x = torch.tanh(x)
        return x[task_id, torch.arange(v.shape[0], device=v.device)]  # [B, out]

    def forward_grouped(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """Samples grouped by task, each group through its own head (group sizes on the host)."""
        counts = torch.bincount(task_id, minlength=len(self.heads)).tolist()
        if len(counts) > len(self.heads):
            raise ValueError(
                f"task id {len(counts) - 1} has no head ({len(self.heads)} heads); "
                f"use a module built for this task set"
            )
        if not task_id.numel():
            return v.new_empty(0, self.out_dim)
        if is_grouped(task_id):  # e.g. the SAC replay's batches, or sorted by MooreNetwork
            return torch.cat([head(g) for head, g, n in zip(self.heads, torch.split(v, counts), counts) if n])
        order = torch.argsort(task_id, stable=True)
        groups = torch.split(v[order], counts)
        outs = [head(g) for head, g, n in zip(self.heads, groups, counts) if n]
        out = v.new_empty(v.shape[0], self.out_dim)
        out[order] = torch.cat(outs)
        return out


class SingleHead(nn.Module):
    """One shared output function; the one-hot task id is concatenated to its input."""

    def __init__(self, num_tasks: int, in_dim: int, out_dim: int, hidden: int | None = 128):
        super().__init__()
        self.num_tasks = num_tasks
        self.head = _mlp(in_dim + num_tasks, hidden, out_dim)

    def forward(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v [B, d], task_id [B] -> [B, out]."""
        one_hot = nn.functional.one_hot(task_id, self.num_tasks).to(v.dtype)
        return self.head(torch.cat([v, one_hot], dim=-1))
