"""The CPU fast paths of the networks: the same values as MooreNetwork (modules/network.py), faster.

Every shortcut and every batch size it starts or stops at is one field of FastPaths
(modules/fast/settings.py); the network
that takes them, FastMooreNetwork, chooses them once when it is built (from the model_config
switches `distinct_inputs`, `compiled_mixing`, `numpy_inference`) and runs the plain
MooreNetwork.forward on accelerators. Its parameters are MooreNetwork's (same state_dict keys), so
checkpoints and transfer are blind to the seam. Each path has an exactness test against the plain
forward (tests/test_modules.py, tests/test_numpy_network.py); the measurements behind each number
are in benchmarks/results/ and docs/benchmarks.md.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.fast.conv import forward_native_conv, forward_on_distinct_windows
from rllib_moore.modules.fast.distinct import distinct_inputs
from rllib_moore.modules.fast.heads import forward_grouped, is_grouped
from rllib_moore.modules.fast.mixing import CompiledMix
from rllib_moore.modules.fast.settings import FastPaths
from rllib_moore.modules.heads import MultiHead
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.fast.numpy_network import NumpyNetwork, numpy_snapshot


class ConvPaths:
    """ConvExperts' outputs on the CPU: PyTorch's own convolution for a few rows, the CNN once per
    distinct 4x4 window for many, the plain forward in between."""

    def __init__(self, fast: FastPaths):
        self.fast = fast

    def __call__(self, experts: ConvExperts, obs: torch.Tensor) -> torch.Tensor:
        """obs [B, C, H, W] -> [B, k, d], experts.forward's values."""
        fast, rows = self.fast, obs.shape[0]
        if fast.native_conv and rows <= fast.native_conv_max_rows:
            return forward_native_conv(experts, obs)
        if fast.distinct_windows and rows >= fast.distinct_windows_min_rows:
            out = forward_on_distinct_windows(experts, obs, fast.distinct_windows_max_fraction)
            if out is not None:
                return out
        return experts(obs)


class FastMooreNetwork(MooreNetwork):
    """MooreNetwork's values through the CPU fast paths of `fast`, chosen once here; on accelerators
    the plain MooreNetwork.forward. Same parameters as MooreNetwork."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig, fast: FastPaths):
        super().__init__(experts, num_tasks, out_dim, cfg)
        self.fast = fast
        self._distinct_rows = fast.distinct_rows and isinstance(experts, ConvExperts)  # symbolic grid views repeat; states do not
        self._conv_paths = ConvPaths(fast) if isinstance(experts, ConvExperts) else None
        mixes = fast.compiled_mixing and self.task_encoder is not None
        self._compiled_mix = CompiledMix(fast.compiled_min_rows) if mixes else None
        self._grouped_heads = fast.grouped_heads and isinstance(self.head, MultiHead)
        self._numpy_inference = fast.numpy_inference and NumpyNetwork.supports(self)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """MooreNetwork.forward: x [B, ...], task_id [B] -> [B, out_dim]."""
        if x.device.type != "cpu":
            return super().forward(x, task_id)  # accelerators: the plain math
        if self._distinct_rows and len(x) >= self.fast.distinct_rows_min_rows:
            found = distinct_inputs(x, task_id, self.fast.distinct_rows_max_fraction)
            if found is not None:  # each distinct (observation, task) row once, then gathered
                x_distinct, task_distinct, index = found  # [U, ...], [U], [B]
                return self._forward_rows(x_distinct, task_distinct).index_select(0, index)  # [B, out]
        return self._forward_rows(x, task_id)

    def _forward_rows(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """forward on the CPU, every row computed."""
        grouped_heads = self._grouped_heads and len(x) * self.num_tasks > self.fast.all_heads_max_rows_x_heads
        if grouped_heads and not is_grouped(task_id):
            # Rows sorted by task at the input, so each head reads a contiguous slice: the sort's
            # backward then runs on the [B, out] outputs, not on the [B, d] representations.
            order = torch.argsort(task_id, stable=True)
            return self._forward_sorted(x[order], task_id[order], grouped_heads)[torch.argsort(order)]
        return self._forward_sorted(x, task_id, grouped_heads)

    def _forward_sorted(self, x: torch.Tensor, task_id: torch.Tensor, grouped_heads: bool) -> torch.Tensor:
        """forward on the CPU, rows sorted by task where the heads are grouped."""
        x = self.expert_inputs(x, task_id)
        u = self.experts(x) if self._conv_paths is None else self._conv_paths(self.experts, x)  # [B, k, d]
        v = self._mix(u, task_id)  # [B, d]
        return forward_grouped(self.head, v, task_id) if grouped_heads else self.head(v, task_id)  # [B, out]

    def _mix(self, u: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """MooreNetwork.mix, compiled for large batches: [B, k, d] -> [B, d]."""
        if self._compiled_mix is None:
            return self.mix(u, task_id)
        u, w = self.in_gram_schmidt_order(u, self.task_weights(task_id))  # [B, k, d], [B, k]
        return self._compiled_mix(u, w, self.orthogonalise)

    def numpy_forward(self, rows: int) -> NumpyNetwork | None:
        """This network's no-grad forward in numpy for a batch of `rows` rows (env runners,
        evaluation), or None where the torch forward serves (modules/fast/numpy_network.py)."""
        if not self._numpy_inference or rows > self.fast.numpy_max_rows:
            return None
        return numpy_snapshot(self, self.fast)


def build_network(experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig,
                  fast: FastPaths | None = None) -> FastMooreNetwork:
    """The network of cfg over `experts`, with the fast paths cfg's switches allow (or `fast`)."""
    return FastMooreNetwork(experts, num_tasks, out_dim, cfg, FastPaths.from_config(cfg) if fast is None else fast)
