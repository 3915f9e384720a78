"""FiLM (Perez et al. 2018, "FiLM: Visual Reasoning with a General Conditioning Layer"): one trunk,
the single expert's layers, whose every layer output is modulated feature-wise by the task.

    z_c = context(c)                          # [e]: the task embedding (modules/task_context.py)
    gamma_l, beta_l = G_l z_c + b_l           # per trunk layer l, one pair per feature
    h_l = gamma_l * layer_l(h_{l-1}) + beta_l # before the ReLU (FiLM's place), and on the last layer
    out = f_c(tanh(h_L))                      # the single expert's tanh, then the head

Vector states: each Linear of `expert_hidden` is modulated per unit. MiniGrid images: each of the
CNN's three convolutions is modulated per channel (the same gamma, beta at every position, as
FiLM does on feature maps), before the flatten. G_l starts at zero and b_l at (1, 0), so a new
network is exactly the unmodulated single expert (gamma = 1, beta = 0).
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import ConvExperts, representation_size
from rllib_moore.modules.heads import build_head
from rllib_moore.modules.layers import relu_mlp
from rllib_moore.modules.method import Method
from rllib_moore.modules.task_context import TASK_CONTEXT_RULES, TaskContext, check_no_task_id_input


def build_trunk(input_shape: tuple[int, ...], hidden: tuple[int, ...]) -> nn.Sequential:
    """The single expert's layers: the paper's CNN for [C, H, W], Linear layers of `hidden` (ReLU between) for [in]."""
    if len(input_shape) == 3:
        return ConvExperts(1, input_shape).net
    if len(input_shape) == 1:
        return relu_mlp((input_shape[0], *hidden))
    raise ValueError(f"observation shape {input_shape} is not supported; use [C, H, W] images or flat vectors")


def is_modulated(layer: nn.Module) -> bool:
    """Whether FiLM modulates this trunk layer's output (its Linear and Conv2d layers)."""
    return isinstance(layer, (nn.Linear, nn.Conv2d))


class FilmGenerator(nn.Module):
    """z_c [B, e] -> (gamma, beta), each [B, C]; at init gamma = 1, beta = 0 for every task."""

    def __init__(self, context_dim: int, features: int):
        super().__init__()
        self.linear = nn.Linear(context_dim, 2 * features)
        nn.init.zeros_(self.linear.weight)
        with torch.no_grad():
            self.linear.bias.copy_(torch.cat([torch.ones(features), torch.zeros(features)]))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z_c [B, e] -> (gamma [B, C], beta [B, C])."""
        gamma, beta = self.linear(z).chunk(2, dim=-1)  # [B, C], [B, C]
        return gamma, beta


class FilmNetwork(nn.Module):
    """f_c(tanh(h_L)) with h_l = gamma_l(c) * layer_l(h_{l-1}) + beta_l(c)."""

    def __init__(self, trunk: nn.Sequential, out_features: int, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        self.trunk = trunk
        self.context = TaskContext(num_tasks, cfg)
        widths = [l.out_features if isinstance(l, nn.Linear) else l.out_channels for l in trunk if is_modulated(l)]
        self.generators = nn.ModuleList(FilmGenerator(self.context.dim, c) for c in widths)
        self.head = build_head(num_tasks, out_features, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        return self.head(torch.tanh(self.features(x, self.context(task_id))), task_id)

    def features(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The modulated trunk: x [B, ...], z_c [B, e] -> h_L flattened [B, d]."""
        generators = iter(self.generators)
        h = x
        for layer in self.trunk:
            h = layer(h)  # [B, C] or [B, C, H, W]
            if is_modulated(layer):
                gamma, beta = next(generators)(z)  # [B, C] each
                shape = (*gamma.shape, *[1] * (h.dim() - 2))  # per channel on feature maps
                h = gamma.view(shape) * h + beta.view(shape)
        return h.flatten(1)  # [B, d]


def build_film(spec: NetworkSpec, cfg: NetworkConfig) -> FilmNetwork:
    """FiLM on the single expert's layers for this input (num_experts is not used)."""
    check_no_task_id_input(cfg)
    trunk = build_trunk(spec.input_shape, cfg.expert_hidden)
    return FilmNetwork(trunk, representation_size(spec.input_shape, cfg), spec.num_tasks, spec.out_dim, cfg)


FILM = Method(
    name="film", build=build_film, shared=("trunk",), one_expert=True, rules=TASK_CONTEXT_RULES,
    summary="one expert's layers, each output scaled and shifted per feature by the task's context (Perez et al. 2018)",
)
