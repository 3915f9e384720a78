"""What a method of `model_config.method` is: its network builder and every fact the package asks of it.

Each method file exports its Method (modules/moore.py: MOORE, MOE, SINGLE_EXPERT; care.py: CARE;
film.py: FILM; soft_modules.py: SOFT_MODULES; paco.py: PACO); modules/methods.py, the registry,
lists them, and every other place (the spec's checks, transfer, `rllib list`, the SAC learner, the
reports) reads the descriptor rather than the method's name. docs/methods.md adds one as a worked
example.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.rules import Rule

MethodBuilder = Callable[[NetworkSpec, NetworkConfig], nn.Module]  # -> forward(x [B, *input_shape], task_id [B]) -> [B, out_dim]


def num_experts_size(cfg: NetworkConfig) -> str:
    """A method's size as `rllib list --params` shows it: its number of experts k."""
    return str(cfg.num_experts)


@dataclass(frozen=True)
class Method:
    """One method: how to build its network (an actor or a critic) and what the rest of the package may ask of it."""

    name: str  # the value of model_config.method
    build: MethodBuilder
    summary: str  # one line: what the network computes (`rllib list`, docs/methods.md)
    shared: tuple[str, ...] = ()  # parameter-name prefixes of the part transfer loads and freezes; (): not transferable
    one_expert: bool = False  # one expert whatever num_experts says (the network's config gets num_experts 1)
    expert_outputs: bool = False  # MooreNetwork's expert_representations / task_weights: the cosine regulariser and the checkpoint analysis
    task_loss_maskout: bool = False  # MTSAC's learner masks out diverged tasks' losses and resets their weights (PaCo)
    size: Callable[[NetworkConfig], str] = num_experts_size  # what sets the network's size, e.g. 'K=5' or '2x2'
    rules: dict[str, Rule] = field(default_factory=dict)  # its own model_config settings (NetworkConfig fields) and their rules
    defaults: dict[str, object] = field(default_factory=dict)  # NetworkConfig settings it defaults to otherwise (e.g. CARE's number of encoders)
    aliases: tuple[str, ...] = ()  # earlier names, still read with a deprecation line
