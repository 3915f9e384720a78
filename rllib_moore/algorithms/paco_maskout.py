"""PaCo's loss maskout and w-reset (Sun et al. 2022), as the authors' code runs them on Meta-World.

Every update: each task's mean loss over its rows of the batch; a task above the threshold
(`paco_task_loss_threshold`, 3e3 in the authors' MT10 configuration) is masked out: the SAC
losses of its rows (critics, actor and alpha) count as 0 while the batch mean keeps 1/B per row,
so the other tasks' gradients are those of the loss without maskout (the authors' code zeroes
the rows' losses the same way). After the optimiser step that task's composition weights w_c are
reset in every PaCo network of the module (`paco_reset_method`: modules/paco.py's
reset_task_weights_); the target critics follow them by tau. Only for `method: paco`; every other
method gets KeepAllRows. Our per-task loss is the critic loss 0.5 (Q1 - y)^2 + 0.5 (Q2 - y)^2
(docs/methods.md says why).
"""

from __future__ import annotations

import torch
import torch.distributed as dist

from rllib_moore.modules.paco import RESET_COPY, RESET_INTERPOLATE, PaCoNetwork

RESET_NONE = "none"  # mask out, never reset
RESET_METHODS = (RESET_INTERPOLATE, RESET_COPY, RESET_NONE)
MASKED_TASKS = "paco_masked_tasks"  # result key: tasks masked out in the last update
PACO_NETWORKS = ("actor", "critic", "critic_twin")


def per_task_sums(values: torch.Tensor, task_id: torch.Tensor, num_tasks: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(sum [T], row count [T]) of values [B] per task."""
    sums = torch.zeros(num_tasks, dtype=values.dtype, device=values.device).index_add(0, task_id, values)
    counts = torch.zeros(num_tasks, dtype=values.dtype, device=values.device).index_add(0, task_id, torch.ones_like(values))
    return sums, counts


def diverged_tasks(task_loss: torch.Tensor, task_id: torch.Tensor, num_tasks: int, threshold: float) -> torch.Tensor:
    """[T] bool: the tasks with rows whose mean task_loss [B] is above threshold (over every
    learner's rows where there are several, so all learners mask and reset the same tasks)."""
    sums, counts = per_task_sums(task_loss.detach(), task_id, num_tasks)
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        both = torch.stack([sums, counts])  # [2, T]
        dist.all_reduce(both)
        sums, counts = both
    return (counts > 0) & (sums / counts.clamp_min(1) > threshold)


class TaskLossMaskout:
    """PaCo's maskout of the tasks whose loss diverged, and the reset of their w_c after the step."""

    def __init__(self, num_tasks: int, threshold: float, reset_method: str, seed: int):
        self.num_tasks = num_tasks
        self.threshold = threshold
        self.reset_method = reset_method
        self.generator = torch.Generator().manual_seed(seed)  # the same draws on every learner
        self.diverged = torch.zeros(num_tasks, dtype=torch.bool)  # [T]: of this update, for reset_

    def rows_kept(self, task_loss: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """[B] float: 0 on the rows of the tasks whose mean task_loss [B] passed the threshold, else 1."""
        self.diverged = diverged_tasks(task_loss, task_id, self.num_tasks, self.threshold)
        return (~self.diverged)[task_id].to(task_loss.dtype)

    def metrics(self) -> dict[str, torch.Tensor]:
        """The number of tasks masked out in this update."""
        return {MASKED_TASKS: self.diverged.sum()}

    def reset_(self, module: torch.nn.Module) -> None:
        """After the optimiser step: the diverged tasks' w_c in the module's PaCo networks."""
        if self.reset_method == RESET_NONE:
            return
        for name in PACO_NETWORKS:
            network = getattr(module, name, None)
            if isinstance(network, PaCoNetwork):
                network.reset_task_weights_(self.diverged, self.reset_method, self.generator)


class KeepAllRows:
    """Every method but PaCo: nothing is masked out or reset."""

    def rows_kept(self, task_loss: torch.Tensor, task_id: torch.Tensor) -> float:
        """1: every row counts (x * 1.0 is x, bit for bit)."""
        return 1.0

    def metrics(self) -> dict[str, torch.Tensor]:
        """Nothing to report."""
        return {}

    def reset_(self, module: torch.nn.Module) -> None:
        """Nothing to reset."""
