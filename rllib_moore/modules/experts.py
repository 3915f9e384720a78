"""The k experts, run as one batched computation: [B, ...] -> [B, k, d]."""

from __future__ import annotations

from contextlib import contextmanager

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
        if obs.device.type == "cpu" and obs.shape[0] <= NATIVE_CONV_MAX_ROWS:
            with _native_convolution():
                h = self.net(obs)  # [B, 64k, 4, 4]
        else:
            h = self.net(obs)
        return h.reshape(h.shape[0], self.num_experts, self.out_dim)


# oneDNN's CPU convolution has a fixed cost of ~0.2 ms a call: for the env runners' few rows
# (one per task) PyTorch's own kernel is 1.5-2x faster. From 16 rows on, PyTorch's kernel takes
# another path and is 2-3x slower than oneDNN (benchmarks/conv_backends.py, k = 2 and 4).
NATIVE_CONV_MAX_ROWS = 12


@contextmanager
def _native_convolution():
    """PyTorch's own convolution kernels instead of oneDNN's, inside the block.

    The switch is process-wide; an RLlib env runner or learner runs its forward passes one at a time.
    """
    enabled = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = enabled


class MLPExperts(nn.Module):
    """k MLPs (ReLU between layers, linear last layer) as batched matmuls.

    Every layer is a [k, d_in, d_out] weight applied with torch.baddbmm on activations laid
    out [k, B, d] (contiguous per expert: no copies between layers; the first layer reads
    the shared input broadcast over the experts). Init: PyTorch's Linear default per expert.
    """

    def __init__(self, num_experts: int, in_dim: int, hidden: tuple[int, ...] = (400, 400, 400)):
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
