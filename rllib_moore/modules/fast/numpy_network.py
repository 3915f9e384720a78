"""A MooreNetwork's forward pass in numpy, for the env runners' and the evaluation's few rows.

Sampling runs the actor on one row per task every step (3 rows for MT3). There a torch forward
is ~100 small ops at a fixed ~5-8 us of dispatch each (~0.95 ms for MT3's actor); the same
arithmetic in numpy costs ~1-2 us an op (benchmarks/numpy_inference.py). This is that forward, for
the networks it supports (ConvExperts, every method and head kind), computed from a snapshot of
the network's weights that is taken again whenever a parameter changes (weight syncs copy into
the parameters in place, which bumps their version counters). Its outputs equal the torch
forward's to float32 rounding (tests/test_numpy_network.py), and every snapshot checks that on a
probe batch when it is taken, so the two cannot drift apart silently. No autograd: the learner
keeps torch. Its batch sizes: FastPaths (modules/fast/settings.py).

Layout: activations are channels-last, [k, B, H, W, C] per expert, and each 2x2 convolution is
one matmul of its patches ([k, B*H'*W', 4C] @ [k, 4C, C']). The last layer's output flattens in
(y, x, c) order instead of torch's (c, y, x); Gram-Schmidt and the mix are blind to the order of
the d features, and the head's first weight is permuted to match.
"""

from __future__ import annotations

import weakref
import numpy as np
import torch

from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.fast.settings import FastPaths
from rllib_moore.modules.heads import MultiHead, SingleHead

GS_EPS = 1e-8  # as rllib_moore.modules.gram_schmidt: norms are sqrt(max(||v||^2, eps^2))
PROBE_CODES = 11  # probe observations: integer codes 0..10 (MiniGrid's object, colour and state codes)


