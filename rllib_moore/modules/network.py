"""The MOORE network: experts -> Gram-Schmidt -> task-weighted mix -> tanh -> output head.

MOE is the same network without Gram-Schmidt; MTPPO / MTSAC use one expert and no task
encoder. Actor and critic (PPO and SAC alike) are each one MooreNetwork.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import SINGLE_EXPERT_METHODS, NetworkConfig, check_num_experts
from rllib_moore.modules.distinct import distinct_inputs
from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.heads import MultiHead, SingleHead, is_grouped
from rllib_moore.modules.mixing import mix_experts

# From this many CPU rows on, a network whose experts' inputs repeat (ConvExperts on MiniGrid's
# views) runs once per distinct (observation, task) row, if at most 3/4 of them are distinct
# (modules/distinct.py): a learner minibatch of MT3 holds ~1/3 distinct rows early in training.
DISTINCT_ROWS_MIN_ROWS = 64
DISTINCT_ROWS_MAX_FRACTION = 0.75


class MooreNetwork(nn.Module):
    """pi(s, c) = f_theta(tanh(GS(h_phi(s))^T w_c)); also the critic, with out_dim 1."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        check_num_experts(cfg, experts.out_dim)
        self.cfg = cfg
        self.num_tasks = num_tasks
        self.experts = experts
        self.orthogonalise = cfg.method == "moore"
        self.task_encoder = None
        if cfg.method not in SINGLE_EXPERT_METHODS:
            self.task_encoder = nn.Linear(num_tasks, cfg.k, bias=False)  # one-hot -> w_c
            if cfg.task_encoder_init == "xavier":
                nn.init.xavier_uniform_(self.task_encoder.weight)
        head_cls = MultiHead if cfg.heads == "multi" else SingleHead
        self.head = head_cls(num_tasks, experts.out_dim, out_dim, cfg.head_hidden)

    def expert_outputs(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """U_s, the experts' outputs: [B, k, d] (task_id only for task_id_in_input)."""
        if self.cfg.task_id_in_input:
            x = torch.cat([x, nn.functional.one_hot(task_id, self.num_tasks).to(x.dtype)], dim=-1)
        return self.experts(x)

    def gram_schmidt_order(self) -> list[int]:
        """The order Gram-Schmidt takes the experts in: u_f first (first_expert), then the others."""
        f, k = self.cfg.first_expert, self.cfg.k
        return [f, *range(f), *range(f + 1, k)]

    def expert_representations(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """U_s, orthonormalised for MOORE: [B, k, d], each expert at its own position."""
        u = self.expert_outputs(x, task_id)
        if not self.orthogonalise:
            return u
        if self.cfg.first_expert:
            order = self.gram_schmidt_order()
            return gram_schmidt(u[:, order])[:, torch.tensor(order).argsort()]
        return gram_schmidt(u)

    def task_weights(self, task_id: torch.Tensor) -> torch.Tensor:
        """w_c of each sample's task: [B, k] (= one_hot(task_id) @ W^T)."""
        return self.task_encoder.weight.t()[task_id]

    def representation(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v_c = tanh(V_s^T w_c): [B, d]."""
        u = self.expert_outputs(x, task_id)  # [B, k, d]
        if self.task_encoder is None:
            return torch.tanh(u[:, 0])
        w = self.task_weights(task_id)  # [B, k]
        if self.orthogonalise and self.cfg.first_expert:  # GS in its order; the weights follow their experts
            order = self.gram_schmidt_order()
            u, w = u[:, order], w[:, order]
        return mix_experts(u, w, self.orthogonalise, allow_compiled=self.cfg.compiled_mixing)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """[B, ...], [B] -> [B, out_dim]."""
        repeats = self.cfg.distinct_inputs and getattr(self.experts, "inputs_repeat", False)
        if repeats and x.device.type == "cpu" and len(x) >= DISTINCT_ROWS_MIN_ROWS:
            found = distinct_inputs(x, task_id, DISTINCT_ROWS_MAX_FRACTION)
            if found is not None:  # each distinct (observation, task) row once: [U, out], gathered to [B, out]
                x_distinct, task_distinct, index = found
                return self._forward(x_distinct, task_distinct).index_select(0, index)
        return self._forward(x, task_id)

    def _forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """forward, every row computed."""
        if isinstance(self.head, MultiHead) and self.head.groups_by_task(x) and not is_grouped(task_id):
            # Rows sorted by task at the input, so each head reads a contiguous slice: the sort's
            # backward then runs on the [B, out] outputs, not on the [B, d] representations.
            order = torch.argsort(task_id, stable=True)
            out = self.head(self.representation(x[order], task_id[order]), task_id[order])
            return out[torch.argsort(order)]
        return self.head(self.representation(x, task_id), task_id)
