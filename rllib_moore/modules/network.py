"""The MOORE network as the paper writes it: pi(s, c) = f_c(tanh(GS(h(s))^T w_c)).

h: the k experts; GS: Gram-Schmidt (MOORE only, from expert `first_expert`); w_c: task c's weights
from the task encoder; f_c: task c's output function (or one shared head). MOE is the same network
without Gram-Schmidt; the single-expert methods have one expert and no task encoder. Actor and
critic (PPO and SAC alike) are each one network. This module is the math and nothing else; the CPU
fast paths that compute the same values faster are in modules/fast/network.py.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.heads import build_head
from rllib_moore.modules.mixing import mix_experts
from rllib_moore.rules import SettingError

# The three networks of this file, by model_config.method (their Methods: modules/moore.py).
ORTHOGONAL, MIXED, ONE_EXPERT = "moore", "moe", "single_expert"


class MooreNetwork(nn.Module):
    """pi(s, c) = f_c(tanh(GS(h(s))^T w_c)); also the critic, with out_dim 1."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        check_num_experts(cfg.method, experts.num_experts, experts.out_dim)
        self.cfg = cfg
        self.num_tasks = num_tasks
        self.experts = experts
        self.orthogonalise = cfg.method == ORTHOGONAL
        self.task_encoder = None
        if cfg.method != ONE_EXPERT:  # one-hot task id -> w_c
            self.task_encoder = nn.Linear(num_tasks, experts.num_experts, bias=False)
            if cfg.task_encoder_init == "xavier":
                nn.init.xavier_uniform_(self.task_encoder.weight)
        # Gram-Schmidt's order: u_f first (first_expert), then the others; None: 0, 1, ..., k-1.
        f, k = cfg.first_expert, experts.num_experts
        self.gs_order = [f, *range(f), *range(f + 1, k)] if self.orthogonalise and f else None
        self.head = build_head(num_tasks, experts.out_dim, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        u = self.expert_outputs(x, task_id)  # [B, k, d]: h(s)
        v = self.mix(u, task_id)  # [B, d]: tanh(GS(h(s))^T w_c)
        return self.head(v, task_id)  # [B, out_dim]: f_c(v)

    def expert_inputs(self, x: torch.Tensor, task_id: torch.Tensor | None) -> torch.Tensor:
        """The experts' input: x, with the one-hot task id appended for task_id_in_input."""
        if self.cfg.task_id_in_input:
            return torch.cat([x, nn.functional.one_hot(task_id, self.num_tasks).to(x.dtype)], dim=-1)
        return x

    def expert_outputs(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """U_s = h(s), the experts' outputs: [B, k, d] (task_id only for task_id_in_input)."""
        return self.experts(self.expert_inputs(x, task_id))

    def task_weights(self, task_id: torch.Tensor) -> torch.Tensor:
        """w_c of each sample's task: [B, k] (= one_hot(task_id) @ W^T)."""
        return self.task_encoder.weight.t()[task_id]

    def mix(self, u: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v_c = tanh(GS(U_s)^T w_c): u [B, k, d] -> [B, d]; one expert: tanh(u_1)."""
        if self.task_encoder is None:
            return torch.tanh(u[:, 0])  # [B, d]
        u, w = self.in_gram_schmidt_order(u, self.task_weights(task_id))  # [B, k, d], [B, k]: w_c
        return mix_experts(u, w, self.orthogonalise)  # [B, d]

    def in_gram_schmidt_order(self, u: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The experts [B, k, d] and their weights [B, k] in Gram-Schmidt's order (u_f first)."""
        if self.gs_order is None:
            return u, w
        return u[:, self.gs_order], w[:, self.gs_order]

    def expert_representations(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """GS(U_s) for MOORE (U_s for MOE): [B, k, d], each expert at its own position."""
        u = self.expert_outputs(x, task_id)  # [B, k, d]
        if not self.orthogonalise:
            return u
        if self.gs_order is None:
            return gram_schmidt(u)
        return gram_schmidt(u[:, self.gs_order])[:, torch.tensor(self.gs_order).argsort()]

    def representation(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v_c = tanh(GS(h(s))^T w_c): [B, d], the heads' input."""
        return self.mix(self.expert_outputs(x, task_id), task_id)


def check_num_experts(method: str, num_experts: int, representation_size: int) -> None:
    """MOORE needs k <= d: Gram-Schmidt makes at most d orthonormal vectors in R^d."""
    if method == ORTHOGONAL and num_experts > representation_size:
        raise SettingError(
            f"model_config.num_experts: {num_experts} is larger than the representation size {representation_size}: "
            f"Gram-Schmidt cannot make more orthonormal vectors than dimensions; "
            f"use num_experts <= {representation_size}"
        )
