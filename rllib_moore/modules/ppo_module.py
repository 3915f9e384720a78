"""The RLModule of multi-task PPO: a MOORE actor and a MOORE critic of the same shape."""

from __future__ import annotations

import contextlib
from typing import Any

import gymnasium as gym
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, ValueFunctionAPI
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule
from ray.rllib.utils.annotations import override

from rllib_moore.envs.multitask import OBS, TASK_ID, check_multitask_space
from rllib_moore.modules.experts import build_experts as experts_of_shape
from rllib_moore.modules.config import NetworkSpec
from rllib_moore.modules.methods import build_method, network_config
from rllib_moore.modules.fast.numpy_network import NumpyNetwork
from rllib_moore.modules.rllib_warnings import quiet_rl_module_config_deprecation
from rllib_moore.modules.transfer import load_frozen_experts

quiet_rl_module_config_deprecation()  # before RLlib builds this module (rllib_warnings.py says why)


def build_experts(obs_space: gym.spaces.Box, k: int) -> torch.nn.Module:
    """The paper's CNN for image observations [C, H, W], its MLP for vectors."""
    return experts_of_shape(tuple(obs_space.shape), k)


class MoorePPOTorchRLModule(TorchRLModule, ValueFunctionAPI, InferenceOnlyAPI):
    """Actor: logits of pi(a | s, c). Critic: V(s, c). Env runners build the actor only."""

    def setup(self):
        obs_space, num_tasks = check_multitask_space(self.observation_space)
        cfg = network_config(self.model_config)
        self.num_tasks = num_tasks
        shape = tuple(obs_space.shape)
        self.actor = build_method(NetworkSpec(shape, num_tasks, int(self.action_space.n)), cfg)
        if not self.inference_only:
            self.critic = build_method(NetworkSpec(shape, num_tasks, 1), cfg)
            if cfg.transfer_from:  # env runners get the frozen experts with the weights they sync
                load_frozen_experts(self, cfg.transfer_from)

    # RLModule's documented override point of the new API stack: its public forward_* methods call it.
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        return {Columns.ACTION_DIST_INPUTS: self.actor(obs[OBS], obs[TASK_ID].long())}

    def numpy_actor(self, rows: int) -> NumpyNetwork | None:
        """The actor's forward in numpy for a batch of `rows` (env runners, evaluation), or None
        where _forward_exploration serves (modules/fast/numpy_network.py; a method without one: None)."""
        numpy_forward = getattr(self.actor, "numpy_forward", None)
        return None if numpy_forward is None else numpy_forward(rows)

    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        """V(s, c): [B]."""
        obs = batch[Columns.OBS]
        return self.critic(obs[OBS], obs[TASK_ID].long()).squeeze(-1)

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["critic"]

    def no_sync(self) -> contextlib.AbstractContextManager:
        """RLlib's learner enters DDP's no_sync() around the optimiser step when there are several
        learners; MTPPO's learners average their gradients themselves, so there is nothing to pause."""
        return contextlib.nullcontext()
