"""MOORE's mix of the expert outputs (modules/mixing.py's mix_experts), fused for large CPU batches.

Eager, Gram-Schmidt + the weighted sum + tanh are some 20 elementwise passes over [B, k, d]
tensors, forward and backward: memory traffic, not arithmetic. On the CPU, for the learner's
batches (the learner's minibatches, GAE's forward over the train batch), torch.compile (Inductor)
fuses mix_experts into a few C++ loops, forward and backward alike, with the same arithmetic
(benchmarks/mixing.py, mixing.json: 768 rows, k = 2, d = 1024: 16.2 -> 7.1 ms forward + backward;
1792 rows, k = 4: 116 -> 31 ms; MTSAC's [1280, 4, 400]: 27.6 -> 9.5 ms). Smaller batches (the env
runners' and the evaluation's few rows) stay eager: a compiled call costs more there than it fuses
(the threshold: FastPaths.compiled_min_rows, modules/fast/settings.py). Compiling takes ~10 s once per
process (one graph for every batch size, one more without autograd). Where Inductor cannot build
its kernels (no C++ compiler), a warning says so and the eager code runs.
"""

from __future__ import annotations

import logging

import torch

from rllib_moore.modules.mixing import mix_experts

logger = logging.getLogger(__name__)


_compiled_mix = None  # torch.compile(mix_experts), made at its first use
_compile_failed = False  # set when Inductor could not build its kernels in this process


class CompiledMix:
    """mix_experts, run compiled for batches of min_rows rows or more (CPU tensors), eagerly below."""

    def __init__(self, min_rows: int):
        self.min_rows = min_rows

    def __call__(self, u: torch.Tensor, w: torch.Tensor, orthogonalise: bool) -> torch.Tensor:
        """u [B, k, d], w [B, k] -> [B, d], mix_experts' values."""
        global _compiled_mix, _compile_failed
        if u.shape[0] < self.min_rows or _compile_failed:
            return mix_experts(u, w, orthogonalise)
        if _compiled_mix is None:
            _compiled_mix = torch.compile(mix_experts, dynamic=True)
        try:
            return _compiled_mix(u, w, orthogonalise)
        except torch._dynamo.exc.BackendCompilerFailed as error:
            _compile_failed = True
            logger.warning(
                "torch.compile could not build the fused expert mix (%s); running it eagerly, which is "
                "slower. Install a C++ compiler (g++) for the fast path, or set "
                "model_config.compiled_mixing: false to skip the attempt.", str(error).splitlines()[0],
            )
        return mix_experts(u, w, orthogonalise)
