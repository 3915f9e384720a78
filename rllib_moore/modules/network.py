"""The MOORE network: experts -> Gram-Schmidt -> task-weighted mix -> tanh -> output head.

MOE is the same network without Gram-Schmidt; MTPPO / MTSAC use one expert and no task
encoder. Actor and critic (PPO and SAC alike) are each one MooreNetwork.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from rllib_moore.modules.distinct import distinct_inputs
from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.heads import MultiHead, SingleHead, is_grouped
from rllib_moore.modules.mixing import mix_experts

METHODS = ("moore", "moe", "mtppo", "mtsac")
SINGLE_EXPERT_METHODS = ("mtppo", "mtsac")  # one expert, no task encoder
HEAD_KINDS = ("multi", "single")

# From this many CPU rows on, a network whose experts' inputs repeat (ConvExperts on MiniGrid's
# views) runs once per distinct (observation, task) row, if at most 3/4 of them are distinct
# (modules/distinct.py): a learner minibatch of MT3 holds ~1/3 distinct rows early in training.
DISTINCT_ROWS_MIN_ROWS = 64
DISTINCT_ROWS_MAX_FRACTION = 0.75


@dataclass(frozen=True)
class NetworkConfig:
    """What the YAML's `config.model_config` sets for the actor and the critic alike."""

    method: str = "moore"
    num_experts: int = 2  # ignored (1) for the single-expert methods
    heads: str = "multi"
    head_hidden: int | None = 128  # hidden units of each output function; None: linear head
    task_encoder_init: str = "default"  # "default" (PyTorch) or "xavier" (MetaWorld)
    task_id_in_input: bool = False  # concatenate the one-hot task id to a vector input (the paper's MTSAC)
    first_expert: int = 0  # the expert Gram-Schmidt starts from (the paper's u1/u2/u3 ablation)
    transfer_from: str | None = None  # a checkpoint whose experts are loaded and frozen (rllib_moore/transfer.py)
    compiled_mixing: bool = True  # fuse Gram-Schmidt + mix + tanh with torch.compile for large CPU batches (modules/mixing.py)
    numpy_inference: bool = True  # env runners' and evaluation's forward of conv experts in numpy (modules/numpy_network.py)
    distinct_inputs: bool = True  # repeated views and 4x4 windows computed once on large CPU batches (modules/distinct.py)

    @classmethod
    def from_model_config(cls, model_config: dict) -> "NetworkConfig":
        """Reads and checks the known keys of an RLModule's model_config."""
        from rllib_moore.envs.multitask import unknown_name_message

        known = {f.name for f in fields(cls)}
        cfg = cls(**{k: v for k, v in dict(model_config or {}).items() if k in known})
        if cfg.method not in METHODS:
            raise ValueError(unknown_name_message("method", cfg.method, list(METHODS)))
        if cfg.heads not in HEAD_KINDS:
            raise ValueError(unknown_name_message("heads", cfg.heads, list(HEAD_KINDS)))
        if not isinstance(cfg.num_experts, int) or isinstance(cfg.num_experts, bool) or cfg.num_experts < 1:
            raise ValueError(f"num_experts={cfg.num_experts!r} is invalid; set num_experts to an integer >= 1")
        if not isinstance(cfg.first_expert, int) or not 0 <= cfg.first_expert < cfg.k:
            raise ValueError(f"first_expert={cfg.first_expert!r} is invalid; use an expert index 0..{cfg.k - 1}")
        for flag in ("compiled_mixing", "numpy_inference", "distinct_inputs"):
            if not isinstance(getattr(cfg, flag), bool):
                raise ValueError(f"{flag}={getattr(cfg, flag)!r} is invalid; use true or false")
        if cfg.task_encoder_init not in ("default", "xavier"):
            raise ValueError(
                f"task_encoder_init={cfg.task_encoder_init!r} is invalid; use 'default' or 'xavier'"
            )
        return cfg

    @property
    def k(self) -> int:
        """The number of experts the network really has."""
        return 1 if self.method in SINGLE_EXPERT_METHODS else self.num_experts


