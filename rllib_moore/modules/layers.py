"""Layers several networks share: the MLPs of heads and trunks, and the one-expert CNN embedding of an image."""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.experts import ConvExperts

Hidden = int | tuple[int, ...] | None  # model_config.head_hidden: one hidden layer, several, or none


def tanh_mlp(in_dim: int, hidden: Hidden, out_dim: int) -> nn.Module:
    """Linear layers of widths in_dim -> *hidden -> out_dim, tanh between them (one Linear without hidden)."""
    widths = () if hidden is None else (hidden,) if isinstance(hidden, int) else tuple(hidden)
    if not widths:
        return nn.Linear(in_dim, out_dim)
    dims = (in_dim, *widths, out_dim)
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(zip(dims, dims[1:])):
        layers += [nn.Tanh(), nn.Linear(d_in, d_out)] if i else [nn.Linear(d_in, d_out)]
    return nn.Sequential(*layers)


def relu_mlp(dims: tuple[int, ...]) -> nn.Sequential:
    """Linear layers of widths dims, ReLU between them, a linear last layer."""
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(zip(dims, dims[1:])):
        layers += [nn.ReLU(), nn.Linear(d_in, d_out)] if i else [nn.Linear(d_in, d_out)]
    return nn.Sequential(*layers)


def relu_layers(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    """Linear layers of widths in_dim -> *hidden, each followed by a ReLU (no layers without hidden)."""
    dims = (in_dim, *hidden)
    return nn.Sequential(*(m for d_in, d_out in zip(dims, dims[1:]) for m in (nn.Linear(d_in, d_out), nn.ReLU())))


class CNNEmbedding(nn.Module):
    """f(s) of an image: the paper's MiniGrid CNN (one expert), flattened: [B, C, H, W] -> [B, 1024]."""

    def __init__(self, obs_shape: tuple[int, int, int]):
        super().__init__()
        self.cnn = ConvExperts(1, obs_shape)
        self.out_dim = self.cnn.out_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.cnn(obs)[:, 0]  # [B, d]
