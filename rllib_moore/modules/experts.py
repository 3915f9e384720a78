"""The k experts, run as one batched computation: [B, ...] -> [B, k, d]."""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import MLP_HIDDEN, NetworkConfig


class ConvExperts(nn.Module):
    """k copies of the paper's MiniGrid CNN as one grouped convolution.

    Expert: Conv(3->16, 2x2) ReLU, Conv(16->32, 2x2) ReLU, Conv(32->64, 2x2), flatten.
    The first layer is one Conv(3 -> 16k) (all experts read the same image); the next two
    use groups=k, so expert e only sees its own channels. Same init as k separate CNNs.
    The last layer is linear: MOORE applies tanh after mixing the experts.
    Two CPU forms compute the same outputs faster (modules/fast/conv.py, chosen by modules/fast/network.py):
    PyTorch's own convolution (few rows) and the CNN once per distinct window (many rows).
    """

    def __init__(self, num_experts: int, obs_shape: tuple[int, int, int]):
        super().__init__()
        k, (c, h, w) = num_experts, obs_shape
        self.num_experts = k
        self.obs_shape = tuple(obs_shape)
        self.net = nn.Sequential(
            nn.Conv2d(c, 16 * k, 2),
            nn.ReLU(),
            nn.Conv2d(16 * k, 32 * k, 2, groups=k),
            nn.ReLU(),
            nn.Conv2d(32 * k, 64 * k, 2, groups=k),
        )
        self.out_dim = 64 * (h - 3) * (w - 3)  # 1024 for the 7x7 view

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [B, 3, 7, 7] -> expert outputs [B, k, 1024], each expert's features in (channel, y, x) order."""
        h = self.net(obs).float()  # [B, 64k, H-3, W-3]; float32 after a bf16 autocast (a no-op in fp32)
        return h.reshape(h.shape[0], self.num_experts, self.out_dim)


class MLPExperts(nn.Module):
    """k MLPs (ReLU between layers, linear last layer) as batched matmuls.

    Every layer is a [k, d_in, d_out] weight applied with torch.baddbmm on activations laid
    out [k, B, d] (contiguous per expert: no copies between layers; the first layer reads
    the shared input broadcast over the experts). Init: PyTorch's Linear default per expert.
    """

    def __init__(self, num_experts: int, in_dim: int, hidden: tuple[int, ...] = MLP_HIDDEN):
        super().__init__()
        k = self.num_experts = num_experts
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip((in_dim, *hidden[:-1]), hidden):
            layers = [nn.Linear(d_in, d_out) for _ in range(k)]  # default init, per expert
            self.weights.append(nn.Parameter(torch.stack([l.weight.T for l in layers]).detach()))
            self.biases.append(nn.Parameter(torch.stack([l.bias for l in layers]).unsqueeze(1).detach()))
        self.out_dim = hidden[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, in] -> expert outputs [B, k, hidden[-1]] (a view of a [k, B, d] tensor)."""
        h = x.unsqueeze(0).expand(self.num_experts, *x.shape)  # [k, B, in]
        for i, (w, bias) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(bias, torch.relu(h) if i else h, w)  # [k, B, d]
        return h.transpose(0, 1)


def build_experts(input_shape: tuple[int, ...], k: int, hidden: tuple[int, ...] = MLP_HIDDEN) -> nn.Module:
    """The paper's CNN for image inputs [C, H, W], its MLP (hidden layers `hidden`) for vectors [in]."""
    if len(input_shape) == 3:
        return ConvExperts(k, input_shape)
    if len(input_shape) == 1:
        return MLPExperts(k, input_shape[0], hidden)
    raise ValueError(f"observation shape {input_shape} is not supported; use [C, H, W] images or flat vectors")


def representation_size(obs_shape: tuple[int, ...], cfg: NetworkConfig = NetworkConfig()) -> int:
    """d, the size of one expert's output for a task observation of this shape (before building it)."""
    if len(obs_shape) == 3:  # ConvExperts: three 2x2 convolutions, 64 channels
        return 64 * (obs_shape[1] - 3) * (obs_shape[2] - 3)
    if len(obs_shape) == 1:  # MLPExperts' last hidden layer
        return cfg.expert_hidden[-1]
    raise ValueError(f"observation shape {obs_shape} is not supported; use [C, H, W] images or flat vectors")
