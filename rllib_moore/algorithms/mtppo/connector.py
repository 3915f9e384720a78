"""MTPPO's GAE connector: value targets, and advantages standardised within each task."""

from __future__ import annotations

import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.numpy import convert_to_numpy
from ray.rllib.utils.postprocessing.value_predictions import compute_value_targets

from rllib_moore.algorithms.distributed import sum_over_learners
from rllib_moore.envs.multitask import TASK_ID


class TaskNormalizedGAE(ConnectorV2):
    """GAE value targets, and advantages standardised within each task (the authors' MTPPO).

    The value targets are RLlib's (`compute_value_targets`, on the batch with the extra
    bootstrap timestep of AddOneTsToEpisodesAndTruncate, as RLlib's GeneralAdvantageEstimation
    uses). RLlib's connector then standardises over the whole batch; this one standardises each
    task's raw advantages with that task's mean and std over every learner's rows, so several
    learners compute what one learner does.
    """

    def __init__(self, input_observation_space=None, input_action_space=None, *, gamma: float, lambda_: float):
        super().__init__(input_observation_space, input_action_space)
        self.gamma, self.lambda_ = gamma, lambda_

    def __call__(self, *, rl_module, batch, episodes, **kwargs):
        for module_id, module_batch in batch.items():
            module = rl_module[module_id]
            if not isinstance(module, ValueFunctionAPI):
                continue
            with torch.no_grad():
                values = module.compute_values(module_batch)  # [N], the bootstrap rows included
            targets = compute_value_targets(
                values=convert_to_numpy(values),
                rewards=convert_to_numpy(module_batch[Columns.REWARDS]),
                terminateds=convert_to_numpy(module_batch[Columns.TERMINATEDS]),
                truncateds=convert_to_numpy(module_batch[Columns.TRUNCATEDS]),
                gamma=self.gamma,
                lambda_=self.lambda_,
            )
            targets = torch.as_tensor(targets, dtype=values.dtype, device=values.device)  # [N]
            task = module_batch[Columns.OBS][TASK_ID].long()
            module_batch[Postprocessing.ADVANTAGES] = standardize_per_task(
                targets - values, task, module_batch.get(Columns.LOSS_MASK), module.unwrapped().num_tasks
            )
            module_batch[Postprocessing.VALUE_TARGETS] = targets
        return batch


def standardize_per_task(
    adv: torch.Tensor, task: torch.Tensor, mask: torch.Tensor | None, num_tasks: int
) -> torch.Tensor:
    """(adv - mean_t) / max(std_t, 1e-4) with task t's own mean and std (masked rows excluded).

    The statistics are over every learner's rows. A task with fewer than 2 valid rows keeps its
    advantages. Per-task sums by index_add, so no host sync and no loop over tasks.
    """
    weight = torch.ones_like(adv) if mask is None else mask.to(adv.dtype)  # [N], 0 for masked rows
    count = sum_over_learners(rows_per_task(task, weight, num_tasks))  # [T]
    mean = sum_over_learners(adv.new_zeros(num_tasks).index_add_(0, task, adv * weight)) / count.clamp_min(1)
    centred = adv - mean[task]  # [N]
    var = sum_over_learners(adv.new_zeros(num_tasks).index_add_(0, task, centred.square() * weight))
    var = var / (count - 1).clamp_min(1)
    normalised = centred / var.sqrt().clamp_min(1e-4)[task]
    return torch.where((count >= 2)[task], normalised, adv)


def rows_per_task(task: torch.Tensor, weight: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """The weighted row count of every task, [N] -> [T] (index_add: no host sync)."""
    return weight.new_zeros(num_tasks).index_add_(0, task, weight)
