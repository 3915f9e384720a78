"""The module side of the transfer setting: a base run's experts, loaded from its saved RLModule, frozen.

The actor's and the critic's experts are copied from the saved module and get requires_grad=False
(the optimisers leave them out); the task encoder and the heads stay the new module's own, freshly
initialised for its tasks. Finding the base run's checkpoint is rllib_moore/transfer.py's job.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from ray.rllib.core.rl_module.rl_module import RLModule

from rllib_moore.envs.multitask import OBS

MODULE_PATH = ("learner_group", "learner", "rl_module", "default_policy")  # the RLModule in an algorithm checkpoint
CTOR_FILE = "class_and_ctor_args.pkl"  # what RLlib writes beside every saved component
EXPERT_NETWORKS = ("actor", "critic")


def load_frozen_experts(module: torch.nn.Module, checkpoint: str) -> None:
    """Copies a saved module's actor and critic experts into `module` and freezes them."""
    source = load_saved_module(checkpoint)
    check_transferable(source, module, checkpoint)
    for name in EXPERT_NETWORKS:
        experts = getattr(module, name).experts
        experts.load_state_dict(getattr(source, name).experts.state_dict())
        experts.requires_grad_(False)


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
    """The RLModule saved in an algorithm checkpoint (or in an RLModule directory), with its weights."""
    return RLModule.from_checkpoint(str(saved_module_dir(checkpoint)))


def _saved_class(module_dir: Path) -> type | None:
    """The RLModule class saved in module_dir, or None where it saved something else."""
    with open(module_dir / CTOR_FILE, "rb") as f:
        cls = pickle.load(f).get("class")
    return cls if isinstance(cls, type) and issubclass(cls, RLModule) else None


def check_transferable(source: torch.nn.Module, target: torch.nn.Module, checkpoint: str) -> None:
    """ValueError (one line, with the fix) if the source's experts cannot serve the target."""
    if not all(hasattr(getattr(source, n, None), "experts") for n in EXPERT_NETWORKS):
        raise ValueError(
            f"transfer_from: {checkpoint} holds a {type(source).__name__} without actor and critic experts; "
            f"pass a checkpoint of a full trained MTPPO module")
    src_cfg, dst_cfg = source.actor.cfg, target.actor.cfg
    if src_cfg.method != dst_cfg.method:
        raise ValueError(
            f"transfer_from: {checkpoint} was trained with method {src_cfg.method}, this run uses "
            f"{dst_cfg.method}; set method: {src_cfg.method} or pass a {dst_cfg.method} checkpoint")
    src_obs, dst_obs = source.observation_space[OBS].shape, target.observation_space[OBS].shape
    if src_obs != dst_obs:
        raise ValueError(
            f"transfer_from: {checkpoint} was trained on observations of shape {src_obs}, this run's are "
            f"{dst_obs}; transfer between task sets with the same observation space")
    for name in EXPERT_NETWORKS:
        src, dst = getattr(source, name).experts.state_dict(), getattr(target, name).experts.state_dict()
        for key, value in dst.items():
            if key not in src or src[key].shape != value.shape:
                got = tuple(src[key].shape) if key in src else "nothing"
                raise ValueError(
                    f"transfer_from: {checkpoint}'s {name} experts do not fit ({key}: {got} vs "
                    f"{tuple(value.shape)}); use the same num_experts ({src_cfg.k}) as the base run")
