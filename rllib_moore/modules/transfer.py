"""The module side of the transfer setting: a base run's shared part, loaded from its saved RLModule, frozen.

What each method shares across tasks (copied from the saved module into the actor and the critic,
requires_grad=False, so the optimisers leave it out) and what is task-specific (the new module's
own, freshly initialised for its tasks) is each Method's `shared` (modules/method.py):
- moore, moe, single_expert: the experts; new task encoder and heads (the paper's Transfer-MOORE / -MOE);
- care: the k encoders; new task context, context and attention MLPs, trunk and heads;
- film: the encoder (the modulated layers); new task context, FiLM generator, trunk and heads;
- soft_modules: the base network (the state embedding f(s) and the module layers); new routing
  network (its task embedding h(c) included) and heads;
- paco: the parameter sets Phi; new composition weights w_c (PaCo's own way to add tasks).
A method without a shared part (`shared=()`, e.g. one added with register_method) is refused with a one-line error.
Finding the base run's checkpoint is rllib_moore/transfer.py's job.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from ray.rllib.core.rl_module.rl_module import RLModule

from rllib_moore.envs.multitask import OBS
from rllib_moore.modules.methods import METHODS, network_config
from rllib_moore.trial_files import damaged_checkpoint_message

MODULE_PATH = ("learner_group", "learner", "rl_module", "default_policy")  # the RLModule in an algorithm checkpoint
CTOR_FILE = "class_and_ctor_args.pkl"  # what RLlib writes beside every saved component
TRANSFER_NETWORKS = ("actor", "critic")


def shared_parameters(network: torch.nn.Module, method: str) -> dict[str, torch.nn.Parameter]:
    """The network's parameters of the method's shared part, by name."""
    prefixes = METHODS[method].shared
    return {name: p for name, p in network.named_parameters()
            if any(name == q or name.startswith(q + ".") for q in prefixes)}


def method_of(module: torch.nn.Module) -> str:
    """The model_config.method a module was built with."""
    return network_config(module.model_config).method


def load_frozen_experts(module: torch.nn.Module, checkpoint: str) -> None:
    """Copies a saved module's shared part (its Method's `shared`) of the actor and the critic into `module` and freezes it."""
    method = method_of(module)
    check_method_transfers(method)
    source = load_saved_module(checkpoint)
    check_transferable(source, module, checkpoint)
    for name in TRANSFER_NETWORKS:
        saved = shared_parameters(getattr(source, name), method)
        with torch.no_grad():
            for key, p in shared_parameters(getattr(module, name), method).items():
                p.copy_(saved[key])
                p.requires_grad_(False)


def check_method_transfers(method: str) -> None:
    """ValueError (one line) for a method whose shared part is not known."""
    if not METHODS[method].shared:
        transferable = [m.name for m in METHODS.values() if m.shared]
        raise ValueError(f"transfer_from: method '{method}' has no known shared part to transfer; "
                         f"use one of {', '.join(transferable)} or drop transfer_from")


def saved_module_dir(checkpoint: str | Path) -> Path:
    """The RLModule directory of an algorithm checkpoint, or `checkpoint` itself where it is one."""
    path = Path(checkpoint).expanduser().resolve()  # RLlib needs an absolute path
    if not path.is_dir():
        raise ValueError(
            f"transfer_from: checkpoint '{checkpoint}' does not exist; pass a checkpoint_NNNNNN directory "
            f"written by `rllib train file --checkpoint-at-end`")
    for candidate in (path.joinpath(*MODULE_PATH), path):
        if (candidate / CTOR_FILE).is_file() and _saved_class(candidate) is not None:
            return candidate
    raise ValueError(
        f"transfer_from: '{checkpoint}' is not a checkpoint with an RLModule (no {'/'.join(MODULE_PATH)}); "
        f"pass a checkpoint_NNNNNN directory of a trial, or its {'/'.join(MODULE_PATH)} directory")


def load_saved_module(checkpoint: str | Path) -> RLModule:
    """The RLModule saved in an algorithm checkpoint (or in an RLModule directory), with its weights;
    ValueError (one line, the damaged file and the checkpoint to use) where a file does not read back."""
    module_dir = saved_module_dir(checkpoint)
    try:
        return RLModule.from_checkpoint(str(module_dir))
    except Exception:
        message = damaged_checkpoint_message(module_dir)
        if message is None:
            raise
        raise ValueError(f"transfer_from: {message}") from None


def _saved_class(module_dir: Path) -> type | None:
    """The RLModule class saved in module_dir, or None where it saved something else."""
    try:
        with open(module_dir / CTOR_FILE, "rb") as f:
            cls = pickle.load(f).get("class")
    except Exception as error:  # noqa: BLE001 - a damaged file, named in one line
        raise ValueError(f"transfer_from: {damaged_checkpoint_message(module_dir) or error}") from None
    return cls if isinstance(cls, type) and issubclass(cls, RLModule) else None


def check_transferable(source: torch.nn.Module, target: torch.nn.Module, checkpoint: str) -> None:
    """ValueError (one line, with the fix) if the source's shared part cannot serve the target."""
    if not all(hasattr(source, n) for n in TRANSFER_NETWORKS) or not hasattr(source, "model_config"):
        raise ValueError(
            f"transfer_from: {checkpoint} holds a {type(source).__name__} without an actor and a critic; "
            f"pass a checkpoint of a full trained MTPPO module")
    src_method, dst_method = method_of(source), method_of(target)
    if src_method != dst_method:
        raise ValueError(
            f"transfer_from: {checkpoint} was trained with method {src_method}, this run uses "
            f"{dst_method}; set method: {src_method} or pass a {dst_method} checkpoint")
    src_obs, dst_obs = source.observation_space[OBS].shape, target.observation_space[OBS].shape
    if src_obs != dst_obs:
        raise ValueError(
            f"transfer_from: {checkpoint} was trained on observations of shape {src_obs}, this run's are "
            f"{dst_obs}; transfer between task sets with the same observation space")
    src_cfg, dst_cfg = network_config(source.model_config), network_config(target.model_config)
    if getattr(source.actor, "gs_order", None) != getattr(target.actor, "gs_order", None):  # MOORE's Gram-Schmidt order
        raise ValueError(
            f"transfer_from: {checkpoint} was trained with first_expert {src_cfg.first_expert}, this run uses "
            f"{dst_cfg.first_expert}; set first_expert: {src_cfg.first_expert} (Gram-Schmidt's order is part of the experts' features)")
    part = " and ".join(METHODS[dst_method].shared)
    for name in TRANSFER_NETWORKS:
        src = shared_parameters(getattr(source, name), src_method)
        for key, value in shared_parameters(getattr(target, name), dst_method).items():
            if key not in src or src[key].shape != value.shape:
                got = tuple(src[key].shape) if key in src else "nothing"
                raise ValueError(
                    f"transfer_from: {checkpoint}'s {name} {part} do not fit ({key}: {got} vs "
                    f"{tuple(value.shape)}); use the base run's network settings (method {src_method}, "
                    f"num_experts {src_cfg.num_experts}, the same widths)")
