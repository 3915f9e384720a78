"""MOORE, MOE and the single expert as methods: the networks of modules/network.py over the paper's
experts (modules/experts.py), with the CPU fast paths (modules/fast/network.py).

MOORE orthonormalises the k expert outputs with Gram-Schmidt before the task's weights w_c mix
them; MOE mixes them as they are; the single expert (the MTPPO / MTSAC baselines) has one expert
and no task encoder. The three share the experts as their transferable part.
"""

from __future__ import annotations

from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import build_experts
from rllib_moore.modules.fast.network import build_network
from rllib_moore.modules.method import Method
from rllib_moore.modules.network import MIXED, ONE_EXPERT, ORTHOGONAL
from rllib_moore.rules import integer


def build_moore(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """MOORE, MOE or the single expert with the CPU fast paths: the paper's experts of the input
    (the one-hot task id appended to a vector input for task_id_in_input)."""
    shape = spec.input_shape
    if cfg.task_id_in_input and len(shape) == 1:
        shape = (shape[0] + spec.num_tasks,)
    return build_network(build_experts(shape, cfg.num_experts, cfg.expert_hidden), spec.num_tasks, spec.out_dim, cfg)


MOORE = Method(
    name=ORTHOGONAL, build=build_moore, shared=("experts",), expert_outputs=True,
    summary="k experts, Gram-Schmidt-orthonormalised, mixed by the task's weights w_c (Hendawy et al. 2024)",
    rules={"first_expert": integer(0)},  # the expert Gram-Schmidt starts from (the u1/u2/u3 ablation)
)
MOE = Method(
    name=MIXED, build=build_moore, shared=("experts",), expert_outputs=True,
    summary="k experts mixed by the task's weights w_c, no orthogonalisation (MOORE's ablation)",
)
SINGLE_EXPERT = Method(
    name=ONE_EXPERT, build=build_moore, shared=("experts",), expert_outputs=True, one_expert=True,
    summary="one expert, no task encoder: the MTPPO / MTSAC baselines",
    aliases=("mtppo", "mtsac"),  # its names before it stopped naming the algorithm too
)
