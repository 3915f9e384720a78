"""Exact deduplication of float rows: a function computed once per distinct row, then gathered.

MiniGrid's symbolic views repeat, whole (an agent facing the same wall) and in their 4x4
windows: the fast network (modules/fast/network.py) runs once per distinct (view, task) row and
ConvExperts once per distinct window (modules/experts.py); the backward of the gather adds the gradients of
equal rows, so values and gradients are the dense computation's up to float rounding.
"""

from __future__ import annotations

import functools

import torch


def distinct_rows(rows: torch.Tensor, max_fraction: float = 1.0, multipliers: torch.Tensor | None = None):
    """rows [N, D] float32 -> (distinct rows [U, D], index [N] with distinct[index] == rows), or None.

    Rows are grouped by a 64-bit hash of their bits, then checked equal to their group's
    representative, so the result is exact: a hash collision (or a NaN) returns None, as do
    U > max_fraction N and rows that are not float32. `multipliers` ([D] int64) replaces the
    hash's constants (for tests).
    """
    if rows.dtype != torch.float32:
        return None
    bits = rows.contiguous().view(torch.int32).to(torch.int64)  # [N, D]
    bits = bits ^ (bits >> 16)  # the float's high bits (sign, exponent) into the low ones
    keys = (bits * (_hash_multipliers(rows.shape[1]) if multipliers is None else multipliers)).sum(1)  # [N], wraps mod 2^64
    keys, index = torch.unique(keys, return_inverse=True)
    if len(keys) > max_fraction * len(rows):
        return None
    first = torch.empty(len(keys), dtype=torch.int64).scatter_(0, index, torch.arange(len(rows)))  # a row of each key
    distinct = rows.index_select(0, first)
    if not torch.equal(distinct.index_select(0, index), rows):
        return None
    return distinct, index


@functools.lru_cache(maxsize=None)
def _hash_multipliers(dim: int) -> torch.Tensor:
    """dim odd 63-bit constants, the same in every process (a private generator: the global RNG is untouched)."""
    generator = torch.Generator().manual_seed(dim)
    return torch.randint(1, 2**62, (dim,), generator=generator, dtype=torch.int64) * 2 + 1


def distinct_inputs(x: torch.Tensor, task_id: torch.Tensor, max_fraction: float):
    """x [B, ...] float32, task_id [B] -> (distinct x [U, ...], their task ids [U], index [B]), or None."""
    rows = torch.cat([x.reshape(len(x), -1), task_id.to(x.dtype).unsqueeze(1)], dim=1)  # [B, D + 1]
    found = distinct_rows(rows, max_fraction)
    if found is None:
        return None
    distinct, index = found
    return distinct[:, :-1].reshape(-1, *x.shape[1:]), distinct[:, -1].long(), index
