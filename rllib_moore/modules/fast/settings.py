"""FastPaths: which CPU fast paths a network takes (modules/fast/network.py, modules/fast/numpy_network.py),
and from which batch sizes, each with the measurement behind it."""

from __future__ import annotations

from dataclasses import dataclass, fields

from rllib_moore.modules.config import NetworkConfig


@dataclass(frozen=True)
class FastPaths:
    """Which CPU fast paths a network takes, and from which batch sizes (measured on this project's 2-core host)."""

    # Repeated (observation, task) rows computed once (modules/fast/distinct.py), for experts whose inputs
    # repeat (MiniGrid's views): from this many rows, if at most this fraction is distinct. A learner
    # minibatch of MT3 holds ~1/3 distinct rows early in training (docs/benchmarks.md, session 8;
    # mt3_ab8_rows_*.json: MT3 iteration 6.5 -> 5.0 s).
    distinct_rows: bool = True
    distinct_rows_min_rows: int = 64
    distinct_rows_max_fraction: float = 0.75
    # ConvExperts once per distinct 4x4 window (fast/conv.py's forward_on_distinct_windows): 768 rows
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
    # fast/heads.py's forward_grouped (rows sorted by task, each head on its own rows) for batches of more
    # than this many rows x heads; below, every head on every row (MultiHead.forward): MT3's sampling
    # forward, 3 x 3, 334 -> 257 us; at MT7's 7 x 7 grouping is faster (benchmarks/heads.py, heads.json).
    grouped_heads: bool = True
    all_heads_max_rows_x_heads: int = 16
    # Gram-Schmidt + mix + tanh fused by torch.compile (modules/fast/mixing.py) from this many rows: 768
    # rows 16.2 -> 7.1 ms forward + backward (benchmarks/mixing.py, mixing.json; mt3_ab6_compiled_*.json).
    compiled_mixing: bool = True
    compiled_min_rows: int = 256
    # The env runners' and the evaluation's forward in numpy (modules/fast/numpy_network.py), up to this many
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
