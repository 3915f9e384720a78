"""The network settings of `model_config`: the method, the experts, the heads, the fast paths."""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields, replace

from rllib_moore.rules import BOOL, NONE, STRING, Rule, SettingError, check_settings, choice, integer, list_of

METHODS = ("moore", "moe", "single_expert")  # the built-in methods; every method: modules/methods.py's METHOD_BUILDERS
SINGLE_EXPERT_METHODS = ("single_expert",)  # one expert, no task encoder: the MTPPO / MTSAC baselines
ONE_EXPERT_METHODS = (*SINGLE_EXPERT_METHODS, "film")  # one expert (FiLM: modulated by the task): num_experts ignored
# Earlier names of the one-expert network (they named the algorithm too): still read, with a warning.
METHOD_ALIASES = {"mtppo": "single_expert", "mtsac": "single_expert"}
HEAD_KINDS = ("multi", "single")
MLP_HIDDEN = (400, 400, 400)  # the paper's Meta-World expert (model_config.expert_hidden)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class NetworkSpec:
    """What one network computes from what: input [B, *input_shape] and task_id [B] -> [B, out_dim]."""

    input_shape: tuple[int, ...]  # a task observation [C, H, W] or [in] (an SAC critic's: state and action, [in])
    num_tasks: int
    out_dim: int


@dataclass(frozen=True)
class NetworkConfig:
    """What the YAML's `config.model_config` sets for the actor and the critic alike."""

    method: str = "moore"
    num_experts: int = 2  # ignored (1) for the single-expert methods
    heads: str = "multi"
    expert_hidden: tuple[int, ...] = MLP_HIDDEN  # the MLP experts' hidden layers (vector inputs; the last is d)
    head_hidden: int | tuple[int, ...] | None = 128  # hidden units of each output function (a list: several layers); None: linear head
    task_encoder_init: str = "default"  # "default" (PyTorch) or "xavier" (MetaWorld)
    head_init: str = "default"  # the output functions' weights: "default" (PyTorch) or "xavier" (MetaWorld's SAC)
    task_id_in_input: bool = False  # concatenate the one-hot task id to a vector input (the paper's MTSAC)
    first_expert: int = 0  # the expert Gram-Schmidt starts from (the paper's u1/u2/u3 ablation)
    transfer_from: str | None = None  # a checkpoint whose experts are loaded and frozen (modules/transfer.py)
    compiled_mixing: bool = True  # fuse Gram-Schmidt + mix + tanh with torch.compile for large CPU batches (modules/mixing.py)
    numpy_inference: bool = True  # env runners' and evaluation's forward of conv experts in numpy (modules/numpy_network.py)
    distinct_inputs: bool = True  # repeated views and 4x4 windows computed once on large CPU batches (modules/distinct.py)
    # Soft-Modules (modules/soft_modules.py): the authors' MT10 network; their MT50's is 4 layers x 4 modules of 128
    num_layers: int = 2  # the base network's layers of modules
    num_modules: int = 2  # modules per layer
    module_hidden: int = 256  # each module's output width
    routing_hidden: tuple[int, ...] = (256, 256)  # the routing network's MLP on f(s) * h(c)
    embedding_hidden: tuple[int, ...] = (400, 400)  # f(s) of a vector state (the last is the embedding size; images: the CNN's)
    num_parameter_sets: int = 5  # PaCo's K shared parameter vectors (modules/paco.py; the JAX reference's MT10: 5)
    task_embedding_dim: int = 50  # CARE's and FiLM's task context size e (CARE's code: 50; modules/task_context.py)
    task_embeddings_file: str | None = None  # CARE / FiLM: a .npy or .json [num_tasks, e_file] of fixed task embeddings (frozen)

    @classmethod
    def from_model_config(cls, model_config: dict, methods: tuple[str, ...] = METHODS) -> "NetworkConfig":
        """The network settings of an RLModule's model_config, checked, its method one of `methods`
        (modules/methods.py's registered_methods() for plugins'); keys the algorithm itself adds
        (RLlib's `twin_q`, `vf_share_layers`) are left to it."""
        known = {f.name for f in fields(cls)}
        given = {k: v for k, v in dict(model_config or {}).items() if k in known}
        check_settings(given, {**MODEL_CONFIG_RULES, "method": method_rule(methods)}, "model_config")
        given.update({k: tuple(given[k]) for k in ("expert_hidden", "head_hidden", "routing_hidden", "embedding_hidden") if isinstance(given.get(k), list)})
        cfg = cls(**given)
        if cfg.method in METHOD_ALIASES:
            cfg = replace(cfg, method=canonical_method(cfg.method))
        if not 0 <= cfg.first_expert < cfg.k:
            raise SettingError(f"model_config.first_expert: {cfg.first_expert!r} is invalid; use an expert index 0..{cfg.k - 1}")
        return cfg

    @property
    def k(self) -> int:
        """The number of experts the network really has."""
        return 1 if self.method in ONE_EXPERT_METHODS else self.num_experts


def current_name(method: str) -> str:
    """The method's current name ('mtppo' and 'mtsac' -> 'single_expert'), silently: for reading
    old runs' configs (canonical_method warns where a user's config is checked)."""
    return METHOD_ALIASES.get(method, method)


def canonical_method(method: str) -> str:
    """The method's current name ('mtppo' and 'mtsac' -> 'single_expert', with a deprecation line)."""
    if method in METHOD_ALIASES:
        logger.warning("model_config.method '%s' is deprecated; use '%s' (the same network)", method, METHOD_ALIASES[method])
        return METHOD_ALIASES[method]
    return method


def method_rule(methods: tuple[str, ...]) -> Rule:
    """model_config.method: one of `methods`; the deprecated aliases are read, not offered."""
    return Rule(choice(*methods).expect, choice(*methods, *METHOD_ALIASES).test, methods)


MODEL_CONFIG_RULES: dict[str, Rule] = {
    "method": method_rule(METHODS),  # the built-in methods; modules/methods.py checks every registered one
    "num_experts": integer(1),
    "heads": choice(*HEAD_KINDS),
    "expert_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
    "head_hidden": integer(1) | NONE | Rule("a list of them (one per hidden layer)", list_of(integer(1), non_empty=False).test),
    "task_encoder_init": choice("default", "xavier"),
    "head_init": choice("default", "xavier"),
    "task_id_in_input": BOOL,
    "first_expert": integer(0),
    "transfer_from": STRING | NONE,
    "compiled_mixing": BOOL,
    "numpy_inference": BOOL,
    "distinct_inputs": BOOL,
    "num_layers": integer(2),
    "num_modules": integer(1),
    "module_hidden": integer(1),
    "routing_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
    "embedding_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
    "num_parameter_sets": integer(1),
    "task_embedding_dim": integer(1),
    "task_embeddings_file": STRING | NONE,
}
assert set(MODEL_CONFIG_RULES) == {f.name for f in fields(NetworkConfig)}, "every network setting has its rule"


def check_num_experts(cfg: NetworkConfig, representation_size: int) -> None:
    """MOORE needs k <= d: Gram-Schmidt makes at most d orthonormal vectors in R^d."""
    if cfg.method == "moore" and cfg.k > representation_size:
        raise SettingError(
            f"model_config.num_experts: {cfg.k} is larger than the representation size {representation_size}: "
            f"Gram-Schmidt cannot make more orthonormal vectors than dimensions; "
            f"use num_experts <= {representation_size}"
        )

