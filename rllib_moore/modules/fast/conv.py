"""ConvExperts' outputs on the CPU, faster: PyTorch's own convolution for a few rows, the CNN once
per distinct 4x4 window for many (modules/fast/network.py's ConvPaths picks one per batch)."""

from __future__ import annotations

from contextlib import contextmanager

import torch

from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.fast.distinct import distinct_rows


def forward_native_conv(experts: ConvExperts, obs: torch.Tensor) -> torch.Tensor:
    """experts.forward with PyTorch's own CPU convolution kernels instead of oneDNN's.

    oneDNN's CPU convolution has a fixed cost of ~0.2 ms a call: for the env runners' few rows
    PyTorch's own kernel is 1.5-2x faster (benchmarks/conv_backends.py)."""
    with _native_convolution():
        return experts.forward(obs)


def forward_on_distinct_windows(experts: ConvExperts, obs: torch.Tensor, max_fraction: float) -> torch.Tensor | None:
    """experts.forward with the CNN run once per distinct 4x4 window, or None where more than
    max_fraction of the windows are distinct (then forward is faster)."""
    found = distinct_windows(obs, max_fraction)
    if found is None:
        return None
    windows, index = found  # [U, C, 4, 4], [B P]
    b, _, h, w = obs.shape
    out = experts.net(windows).float().reshape(len(windows), -1)  # [U, 64k]: the CNN's output at a window's position
    out = out.index_select(0, index)  # [B P, 64k], P = (H-3)(W-3) positions, row-major
    out = out.view(b, h - 3, w - 3, experts.num_experts, 64).permute(0, 3, 4, 1, 2)  # [B, k, 64, H-3, W-3]
    return out.reshape(b, experts.num_experts, experts.out_dim)


# Each output of the three 2x2 convolutions depends on a 4x4 window of the input alone, and
# MiniGrid's symbolic views repeat their windows: a learner minibatch of MT3's (768 views,
# 12288 windows) holds ~630 distinct ones, a train batch of 6000 views ~700. Running the CNN
# once per distinct window (a [U, C, 4, 4] batch) and gathering gives the same outputs; the
# backward of the gather adds the gradients of equal windows (the batch sizes and the fraction
# from which this pays: FastPaths in modules/fast/settings.py).
WINDOW = 4


def distinct_windows(obs: torch.Tensor, max_fraction: float):
    """obs [B, C, H, W] float32 -> (distinct windows [U, C, 4, 4], index [B P] into them), or None.

    None where more than max_fraction of the B P windows are distinct, or obs is not float32.
    """
    c = obs.shape[1]
    windows = obs.unfold(2, WINDOW, 1).unfold(3, WINDOW, 1)  # [B, C, H-3, W-3, 4, 4]
    windows = windows.permute(0, 2, 3, 1, 4, 5).reshape(-1, c * WINDOW * WINDOW)  # [B P, C 16]
    found = distinct_rows(windows, max_fraction)
    if found is None:
        return None
    rows, index = found
    return rows.view(-1, c, WINDOW, WINDOW), index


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