def check_num_experts(cfg: NetworkConfig, representation_size: int) -> None:
    """MOORE needs k <= d: Gram-Schmidt makes at most d orthonormal vectors in R^d."""
    if cfg.method == "moore" and cfg.k > representation_size:
        raise ValueError(
            f"num_experts={cfg.k} is larger than the representation size {representation_size}: "
            f"Gram-Schmidt cannot make more orthonormal vectors than dimensions; "
            f"use num_experts <= {representation_size}"
        )


class MooreNetwork(nn.Module):
    """pi(s, c) = f_theta(tanh(GS(h_phi(s))^T w_c)); also the critic, with out_dim 1."""

    def __init__(self, experts: nn.Module, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        check_num_experts(cfg, experts.out_dim)
        self.cfg = cfg
        self.num_tasks = num_tasks
        self.experts = experts
        self.orthogonalise = cfg.method == "moore"
        self.task_encoder = None
        if cfg.method not in SINGLE_EXPERT_METHODS:
            self.task_encoder = nn.Linear(num_tasks, cfg.k, bias=False)  # one-hot -> w_c
            if cfg.task_encoder_init == "xavier":
                nn.init.xavier_uniform_(self.task_encoder.weight)
        head_cls = MultiHead if cfg.heads == "multi" else SingleHead
        self.head = head_cls(num_tasks, experts.out_dim, out_dim, cfg.head_hidden)

    def expert_outputs(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """U_s, the experts' outputs: [B, k, d] (task_id only for task_id_in_input)."""
        if self.cfg.task_id_in_input:
            x = torch.cat([x, nn.functional.one_hot(task_id, self.num_tasks).to(x.dtype)], dim=-1)
        return self.experts(x)

    def gram_schmidt_order(self) -> list[int]:
        """The order Gram-Schmidt takes the experts in: u_f first (first_expert), then the others."""
        f, k = self.cfg.first_expert, self.cfg.k
        return [f, *range(f), *range(f + 1, k)]

    def expert_representations(self, x: torch.Tensor, task_id: torch.Tensor | None = None) -> torch.Tensor:
        """U_s, orthonormalised for MOORE: [B, k, d], each expert at its own position."""
        u = self.expert_outputs(x, task_id)
        if not self.orthogonalise:
            return u
        if self.cfg.first_expert:
            order = self.gram_schmidt_order()
            return gram_schmidt(u[:, order])[:, torch.tensor(order).argsort()]
        return gram_schmidt(u)

    def task_weights(self, task_id: torch.Tensor) -> torch.Tensor:
        """w_c of each sample's task: [B, k] (= one_hot(task_id) @ W^T)."""
        return self.task_encoder.weight.t()[task_id]

    def representation(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """v_c = tanh(V_s^T w_c): [B, d]."""
        u = self.expert_outputs(x, task_id)  # [B, k, d]
        if self.task_encoder is None:
            return torch.tanh(u[:, 0])
        w = self.task_weights(task_id)  # [B, k]
        if self.orthogonalise and self.cfg.first_expert:  # GS in its order; the weights follow their experts
            order = self.gram_schmidt_order()
            u, w = u[:, order], w[:, order]
        return mix_experts(u, w, self.orthogonalise, allow_compiled=self.cfg.compiled_mixing)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """[B, ...], [B] -> [B, out_dim]."""
        repeats = self.cfg.distinct_inputs and getattr(self.experts, "inputs_repeat", False)
        if repeats and x.device.type == "cpu" and len(x) >= DISTINCT_ROWS_MIN_ROWS:
            found = distinct_inputs(x, task_id, DISTINCT_ROWS_MAX_FRACTION)
            if found is not None:  # each distinct (observation, task) row once: [U, out], gathered to [B, out]
                x_distinct, task_distinct, index = found
                return self._forward(x_distinct, task_distinct).index_select(0, index)
        return self._forward(x, task_id)

    def _forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """forward, every row computed."""
        if isinstance(self.head, MultiHead) and self.head.groups_by_task(x) and not is_grouped(task_id):
            # Rows sorted by task at the input, so each head reads a contiguous slice: the sort's
            # backward then runs on the [B, out] outputs, not on the [B, d] representations.
            order = torch.argsort(task_id, stable=True)
            out = self.head(self.representation(x[order], task_id[order]), task_id[order])
            return out[torch.argsort(order)]
        return self.head(self.representation(x, task_id), task_id)
