"""PaCo's loss maskout (Sun et al. 2022): a task whose loss passes a threshold leaves the total loss.

Pure tensor function; a learner would apply it to a PaCo network's loss and then reset the diverged
tasks' weights (modules/paco.py's PaCoNetwork.reset_task_weights_). Not yet called by MTSAC.
"""

from __future__ import annotations

import torch


def masked_task_mean(loss: torch.Tensor, task_id: torch.Tensor, num_tasks: int, threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample losses [B] -> (the mean over tasks of the per-task mean losses, tasks above
    threshold counted as 0; diverged [T] bool: the tasks present whose mean loss is above threshold)."""
    counts = torch.bincount(task_id, minlength=num_tasks).to(loss.dtype)  # [T]
    sums = torch.zeros(num_tasks, dtype=loss.dtype, device=loss.device).index_add(0, task_id, loss)  # [T]
    present = counts > 0
    per_task = sums / counts.clamp_min(1)  # [T]
    diverged = present & (per_task.detach() > threshold)
    kept = torch.where(diverged, torch.zeros_like(per_task), per_task)
    return kept.sum() / present.sum().clamp_min(1), diverged
