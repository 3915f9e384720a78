"""The network settings of `model_config`: the method, the experts, the heads, the fast paths.

The settings every method reads are checked by MODEL_CONFIG_RULES here; a method's own settings by
its Method's rules (modules/method.py), and the method name by the registry (modules/methods.py),
which turns a user's model_config into a NetworkConfig (`network_config`).
"""

from __future__ import annotations

from dataclasses import dataclass

from rllib_moore.rules import BOOL, NONE, STRING, Rule, choice, integer, list_of

HEAD_KINDS = ("multi", "single")
MLP_HIDDEN = (400, 400, 400)  # the paper's Meta-World expert (model_config.expert_hidden)


@dataclass(frozen=True)
class NetworkSpec:
    """What one network computes from what: input [B, *input_shape] and task_id [B] -> [B, out_dim]."""

    input_shape: tuple[int, ...]  # a task observation [C, H, W] or [in] (an SAC critic's: state and action, [in])
    num_tasks: int
    out_dim: int


@dataclass(frozen=True)
class NetworkConfig:
    """What the YAML's `config.model_config` sets for the actor and the critic alike."""

    method: str = "moore"  # the network design: a method of the registry (modules/methods.py, `rllib list`)
    num_experts: int = 2  # 1 for a one-expert method, whatever the YAML says; a method may default to another (its Method's `defaults`)
    heads: str = "multi"  # "multi": one output function per task; "single": one shared, the one-hot task id appended
    expert_hidden: tuple[int, ...] = MLP_HIDDEN  # the MLP experts' hidden layers (vector inputs; the last is d)
    head_hidden: int | tuple[int, ...] | None = 128  # hidden units of each output function (a list: several layers); None: linear head
    task_encoder_init: str = "default"  # "default" (PyTorch) or "xavier" (MetaWorld)
    head_init: str = "default"  # the output functions' weights: "default" (PyTorch) or "xavier" (MetaWorld's SAC)
    task_id_in_input: bool = False  # concatenate the one-hot task id to a vector input (the paper's MTSAC)
    first_expert: int = 0  # the expert Gram-Schmidt starts from (the paper's u1/u2/u3 ablation)
    transfer_from: str | None = None  # a checkpoint whose experts are loaded and frozen (modules/transfer.py)
    compiled_mixing: bool = True  # fuse Gram-Schmidt + mix + tanh with torch.compile for large CPU batches (modules/fast/mixing.py)
    numpy_inference: bool = True  # env runners' and evaluation's forward of conv experts in numpy (modules/fast/numpy_network.py)
    distinct_inputs: bool = True  # repeated views and 4x4 windows computed once on large CPU batches (modules/fast/distinct.py)
    # Soft-Modules (modules/soft_modules.py): the authors' MT10 network; their MT50's is 4 layers x 4 modules of 128
    num_layers: int = 2  # the base network's layers of modules
    num_modules: int = 2  # modules per layer
    module_hidden: int = 256  # each module's output width
    routing_hidden: tuple[int, ...] = (256, 256)  # the routing network's MLP on f(s) * h(c)
    embedding_hidden: tuple[int, ...] = (400, 400)  # f(s) of a vector state (the last is the embedding size; images: the CNN's)
    num_parameter_sets: int = 5  # PaCo's K shared parameter vectors (modules/paco.py; the JAX reference's MT10: 5)
    # CARE and FiLM (modules/care.py, film.py): the reference's MT10 network (docs/methods.md)
    task_embedding_dim: int = 50  # CARE's and FiLM's task context size e, also their state encoders' output size (the reference: 50)
    encoder_hidden: tuple[int, ...] = (50, 50)  # CARE's and FiLM's small MLPs' hidden layers: state encoders, context, attention, FiLM generator
    trunk_hidden: tuple[int, ...] = (400, 400, 400)  # CARE's and FiLM's shared trunk on [encoding, context] (ReLU after each layer) before the head; []: none
    task_embeddings_file: str | None = None  # CARE / FiLM: a .npy or .json [num_tasks, e_file] of fixed task embeddings (frozen)


# The rules of the settings every method reads (`method` itself: the registry's; each method's own: its Method's).
MODEL_CONFIG_RULES: dict[str, Rule] = {
    "num_experts": integer(1),
    "heads": choice(*HEAD_KINDS),
    "expert_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
    "head_hidden": integer(1) | NONE | Rule("a list of them (one per hidden layer)", list_of(integer(1), non_empty=False).test),
    "task_encoder_init": choice("default", "xavier"),
    "head_init": choice("default", "xavier"),
    "task_id_in_input": BOOL,
    "transfer_from": STRING | NONE,
    "compiled_mixing": BOOL,
    "numpy_inference": BOOL,
    "distinct_inputs": BOOL,
}
