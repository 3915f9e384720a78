"""MOORE's mix of the expert outputs, v_c = tanh(sum_i w_c,i v_i) (its fused form for large CPU batches: modules/fast/mixing.py)."""

from __future__ import annotations

import torch

from rllib_moore.modules.gram_schmidt import gram_schmidt


def mix_experts(u: torch.Tensor, w: torch.Tensor, orthogonalise: bool) -> torch.Tensor:
    """tanh(sum_i w_i v_i), v = GS(u) for MOORE or u for MOE: u [B, k, d], w [B, k] -> [B, d]."""
    v = gram_schmidt(u) if orthogonalise else u  # [B, k, d]
    return torch.tanh((w.unsqueeze(-1) * v).sum(1))  # [B, d]
