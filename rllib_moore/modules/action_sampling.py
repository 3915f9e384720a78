"""The env runners' and the evaluation's step: a module's action-distribution inputs for a few
rows, and actions with their log-probabilities drawn from them.

They draw one action per row every step; building RLlib's TorchCategorical (a
torch.distributions.Categorical, with its argument checks) costs ~170 us a step for 3 rows
here, the few tensor ops below ~60 us. Same distributions as RLlib's.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchCategorical, TorchSquashedGaussian

from rllib_moore.envs.multitask import OBS, TASK_ID


def exploration_dist_inputs(module, observations: list[dict], device: torch.device) -> torch.Tensor:
    """module._forward_exploration's action-distribution inputs [B, ...] for B task-id observations:
    computed in numpy where the module offers it (numpy_actor, modules/fast/numpy_network.py)."""
    obs = np.stack([o[OBS] for o in observations])
    task_id = np.array([o[TASK_ID] for o in observations])
    numpy_actor = getattr(module, "numpy_actor", None)
    forward = numpy_actor(len(obs)) if numpy_actor is not None else None
    if forward is not None:
        return torch.from_numpy(forward(obs, task_id))
    batch = {Columns.OBS: {OBS: torch.as_tensor(obs, device=device), TASK_ID: torch.as_tensor(task_id, device=device)}}
    # RLModule's private hook: the public forward_exploration() would add a module.eval()/train() per env
    # step (no layer here depends on the mode: the same outputs, only slower).
    return module._forward_exploration(batch)[Columns.ACTION_DIST_INPUTS]


def categorical(logits: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(actions [B], log-probabilities [B]) drawn from softmax(logits [B, n])."""
    logp = torch.log_softmax(logits, dim=-1)
    actions = torch.multinomial(logp.exp(), 1, replacement=True, generator=generator)  # [B, 1]
    return actions.squeeze(1), logp.gather(1, actions).squeeze(1)


def squashed_gaussian(dist_inputs: torch.Tensor, generator: torch.Generator | None = None,
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """(tanh(mu + sigma * eps), log-prob) from [B, 2|A|] = [mean, log_std]; reparameterised."""
    mean, log_std = dist_inputs.chunk(2, dim=-1)
    eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    u = mean + log_std.exp() * eps
    # Normal log-density of u minus log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)).
    logp = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    logp = logp - 2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))
    return torch.tanh(u), logp.sum(-1)


def sample_actions(dist_cls: type, dist_inputs: torch.Tensor, generator: torch.Generator | None = None,
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """(actions, log-probabilities) of a module's exploration distribution class."""
    if issubclass(dist_cls, TorchCategorical):
        return categorical(dist_inputs, generator)
    if issubclass(dist_cls, TorchSquashedGaussian):
        return squashed_gaussian(dist_inputs, generator)
    raise ValueError(f"action distribution {dist_cls.__name__} is not supported; use a Discrete or Box action space")
