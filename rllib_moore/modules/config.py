"""The network settings of `model_config`: the method, the experts, the heads, the fast paths."""

from __future__ import annotations

from dataclasses import dataclass, fields

METHODS = ("moore", "moe", "mtppo", "mtsac")
SINGLE_EXPERT_METHODS = ("mtppo", "mtsac")  # one expert, no task encoder
HEAD_KINDS = ("multi", "single")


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
