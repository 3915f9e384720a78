"""CARE (Sodhani, Zhang and Pineau 2021, "Multi-Task Reinforcement Learning with Context-based
Representations"): k small encoders of the state mixed by attention weights from the task's
context, then a shared trunk on [mixture, context] (the network of the JAX reference,
docs/methods.md).

    z_c = g(relu(E c))                   # [e]: the task embedding E c (modules/task_context.py) through the context MLP g
    alpha_c = softmax(a(z_c))            # [k]: the attention MLP a, one weight per encoder, summing to 1
    v = sum_i alpha_c,i h_i(s)           # [e]: the mixture of the k encoders' outputs (no squashing)
    out = f_c(trunk([v, z_c]))           # the ReLU trunk (trunk_hidden), then the head (build_head)

g, a and the encoders h_i are MLPs of `encoder_hidden` (ReLU between, a linear last layer) with e,
k and e outputs; e is `task_embedding_dim`. On MiniGrid images each h_i is the paper's CNN
(modules/experts.py's ConvExperts: 1024 features), so v has 1024 entries there.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import build_experts
from rllib_moore.modules.layers import relu_mlp
from rllib_moore.modules.method import Method
from rllib_moore.modules.task_context import TASK_CONTEXT_RULES, TaskContext, check_no_task_id_input, trunk_and_head


class CareNetwork(nn.Module):
    """f_c(trunk([sum_i alpha_c,i h_i(s), z_c])) with z_c = g(relu(E c)) and alpha_c = softmax(a(z_c))."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        self.experts = experts  # the k encoders h_i: [B, ...] -> [B, k, d]
        self.context = TaskContext(num_tasks, cfg)
        e = self.context.dim
        self.context_mlp = relu_mlp((e, *cfg.encoder_hidden, e))  # g
        self.attention = relu_mlp((e, *cfg.encoder_hidden, experts.num_experts))  # a: z_c -> k scores
        self.trunk, self.head = trunk_and_head(num_tasks, experts.out_dim + e, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        z = self.task_context(task_id)  # [B, e]
        v = torch.einsum("bk,bkd->bd", self.attention_weights(z), self.experts(x))  # [B, d]
        return self.head(self.trunk(torch.cat([v, z], dim=-1)), task_id)  # [B, out_dim]

    def task_context(self, task_id: torch.Tensor) -> torch.Tensor:
        """z_c = g(relu(E c)): task_id [B] -> [B, e]."""
        return self.context_mlp(torch.relu(self.context(task_id)))

    def attention_weights(self, z: torch.Tensor) -> torch.Tensor:
        """alpha_c = softmax(a(z_c)): z [B, e] -> [B, k], each row summing to 1."""
        return torch.softmax(self.attention(z), dim=-1)


def build_care(spec: NetworkSpec, cfg: NetworkConfig) -> CareNetwork:
    """CARE over num_experts encoders of the input: MLPs of encoder_hidden with e outputs, or the paper's CNN on images."""
    check_no_task_id_input(cfg)
    experts = build_experts(spec.input_shape, cfg.num_experts, (*cfg.encoder_hidden, cfg.task_embedding_dim))
    return CareNetwork(experts, spec.num_tasks, spec.out_dim, cfg)


CARE = Method(
    name="care", build=build_care, shared=("experts",), rules=TASK_CONTEXT_RULES,
    defaults={"num_experts": 6},  # the reference's MT10 number of encoders (its MT50: 10)
    summary="k small encoders mixed by attention from the task's context z_c; a trunk on [mix, z_c] (Sodhani et al. 2021)",
)
