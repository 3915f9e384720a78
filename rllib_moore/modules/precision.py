"""Mixed precision of the learner's forward passes: `learner_precision` fp32 | bf16.

bf16: the networks' matmuls and convolutions (the experts' layers) run under torch.autocast in
bfloat16; the master weights, the optimiser state, the losses and the gradients stay float32
(algorithms/precision.py enters autocast for the forward passes only). The parts whose values the
losses read directly run in float32 inside autocast (`float32_under_autocast`): Gram-Schmidt's dot
products and norms (modules/gram_schmidt.py) and the output heads, whose outputs are the Q values,
values, logits and [mean, log_std] (modules/heads.py); and ConvExperts' outputs are cast to float32
right after the CNN (modules/experts.py): at MiniGrid's shapes the gathers, scatters and elementwise
ops that follow run far slower in bf16 than in float32 on the CPU (an MT3 iteration 8.9 s in bf16
against 3.9 s with the cast). benchmarks/precision_error.py measures what each float32 part saves.
fp32 enters no autocast at all: the computation is exactly the one without the setting.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Callable, TypeVar

import torch

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}  # learner_precision -> autocast dtype (None: no autocast)

F = TypeVar("F", bound=Callable)


def forward_precision(precision: str, device_type: str) -> contextlib.AbstractContextManager:
    """The context of a learner's network forward passes: autocast to bf16, or nothing for fp32."""
    if precision not in PRECISIONS:
        raise ValueError(f"learner_precision={precision!r} is unknown; use one of {sorted(PRECISIONS)}")
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device_type, dtype=dtype)


def full_precision(device_type: str) -> contextlib.AbstractContextManager:
    """Autocast off inside the block (float32 math in a bf16 forward)."""
    return torch.autocast(device_type=device_type, enabled=False)


def float32_under_autocast(fn: F) -> F:
    """fn with autocast off and its floating-point tensor arguments in float32 where autocast is
    on for the device of its first tensor argument; fn itself where it is off (fp32: no change)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        device = next(a.device.type for a in args if isinstance(a, torch.Tensor))
        if not torch.is_autocast_enabled(device):
            return fn(*args, **kwargs)
        args = tuple(a.float() if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in args)
        with full_precision(device):
            return fn(*args, **kwargs)

    return wrapped  # type: ignore[return-value]
