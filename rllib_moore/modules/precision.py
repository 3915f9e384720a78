"""Mixed precision of the learner's forward passes: `learner_precision` fp32 | bf16 | auto.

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
auto: bf16 where the learner's device multiplies bf16 matrices in hardware (a CPU with AMX or
AVX512-BF16, a CUDA GPU of compute capability 8.0 or more), fp32 elsewhere. Without that hardware
bf16 is emulated: an MT10 MOORE update on an AVX2-only CPU (AMD EPYC, Zen 3) takes 6.9x longer in
bf16 than in fp32 (benchmarks/results/metaworld_precision_avx2.json, interleaved rounds on a shared
CPU), so an explicit bf16 there logs a warning.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from typing import Callable, TypeVar

import torch

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}  # learner_precision -> autocast dtype (None: no autocast)
AUTO = "auto"  # learner_precision: bf16 where the device has bf16 matmul hardware, else fp32
PRECISION_CHOICES = (*PRECISIONS, AUTO)

F = TypeVar("F", bound=Callable)
logger = logging.getLogger(__name__)


def has_native_bf16(device_type: str) -> bool:
    """Whether this machine's `device_type` multiplies bf16 matrices in hardware (CPU: AMX or
    AVX512-BF16; CUDA: compute capability 8.0+), not by emulation."""
    if device_type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)
    if device_type == "cpu":
        return torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    return False


def resolve_precision(precision: str, device_type: str) -> str:
    """The precision a learner on `device_type` runs: fp32 | bf16 as given, auto by the hardware;
    bf16 on a device without bf16 hardware logs a warning (it runs many times slower)."""
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"learner_precision={precision!r} is unknown; use one of {list(PRECISION_CHOICES)}")
    if precision == "fp32":
        return precision
    native = has_native_bf16(device_type)
    if precision == AUTO:
        return "bf16" if native else "fp32"
    if precision == "bf16" and not native:
        logger.warning(
            "learner_precision='bf16' on a %s without bf16 matmul hardware (AMX, AVX512-BF16 or CUDA 8.0+) "
            "emulates bf16: the updates run many times slower than fp32 (6.9x for MT10 MOORE on an AVX2 CPU); "
            "use learner_precision 'auto' or 'fp32'", device_type.upper())
    return precision


def forward_precision(precision: str, device_type: str) -> contextlib.AbstractContextManager:
    """The context of a learner's network forward passes: autocast to bf16, or nothing for fp32
    (`precision` as resolve_precision returns it)."""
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
