"""Output functions f_theta: one per task (multi-head) or one shared (single-head)."""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.layers import Hidden, tanh_mlp
from rllib_moore.modules.precision import float32_under_autocast


class MultiHead(nn.Module):
    """One output function per task, chosen by each sample's task id.

    The T output functions are stored stacked: per layer a [T, in, out] weight and a [T, 1, out]
    bias (initialised as T separate PyTorch MLPs, in the same order). forward runs every head on
    every sample as batched matmuls, then takes each sample's own output: no host sync. The CPU's
    faster form for training batches, samples grouped by task: modules/fast/heads.py.
    """

    def __init__(self, num_tasks: int, in_dim: int, out_dim: int, hidden: Hidden = 128):
        super().__init__()
        per_task = [tanh_mlp(in_dim, hidden, out_dim) for _ in range(num_tasks)]  # the init of T separate heads
        layers = zip(*([m] if isinstance(m, nn.Linear) else [l for l in m if isinstance(l, nn.Linear)] for m in per_task))
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for linears in layers:  # one layer of every task
            self.weights.append(nn.Parameter(torch.stack([l.weight.T for l in linears]).detach().contiguous()))
            self.biases.append(nn.Parameter(torch.stack([l.bias for l in linears]).unsqueeze(1).detach()))
        self.num_tasks = num_tasks
        self.out_dim = out_dim

    @float32_under_autocast
    def forward(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """f_c(v): v [B, d], task_id [B] -> [B, out]; every head on every sample, then each sample's own."""
        x = v.expand(self.num_tasks, *v.shape)  # [T, B, d]
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, torch.tanh(x) if i else x, w)  # [T, B, out]
        return x[task_id, torch.arange(v.shape[0], device=v.device)]  # [B, out]


def xavier_init_heads_(head: nn.Module) -> None:
    """Xavier-uniform (gain 1) weights for every Linear of a MultiHead's or SingleHead's output
    functions, each task's on its own fan-in and fan-out (the authors' SAC heads); biases keep
    PyTorch's default."""
    with torch.no_grad():
        if isinstance(head, MultiHead):
            for w in head.weights:  # [T, in, out]: task t's Linear(in -> out), transposed
                bound = (6.0 / (w.shape[1] + w.shape[2])) ** 0.5
                w.uniform_(-bound, bound)
            return
        for layer in head.modules():
            if isinstance(layer, nn.Linear):
                nn.init.xavier_uniform_(layer.weight)


class SingleHead(nn.Module):
    """One shared output function; the one-hot task id is concatenated to its input."""

    def __init__(self, num_tasks: int, in_dim: int, out_dim: int, hidden: Hidden = 128):
        super().__init__()
        self.num_tasks = num_tasks
        self.head = tanh_mlp(in_dim + num_tasks, hidden, out_dim)

    @float32_under_autocast
    def forward(self, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v [B, d], task_id [B] -> [B, out]."""
        one_hot = nn.functional.one_hot(task_id, self.num_tasks).to(v.dtype)
        return self.head(torch.cat([v, one_hot], dim=-1))


def build_head(num_tasks: int, in_dim: int, out_dim: int, cfg: NetworkConfig) -> MultiHead | SingleHead:
    """The output functions of cfg.heads on a [B, in_dim] representation, with cfg.head_init's weights: every method's head."""
    head_cls = MultiHead if cfg.heads == "multi" else SingleHead
    head = head_cls(num_tasks, in_dim, out_dim, cfg.head_hidden)
    if cfg.head_init == "xavier":
        xavier_init_heads_(head)
    return head
