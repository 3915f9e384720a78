"""The k experts, run as one batched computation: [B, ...] -> [B, k, d]."""

from __future__ import annotations

import torch
from torch import nn


class ConvExperts(nn.Module):
    """k copies of the paper's MiniGrid CNN as one grouped convolution.

    Expert: Conv(3->16, 2x2) ReLU, Conv(16->32, 2x2) ReLU, Conv(32->64, 2x2), flatten.
    The first layer is one Conv(3 -> 16k) (all experts read the same image); the next two
    use groups=k, so expert e only sees its own channels. Same init as k separate CNNs.
    The last layer is linear: MOORE applies tanh after mixing the experts.
    """

    def __init__(self, num_experts: int, obs_shape: tuple[int, int, int]):
        super().__init__()
        k, (c, h, w) = num_experts, obs_shape
        self.num_experts = k
        self.net = nn.Sequential(
            nn.Conv2d(c, 16 * k, 2),
            nn.ReLU(),
            nn.Conv2d(16 * k, 32 * k, 2, groups=k),
            nn.ReLU(),
            nn.Conv2d(32 * k, 64 * k, 2, groups=k),
        )
        self.out_dim = 64 * (h - 3) * (w - 3)  # 1024 for the 7x7 view

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [B, 3, 7, 7] -> expert outputs [B, k, 1024]."""
        h = self.net(obs)  # [B, 64k, 4, 4]
        return h.reshape(h.shape[0], self.num_experts, self.out_dim)


class MLPExperts(nn.Module):
    """k MLPs (ReLU between layers, linear last layer) as batched matmuls.

    The first layer is one Linear(in -> k * hidden) (all experts read the same input);
    the others are [k, hidden, hidden] weights applied with torch.baddbmm.
    Init: PyTorch's Linear default for every expert layer.
    """

    def __init__(self, num_experts: int, in_dim: int, hidden: tuple[int, ...] = (400, 400, 400)):
        super().__init__()
        k = self.num_experts = num_experts
        self.first = nn.Linear(in_dim, k * hidden[0])
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(hidden[:-1], hidden[1:]):
            layers = [nn.Linear(d_in, d_out) for _ in range(k)]  # default init, per expert
            self.weights.append(nn.Parameter(torch.stack([l.weight.T for l in layers]).detach()))
            self.biases.append(nn.Parameter(torch.stack([l.bias for l in layers]).unsqueeze(1).detach()))
        self.out_dim = hidden[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, in] -> expert outputs [B, k, hidden[-1]]."""
        b = x.shape[0]
        h = self.first(x).view(b, self.num_experts, -1).transpose(0, 1)  # [k, B, h]
        for w, bias in zip(self.weights, self.biases):
            h = torch.baddbmm(bias, torch.relu(h), w)  # [k, B, h]
        return h.transpose(0, 1)
