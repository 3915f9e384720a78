"""CARE (Sodhani, Zhang and Pineau 2021, "Multi-Task Reinforcement Learning with Context-based
Representations"): k encoders of the state mixed by attention weights from the task's context.

    z_c = context(c)                      # [e]: the task embedding (modules/task_context.py)
    alpha_c = softmax(W z_c)              # [k]: one weight per encoder, summing to 1
    v = tanh(sum_i alpha_c,i h_i(s))      # [d]: the mixed representation
    out = f_c([v, z_c])                   # the head reads the representation and the context

The encoders h_i are the paper's experts (modules/experts.py: the MLP of `expert_hidden` on vector
states, the CNN on MiniGrid images), so CARE, MOE and MOORE differ only in how they mix them. CARE's
own code (facebookresearch/mtrl, on MT10) uses 6 encoders of 50 features and a 50-d context from
pretrained language embeddings of the task descriptions; here e = task_embedding_dim (50) and the
context is learned from the task id, or read (frozen) from task_embeddings_file. The tanh after the
mix is MOORE's (the same squashing of the representation for every mixing method).
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import build_experts
from rllib_moore.modules.heads import build_head
from rllib_moore.modules.method import Method
from rllib_moore.modules.task_context import TASK_CONTEXT_RULES, TaskContext, check_no_task_id_input


class CareNetwork(nn.Module):
    """f_c([tanh(sum_i alpha_c,i h_i(s)), z_c]) with alpha_c = softmax(W z_c)."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        self.experts = experts
        self.context = TaskContext(num_tasks, cfg)
        self.attention = nn.Linear(self.context.dim, experts.num_experts)  # z_c -> k scores
        self.head = build_head(num_tasks, experts.out_dim + self.context.dim, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        z = self.context(task_id)  # [B, e]
        u = self.experts(x)  # [B, k, d]
        v = torch.tanh(torch.einsum("bk,bkd->bd", self.attention_weights(z), u))  # [B, d]
        return self.head(torch.cat([v, z], dim=-1), task_id)  # [B, out_dim]

    def attention_weights(self, z: torch.Tensor) -> torch.Tensor:
        """alpha_c = softmax(W z_c): z [B, e] -> [B, k], each row summing to 1."""
        return torch.softmax(self.attention(z), dim=-1)


def build_care(spec: NetworkSpec, cfg: NetworkConfig) -> CareNetwork:
    """CARE over num_experts of the paper's experts of the input (modules/experts.py)."""
    check_no_task_id_input(cfg)
    return CareNetwork(build_experts(spec.input_shape, cfg.num_experts, cfg.expert_hidden), spec.num_tasks, spec.out_dim, cfg)


CARE = Method(
    name="care", build=build_care, shared=("experts",), rules=TASK_CONTEXT_RULES,
    summary="k encoders mixed by attention from the task's context z_c; the head reads [mix, z_c] (Sodhani et al. 2021)",
)
