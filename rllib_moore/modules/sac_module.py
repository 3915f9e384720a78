"""The RLModule of multi-task SAC: a MOORE actor, twin MOORE critics over (s, a), their targets,
and the per-task temperature log_alpha.

forward_train computes every network output the SAC losses need (so that RLlib's DDP wrapper
sees all of them with several learners); the losses themselves are in algorithms/mtsac.py.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchSquashedGaussian
from ray.rllib.core.learner.utils import make_target_network
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, QNetAPI, TargetNetworkAPI
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule
from ray.rllib.utils.annotations import override
from torch.func import functional_call

from rllib_moore.envs.multitask import OBS, TASK_ID, check_multitask_space
from rllib_moore.modules.action_sampling import squashed_gaussian
from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.methods import build_method, network_config
from rllib_moore.modules.rllib_warnings import quiet_rl_module_config_deprecation

quiet_rl_module_config_deprecation()  # before RLlib builds this module (rllib_warnings.py says why)

LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0
# The MetaWorld networks (docs/authors_settings.md, Meta-World: MTSAC settings): Linear(400 -> 2|A|) heads,
# Xavier task encoder, Xavier heads (docs/authors_settings.md, Details found in the authors' code).
SAC_NETWORK_DEFAULTS = {"head_hidden": None, "task_encoder_init": "xavier", "head_init": "xavier"}
# The model_config key MTSACConfig adds (its `initial_alpha`): every task's alpha at the start.
INITIAL_ALPHA = "initial_alpha"

# forward_train outputs (all [B] unless noted).
Q1, Q2 = "q1", "q2"                      # Q(s, a) of the replayed action
NEW_ACTION_LOGP = "new_action_logp"      # log pi(a~ | s), a~ ~ pi(. | s), reparameterised
Q_NEW_ACTION = "q_new_action"            # min_i Q_i(s, a~), critics' weights frozen
NEXT_LOGP = "next_logp"                  # log pi(a' | s'), no gradient
TARGET_Q_NEXT = "target_q_next"          # min_i Q_target_i(s', a'), no gradient


class MooreSACTorchRLModule(TorchRLModule, QNetAPI, TargetNetworkAPI, InferenceOnlyAPI):
    """Actor: [mean, log_std] of pi(a | s, c). Critics: Q1, Q2(s, a, c). Env runners build the actor only."""

    def setup(self):
        obs_space, num_tasks = check_multitask_space(self.observation_space)
        cfg = network_config({**SAC_NETWORK_DEFAULTS, **(self.model_config or {})})
        obs_dim, act_dim = obs_space.shape[0], self.action_space.shape[0]
        self.num_tasks = num_tasks
        self.actor = self._network(cfg, obs_dim, 2 * act_dim)
        if not self.inference_only:
            self.critic = self._network(cfg, obs_dim + act_dim, 1)
            self.critic_twin = self._network(cfg, obs_dim + act_dim, 1)
            initial_alpha = float((self.model_config or {}).get(INITIAL_ALPHA, 1.0))
            # One temperature per task, alpha = initial_alpha (1: log_alpha 0, the authors').
            self.log_alpha = torch.nn.Parameter(torch.full((num_tasks,), math.log(initial_alpha)))
            self.make_target_networks()

    def _network(self, cfg: NetworkConfig, in_dim: int, out_dim: int) -> torch.nn.Module:
        """The network of cfg.method: x [B, in_dim], task_id [B] -> [B, out_dim]."""
        return build_method(NetworkSpec((in_dim,), self.num_tasks, out_dim), cfg)

    # -- acting -------------------------------------------------------------------------------

    def actor_outputs(self, obs: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """[mean, log_std] with log_std clipped to [-10, 2]: [B, 2|A|]."""
        mean, log_std = self.actor(obs, task_id).chunk(2, dim=-1)
        return torch.cat([mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)], dim=-1)

    # RLModule's documented override point of the new API stack: its public forward_* methods call it.
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        return {Columns.ACTION_DIST_INPUTS: self.actor_outputs(obs[OBS], obs[TASK_ID].long())}

    def get_exploration_action_dist_cls(self):
        return TorchSquashedGaussian

    def get_inference_action_dist_cls(self):
        return TorchSquashedGaussian

    def get_train_action_dist_cls(self):
        return TorchSquashedGaussian

    # -- training -----------------------------------------------------------------------------

    # RLModule's documented override point of forward_train (the learner's forward).
    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        """Every network output of one SAC update; the batch holds flat columns (see replay.py)."""
        obs, task, action = batch[Columns.OBS], batch[TASK_ID].long(), batch[Columns.ACTIONS]
        out = {
            Q1: self._q(self.critic, obs, action, task),
            Q2: self._q(self.critic_twin, obs, action, task),
        }
        new_action, out[NEW_ACTION_LOGP] = squashed_gaussian(self.actor_outputs(obs, task))
        # The actor's loss must not move the critics: evaluate them with detached weights.
        out[Q_NEW_ACTION] = torch.min(
            self._q(self.critic, obs, new_action, task, frozen=True),
            self._q(self.critic_twin, obs, new_action, task, frozen=True),
        )
        with torch.no_grad():
            out.update(self.forward_target(batch))
        return out

    @override(TargetNetworkAPI)
    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        """a' ~ pi(. | s') and min_i Q_target_i(s', a'), without gradients."""
        next_obs, task = batch[Columns.NEXT_OBS], batch[TASK_ID].long()
        next_action, next_logp = squashed_gaussian(self.actor_outputs(next_obs, task))
        target_q = torch.min(
            self._q(self.target_critic, next_obs, next_action, task),
            self._q(self.target_critic_twin, next_obs, next_action, task),
        )
        return {NEXT_LOGP: next_logp, TARGET_Q_NEXT: target_q}

    def _q(self, critic: torch.nn.Module, obs, action, task, frozen: bool = False) -> torch.Tensor:
        """Q(s, a, c): [B]; frozen: gradients reach the action but not the critic's weights."""
        x = torch.cat([obs, action], dim=-1)
        if frozen:
            weights = {name: p.detach() for name, p in critic.named_parameters()}
            return functional_call(critic, weights, (x, task)).squeeze(-1)
        return critic(x, task).squeeze(-1)

    @override(QNetAPI)
    def compute_q_values(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Q1(s, a, c) of the batch's actions: [B]."""
        return self._q(self.critic, batch[Columns.OBS], batch[Columns.ACTIONS], batch[TASK_ID].long())

    @override(TargetNetworkAPI)
    def make_target_networks(self) -> None:
        self.target_critic = make_target_network(self.critic)
        self.target_critic_twin = make_target_network(self.critic_twin)

    @override(TargetNetworkAPI)
    def get_target_network_pairs(self) -> list[tuple[torch.nn.Module, torch.nn.Module]]:
        return [(self.critic, self.target_critic), (self.critic_twin, self.target_critic_twin)]

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["critic", "critic_twin", "target_critic", "target_critic_twin", "log_alpha"]
