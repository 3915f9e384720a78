"""PCGrad (Yu et al. 2020, "Gradient Surgery for Multi-Task Learning"): task gradients that
conflict are projected onto each other's normal plane before they are combined.

Pure tensor functions; MTPPOTorchLearner (mtppo/learner.py) applies them per network.
"""

from __future__ import annotations

import torch


def project_conflicting(grads: list[torch.Tensor], generator: torch.Generator | None = None) -> list[torch.Tensor]:
    """Each g_i, against the other ORIGINAL g_j in random order: if g_i.g_j < 0, g_i -= (g_i.g_j)/||g_j||^2 g_j."""
    projected = []
    for i, g in enumerate(grads):  # each [P]
        for j in torch.randperm(len(grads), generator=generator).tolist():
            if j == i:
                continue
            # min(g_i.g_j, 0) instead of an `if`: no device sync, and exactly g_i when there is no conflict.
            norm2 = torch.dot(grads[j], grads[j]).clamp_min(torch.finfo(g.dtype).tiny)
            g = g - torch.dot(g, grads[j]).clamp(max=0) / norm2 * grads[j]
        projected.append(g)
    return projected


def pcgrad_mean(
    task_grads: torch.Tensor, generator: torch.Generator | None = None, present: torch.Tensor | None = None
) -> torch.Tensor:
    """[T, P] task gradients -> [P]: the mean over tasks after PCGrad on the shared entries.

    present [T] bool: the tasks the minibatch has (default: all). An absent task's gradient is
    zero, so it projects nothing and nothing is projected onto it; the mean is over the present.

    Entries that only one task's gradient reaches (its own output head, its column of the task
    encoder) are task-specific: they keep that task's gradient (/ T), as in Yu et al., who apply
    PCGrad to the shared parameters. Projecting the whole vector would add other tasks' multiples
    of g_j to task j's head, scaling its step by 1 + sum_i |c_ij|. The dot products are the same
    either way (heads are disjoint); the norms ||g_j|| are those of the shared part.
    """
    num_present = len(task_grads) if present is None else present.sum()
    shared = (task_grads != 0).sum(0) > 1  # [P]
    projected = project_conflicting(list(task_grads * shared), generator)  # T x [P], zero off `shared`
    return torch.where(shared, torch.stack(projected).sum(0), task_grads.sum(0)) / num_present
