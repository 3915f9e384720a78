"""The CPU fast paths of the networks: the same values as MooreNetwork (modules/network.py), faster.

Every shortcut and every batch size it starts or stops at is one field of FastPaths; the network
that takes them, FastMooreNetwork, chooses them once when it is built (from the model_config
switches `distinct_inputs`, `compiled_mixing`, `numpy_inference`) and runs the plain
MooreNetwork.forward on accelerators. Its parameters are MooreNetwork's (same state_dict keys), so
checkpoints and transfer are blind to the seam. Each path has an exactness test against the plain
forward (tests/test_modules.py, tests/test_numpy_network.py); the measurements behind each number
are in benchmarks/results/ and docs/benchmarks.md.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.distinct import distinct_inputs
from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.heads import MultiHead, is_grouped
from rllib_moore.modules.mixing import CompiledMix
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.numpy_network import NumpyNetwork, numpy_snapshot


@dataclass(frozen=True)
class FastPaths:
    """Which CPU fast paths a network takes, and from which batch sizes (measured on this project's 2-core host)."""

    # Repeated (observation, task) rows computed once (modules/distinct.py), for experts whose inputs
    # repeat (MiniGrid's views): from this many rows, if at most this fraction is distinct. A learner
    # minibatch of MT3 holds ~1/3 distinct rows early in training (docs/benchmarks.md, session 8;
    # mt3_ab8_rows_*.json: MT3 iteration 6.5 -> 5.0 s).
    distinct_rows: bool = True
    distinct_rows_min_rows: int = 64
    distinct_rows_max_fraction: float = 0.75
    # ConvExperts once per distinct 4x4 window (ConvExperts.forward_on_distinct_windows): 768 rows
    # 50.2 -> 21.4 ms forward + backward, 192 rows 14.5 -> 12.1 ms, 128 rows no gain; more than a fifth
    # of the windows distinct (images that do not repeat): the dense convolution is faster
    # (benchmarks/distinct_windows.py, distinct_windows.json; mt3_ab8_windows_*.json).
    distinct_windows: bool = True
    distinct_windows_min_rows: int = 192
    distinct_windows_max_fraction: float = 0.2
    # PyTorch's own convolution kernels instead of oneDNN's for up to this many rows: oneDNN's fixed
    # ~0.2 ms a call dominates there (3 rows 0.61 -> 0.32 ms, k = 2); from 16 rows on PyTorch's kernel
    # is 2-3x slower (benchmarks/conv_backends.py, conv_backends.json).
    native_conv: bool = True
    native_conv_max_rows: int = 12
    # MultiHead.forward_grouped (rows sorted by task, each head on its own rows) for batches of more
    # than this many rows x heads; below, every head on every row (MultiHead.forward): MT3's sampling
    # forward, 3 x 3, 334 -> 257 us; at MT7's 7 x 7 grouping is faster (benchmarks/heads.py, heads.json).
    grouped_heads: bool = True
    all_heads_max_rows_x_heads: int = 16
    # Gram-Schmidt + mix + tanh fused by torch.compile (modules/mixing.py) from this many rows: 768
    # rows 16.2 -> 7.1 ms forward + backward (benchmarks/mixing.py, mixing.json; mt3_ab6_compiled_*.json).
    compiled_mixing: bool = True
    compiled_min_rows: int = 256
    # The env runners' and the evaluation's forward in numpy (modules/numpy_network.py), up to this many
    # rows: MT3 3 rows 936 -> 391 us, MT7 256 rows 27.0 -> 33.4 ms (slower: torch serves there)
    # (benchmarks/numpy_inference.py, numpy_inference.json; mt3_ab7_numpy_*.json).
    numpy_inference: bool = True
    numpy_max_rows: int = 128
    # Up to this many rows each row runs its own head as matrix-vector products (a few-row matmul packs
    # each weight first); from this many multiply-adds a 2-d matmul, and from this many elements a tanh,
    # runs on torch's kernels (torch's mm for the evaluation's 48-row heads 1.05 -> 0.73 ms; its float32
    # tanh ~1.5x numpy's) (docs/benchmarks.md, the numpy forward, session 7).
    numpy_few_rows: int = 8
    numpy_torch_matmul_min_macs: int = 1_000_000
    numpy_torch_tanh_min_size: int = 2048
    # Each new numpy snapshot is checked against the torch forward on this many probe rows (at least
    # one per task): max |numpy - torch| <= tolerance * (1 + max |torch|), else an error.
    numpy_probe_rows: int = 4
    numpy_probe_tolerance: float = 1e-4

    @classmethod
    def from_config(cls, cfg: NetworkConfig) -> "FastPaths":
        """The paths the model_config switches allow (the kernel choices are always on)."""
        return cls(distinct_rows=cfg.distinct_inputs, distinct_windows=cfg.distinct_inputs,
                   compiled_mixing=cfg.compiled_mixing, numpy_inference=cfg.numpy_inference)

    @classmethod
    def none(cls) -> "FastPaths":
        """No fast path at all: the plain forward everywhere."""
        return cls(**{f.name: False for f in fields(cls) if isinstance(f.default, bool)})


class ConvPaths:
    """ConvExperts' outputs on the CPU: PyTorch's own convolution for a few rows, the CNN once per
    distinct 4x4 window for many, the plain forward in between."""

    def __init__(self, fast: FastPaths):
        self.fast = fast

    def __call__(self, experts: ConvExperts, obs: torch.Tensor) -> torch.Tensor:
        """obs [B, C, H, W] -> [B, k, d], experts.forward's values."""
        fast, rows = self.fast, obs.shape[0]
        if fast.native_conv and rows <= fast.native_conv_max_rows:
            return experts.forward_native_conv(obs)
        if fast.distinct_windows and rows >= fast.distinct_windows_min_rows:
            out = experts.forward_on_distinct_windows(obs, fast.distinct_windows_max_fraction)
            if out is not None:
                return out
        return experts(obs)


class FastMooreNetwork(MooreNetwork):
    """MooreNetwork's values through the CPU fast paths of `fast`, chosen once here; on accelerators
    the plain MooreNetwork.forward. Same parameters as MooreNetwork."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig, fast: FastPaths):
        super().__init__(experts, num_tasks, out_dim, cfg)
        self.fast = fast
        self._distinct_rows = fast.distinct_rows and experts.inputs_repeat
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
        return self.head.forward_grouped(v, task_id) if grouped_heads else self.head(v, task_id)  # [B, out]

    def _mix(self, u: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """MooreNetwork.mix, compiled for large batches: [B, k, d] -> [B, d]."""
        if self._compiled_mix is None:
            return self.mix(u, task_id)
        u, w = self.in_gram_schmidt_order(u, self.task_weights(task_id))  # [B, k, d], [B, k]
        return self._compiled_mix(u, w, self.orthogonalise)

    def numpy_forward(self, rows: int) -> NumpyNetwork | None:
        """This network's no-grad forward in numpy for a batch of `rows` rows (env runners,
        evaluation), or None where the torch forward serves (modules/numpy_network.py)."""
        if not self._numpy_inference or rows > self.fast.numpy_max_rows:
            return None
        return numpy_snapshot(self, self.fast)


def build_network(experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig,
                  fast: FastPaths | None = None) -> FastMooreNetwork:
    """The network of cfg over `experts`, with the fast paths cfg's switches allow (or `fast`)."""
    return FastMooreNetwork(experts, num_tasks, out_dim, cfg, FastPaths.from_config(cfg) if fast is None else fast)