class NumpyNetwork:
    """The no-grad forward of a MooreNetwork with ConvExperts: [B, 3, H, W], [B] -> [B, out]."""

    def __init__(self, net: torch.nn.Module, fast: FastPaths):
        """A snapshot of net's weights; `fast` (a FastPaths) gives the batch sizes of its kernel choices."""
        k = net.experts.num_experts
        self.source_parameters = list(net.parameters())
        self.versions = [p._version for p in self.source_parameters]  # in-place writes (weight syncs) bump these
        self.few_rows = fast.numpy_few_rows
        self.torch_matmul_min_macs = fast.numpy_torch_matmul_min_macs
        self.torch_tanh_min_size = fast.numpy_torch_tanh_min_size
        self.k = k
        self.order = net.gs_order
        self.orthogonalise = net.orthogonalise
        self.conv_weights, self.conv_biases = [], []
        for i, conv in enumerate(c for c in net.experts.net if isinstance(c, torch.nn.Conv2d)):
            w = _numpy(conv.weight)  # [k * C', C, 2, 2] (layer 0: C' = 16 channels of each expert)
            if i == 0:  # one conv over the shared image: [4C, 16k], patch features in (dy, dx, c) order
                self.conv_weights.append(w.transpose(2, 3, 1, 0).reshape(-1, w.shape[0]))
                self.conv_biases.append(_numpy(conv.bias))
            else:  # grouped: [k, 4C, C'] per expert
                w = w.reshape(k, -1, *w.shape[1:])  # [k, C', C, 2, 2]
                self.conv_weights.append(np.ascontiguousarray(w.transpose(0, 3, 4, 2, 1).reshape(k, -1, w.shape[1])))
                self.conv_biases.append(_numpy(conv.bias).reshape(k, 1, -1))
        self.task_weights = None if net.task_encoder is None else _numpy(net.task_encoder.weight).T.copy()  # [T, k]
        channels = self.conv_weights[-1].shape[-1]
        positions = net.experts.out_dim // channels
        # Our feature (p, c) is torch's feature c * positions + p.
        self.torch_feature = (np.arange(channels)[None, :] * positions + np.arange(positions)[:, None]).reshape(-1)
        self.multi_head = isinstance(net.head, MultiHead)
        if self.multi_head:
            self.head_weights = [_numpy(w) for w in net.head.weights]  # [T, in, out] per layer
            self.head_biases = [_numpy(b)[:, 0] for b in net.head.biases]  # [T, out]
            self.head_weights[0] = np.ascontiguousarray(self.head_weights[0][:, self.torch_feature])
            self.task_heads = [([w[t] for w in self.head_weights], [b[t] for b in self.head_biases])
                               for t in range(len(self.head_weights[0]))]  # per task: its layers' views
        else:
            linears = [m for m in net.head.head.modules() if isinstance(m, torch.nn.Linear)]
            self.head_weights = [_numpy(l.weight).T.copy() for l in linears]  # [in, out] per layer
            self.head_biases = [_numpy(l.bias) for l in linears]
            d = net.experts.out_dim
            self.head_weights[0] = np.concatenate([self.head_weights[0][:d][self.torch_feature], self.head_weights[0][d:]])
            self.num_tasks = net.head.num_tasks

    @staticmethod
    def supports(net: torch.nn.Module) -> bool:
        """Whether this class computes net's forward: ConvExperts, no extra inputs (on the CPU)."""
        return (isinstance(net.experts, ConvExperts) and isinstance(net.head, (MultiHead, SingleHead))
                and not net.cfg.task_id_in_input)

    def is_current(self) -> bool:
        """Whether no parameter was written (or moved off the CPU) since the snapshot was taken."""
        return self.source_parameters[0].is_cpu and all(
            p._version == v for p, v in zip(self.source_parameters, self.versions))

    def check(self, net: torch.nn.Module, rows: int, tolerance: float) -> float:
        """The max |numpy - torch| over a probe batch (`rows` random observations, every task id at
        least once); raises where it exceeds tolerance * (1 + max |torch|)."""
        rows = max(rows, net.num_tasks)
        generator = torch.Generator().manual_seed(0)
        x = torch.randint(0, PROBE_CODES, (rows, *net.experts.obs_shape), generator=generator).float()
        task_id = torch.arange(rows) % net.num_tasks
        with torch.no_grad():
            expected = net(x, task_id).numpy()
        actual = self(x.numpy(), task_id.numpy())
        same = (actual == expected) | (np.isnan(actual) & np.isnan(expected))  # NaN weights: NaN in both
        difference = float(np.where(same, 0.0, np.abs(actual - expected)).max())
        bound = tolerance * (1.0 + float(np.abs(np.where(same, 0.0, expected)).max()))
        if not difference <= bound:
            raise RuntimeError(
                f"the numpy actor's outputs differ from the torch forward's by {difference:.3g} on a probe "
                f"batch (tolerance {bound:.3g}); set model_config.numpy_inference: false to run the torch forward"
            )
        return difference

    def __call__(self, x: np.ndarray, task_id: np.ndarray) -> np.ndarray:
        """x [B, C, H, W] float32, task_id [B] int -> the network's output [B, out]."""
        u = self.expert_outputs(x)  # [k, B, d]
        if self.task_weights is None:
            v = self.tanh(u[0])  # u is this call's own array
        else:
            w = self.task_weights[task_id].T  # [k, B]
            if self.order is not None:
                u, w = u[self.order], w[self.order]
            if self.orthogonalise:
                u = gram_schmidt(u)
            mix = w[0][:, None] * u[0]  # [B, d]
            for w_i, u_i in zip(w[1:], u[1:]):
                mix += w_i[:, None] * u_i
            v = self.tanh(mix)
        return self.heads(v, task_id)

    def expert_outputs(self, x: np.ndarray) -> np.ndarray:
        """[B, C, H, W] -> [k, B, d], features in (y, x, c) order."""
        b = x.shape[0]
        h = _patches(x.transpose(0, 2, 3, 1))  # [B, H', W', 4C]
        h = self.matmul(h.reshape(-1, h.shape[-1]), self.conv_weights[0])  # [B H' W', 16k]
        h += self.conv_biases[0]
        np.maximum(h, 0, out=h)
        size = x.shape[2] - 1
        h = h.reshape(b, size, size, self.k, -1).transpose(3, 0, 1, 2, 4)  # [k, B, H', W', 16]
        for i in (1, 2):
            p = _patches(h)  # [k, B, H'', W'', 4C]
            size -= 1
            h = self.matmul(p.reshape(self.k, -1, p.shape[-1]), self.conv_weights[i])  # [k, B H'' W'', C']
            h += self.conv_biases[i]
            if i == 1:
                np.maximum(h, 0, out=h)
                h = h.reshape(self.k, b, size, size, -1)
        return h.reshape(self.k, b, -1)

    def heads(self, v: np.ndarray, task_id: np.ndarray) -> np.ndarray:
        """v [B, d] -> [B, out]: each row through its task's head (multi) or the shared one."""
        if not self.multi_head:
            one_hot = np.eye(self.num_tasks, dtype=v.dtype)[task_id]
            return self.mlp(np.concatenate([v, one_hot], axis=1), self.head_weights, self.head_biases)
        out = np.empty((v.shape[0], self.head_weights[-1].shape[-1]), dtype=v.dtype)
        if v.shape[0] <= self.few_rows:  # matrix-vector products: a few-row matmul would pack each weight first
            for row, t in enumerate(task_id):
                out[row] = self.mlp(v[row], *self.task_heads[t])
            return out
        for t in np.unique(task_id):
            rows = np.flatnonzero(task_id == t)
            out[rows] = self.mlp(v[rows], *self.task_heads[t])
        return out

    def mlp(self, x: np.ndarray, weights: list[np.ndarray], biases: list[np.ndarray]) -> np.ndarray:
        """x @ W + b per layer, tanh between the layers (as the heads' nn.Sequential)."""
        for i, (w, b) in enumerate(zip(weights, biases)):
            x = self.matmul(self.tanh(x) if i else x, w)
            x += b
        return x

    def tanh(self, x: np.ndarray) -> np.ndarray:
        """tanh in place; large arrays by torch, whose float32 tanh is ~1.5x faster here than numpy's."""
        if x.size >= self.torch_tanh_min_size:
            torch.from_numpy(x).tanh_()
            return x
        return np.tanh(x, out=x)

    def matmul(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a @ b; large 2-d ones (the heads of the evaluation's batches) through torch (zero-copy),
        whose BLAS is ~1.4x faster there. Small ones and the experts' stacked [k, n, m] matmuls are
        faster in numpy (its lower fixed cost; torch's bmm was slower on these shapes)."""
        if a.ndim == 2 and b.ndim == 2 and a.shape[0] * a.shape[1] * b.shape[1] >= self.torch_matmul_min_macs:
            return torch.from_numpy(a).mm(torch.from_numpy(b)).numpy()
        return a @ b


def gram_schmidt(u: np.ndarray) -> list[np.ndarray]:
    """rllib_moore.modules.gram_schmidt in numpy, on [k, B, d] (expert-major): the k orthonormalised [B, d]."""
    basis = []
    for u_i in u:
        v = u_i
        for v_j in basis:
            v = v - np.vecdot(v_j, u_i)[:, None] * v_j
        v = v / np.sqrt(np.maximum(np.vecdot(v, v), GS_EPS * GS_EPS))[:, None]
        basis.append(v)
    return basis  # k arrays [B, d]


def _patches(h: np.ndarray) -> np.ndarray:
    """The 2x2 patches of [..., H, W, C] as [..., H-1, W-1, 4C], features in (dy, dx, c) order."""
    return np.concatenate(
        [h[..., :-1, :-1, :], h[..., :-1, 1:, :], h[..., 1:, :-1, :], h[..., 1:, 1:, :]], axis=-1
    )


def _numpy(p: torch.Tensor) -> np.ndarray:
    return p.detach().numpy().copy()


_snapshots: "weakref.WeakKeyDictionary[torch.nn.Module, NumpyNetwork]" = weakref.WeakKeyDictionary()


def numpy_snapshot(net: torch.nn.Module, fast: FastPaths) -> NumpyNetwork | None:
    """A NumpyNetwork of net's current weights, checked against net's torch forward on a probe
    batch when it is taken (again after any parameter was written), or None off the CPU.

    Staleness is read off the version counters of the parameters the snapshot was taken from:
    RLlib's weight syncs and load_state_dict write into them in place.
    """
    snapshot = _snapshots.get(net)
    if snapshot is None or not snapshot.is_current():
        if not next(net.parameters()).is_cpu:
            return None
        snapshot = NumpyNetwork(net, fast)
        snapshot.check(net, fast.numpy_probe_rows, fast.numpy_probe_tolerance)
        _snapshots[net] = snapshot
    return snapshot
