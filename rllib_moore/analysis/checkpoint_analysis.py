"""A checkpoint's analysis for the report: the task-weight PCA of its actor and the mean |cosine| between its experts' representations."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rllib_moore.analysis.figures import new_figure
from rllib_moore.analysis.results import method_label, precision_ran, read_provenance, trial_dir_of_checkpoint


OBSERVATION_STEPS_PER_TASK = 32


@dataclass
class CheckpointAnalysis:
    """What the report shows of one checkpoint's actor."""

    path: str
    env: str
    method: str
    tasks: list[str]
    num_experts: int
    num_observations: int
    mean_abs_cosine: float | None  # None for one expert
    pca: np.ndarray | None  # [n_tasks, 2]; None without a task encoder
    explained: np.ndarray | None  # [2]: the share of the variance of each component


def plot_pca(analysis: CheckpointAnalysis, path: Path) -> None:
    """The task weights w_c in their first two principal components, one labelled point a task."""
    fig, (ax,) = new_figure(1, width=6.0, height=5.0)
    ax.scatter(analysis.pca[:, 0], analysis.pca[:, 1])
    for name, (x, y) in zip(analysis.tasks, analysis.pca):
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize="small")
    ax.set(title=f"task weights w_c: {analysis.method}, {analysis.env}",
           xlabel=f"PC1 ({analysis.explained[0]:.0%})", ylabel=f"PC2 ({analysis.explained[1]:.0%})")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=100)


def task_weight_pca(actor) -> tuple[np.ndarray, np.ndarray] | None:
    """(coordinates [n_tasks, 2], explained variance ratios [2]) of the task encoder's columns w_c."""
    if actor.task_encoder is None:
        return None
    w = actor.task_encoder.weight.detach().cpu().double().numpy().T  # row c: w_c
    u, s, _ = np.linalg.svd(w - w.mean(0), full_matrices=False)
    r = min(2, len(s))
    coords, explained = np.zeros((len(w), 2)), np.zeros(2)
    coords[:, :r] = u[:, :r] * s[:r]
    variance = s**2
    if variance.sum() > 0:
        explained[:r] = variance[:r] / variance.sum()
    return coords, explained


def collect_observations(task_set, steps_per_task: int = OBSERVATION_STEPS_PER_TASK, seed: int = 0):
    """(obs [B, ...], task ids [B]) visited by random actions in every task of the task set."""
    import torch

    from rllib_moore.envs.multitask import OBS, TASK_ID

    observations, task_ids = [], []
    for i in range(task_set.num_tasks):
        env = task_set.make(i)
        env.action_space.seed(seed + i)
        obs, _ = env.reset(seed=seed + i)
        for _ in range(steps_per_task):
            observations.append(np.asarray(obs[OBS], dtype=np.float32))
            task_ids.append(obs[TASK_ID])
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                obs, _ = env.reset()
        env.close()
    return torch.as_tensor(np.stack(observations)), torch.as_tensor(task_ids)


def mean_abs_cosine(actor, obs, task_ids) -> float | None:
    """Mean |cos| over observations and expert pairs i < j of the actor's k expert representations."""
    import torch

    from rllib_moore.modules.cosine import expert_cosine_similarity

    with torch.no_grad():
        u = actor.expert_representations(obs, task_ids).double()  # [B, k, d]
    return float(expert_cosine_similarity(u).mean()) if u.shape[1] >= 2 else None


def analyse_checkpoint(path: str) -> CheckpointAnalysis:
    """The task-weight PCA and the experts' mean |cosine| of a checkpoint's actor."""
    from rllib_moore.checkpoints import load_policy

    checkpoint = Path(path).expanduser().absolute()  # RLlib reads a relative path as a bad URI
    policy = load_policy(checkpoint)
    actor, task_set, config = policy.module.actor, policy.task_set, policy.config
    obs, task_ids = collect_observations(task_set)
    pca = task_weight_pca(actor)
    trial_dir = trial_dir_of_checkpoint(checkpoint)
    label = method_label({"model_config": config.model_config, "pcgrad": getattr(config, "pcgrad", False),
                          "cosine_loss_coeff": getattr(config, "cosine_loss_coeff", 0),
                          "learner_precision": getattr(config, "learner_precision", None)},
                         precision_ran(read_provenance(trial_dir)) if trial_dir else None)  # a Tune trial's checkpoint_N
    return CheckpointAnalysis(
        path=str(path), env=str(config.env), method=label, tasks=task_set.task_names,
        num_experts=actor.experts.num_experts, num_observations=len(obs), mean_abs_cosine=mean_abs_cosine(actor, obs, task_ids),
        pca=pca[0] if pca else None, explained=pca[1] if pca else None,
    )


def checkpoint_lines(analysis: CheckpointAnalysis) -> list[str]:
    """The summary's checkpoint section."""
    lines = ["## Checkpoint", "", (f"`{analysis.path}`: {analysis.method} on {analysis.env}, "
                                   f"k = {analysis.num_experts} expert(s), actor network."), ""]
    if analysis.mean_abs_cosine is None:
        lines.append("Expert cosine: one expert, no pairs.")
    else:
        lines.append(f"Mean |cosine| between the {analysis.num_experts} expert representations over "
                     f"{analysis.num_observations} observations (random actions, every task): "
                     f"{analysis.mean_abs_cosine:.3e} (MOORE ~0; MOE > 0)")
    lines.append("")
    if analysis.pca is None:
        lines.append("Task weights: no task encoder (one expert).")
        return lines
    lines += [(f"Task weights w_c (task encoder columns), PCA: PC1 {analysis.explained[0]:.1%}, "
               f"PC2 {analysis.explained[1]:.1%} of the variance."), "", "![task weights](task_weights_pca.png)", "",
              "| task | PC1 | PC2 |", "|---|---|---|"]
    lines += [f"| {name} | {x:.4f} | {y:.4f} |" for name, (x, y) in zip(analysis.tasks, analysis.pca)]
    return lines
