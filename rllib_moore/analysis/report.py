"""A sweep's report: learning curves with 95% confidence intervals, per-task curves, a table of the
metric at env-step marks and, from a checkpoint, the task-weight PCA and the experts' mean |cosine|."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from rllib_moore.analysis.results import (
    EVAL_X_KEY,
    X_KEY,
    Trial,
    choose_metrics,
    group_trials,
    load_trials,
    method_label,
    per_task_keys,
)
from rllib_moore.errors import UsageError

NUM_DEFAULT_MARKS = 5
OBSERVATION_STEPS_PER_TASK = 32
LAST_EVALUATIONS = 10  # the table's last column: the mean of each seed's last 10 evaluations


@dataclass
class Curve:
    """The mean over seeds on a common env-step grid and the 95% CI half-width (0 for one seed)."""

    x: np.ndarray
    mean: np.ndarray
    half_width: np.ndarray
    num_seeds: int


@dataclass
class TaskSetResults:
    """One task set's part of the report: its metric, its methods' trials, the table's marks."""

    env: str
    metric: str
    methods: dict[str, list[Trial]]  # method -> its seeds
    marks: list[int]
    per_task: dict[str, str]  # task -> the metric's per-task key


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


@dataclass
class Report:
    """The Markdown summary and the files written."""

    summary: str
    files: list[Path]


# ---------------------------------------------------------------------------------------
# Curves and the table.


def common_grid(series: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(x, ys [seeds, len(x)]): the seeds' own x if they agree, else interpolated on the union of
    their x values within the range all seeds cover."""
    first = series[0][0]
    if all(np.array_equal(x, first) for x, _ in series):
        return first, np.stack([y for _, y in series])
    low, high = max(x[0] for x, _ in series), min(x[-1] for x, _ in series)
    grid = np.unique(np.concatenate([x for x, _ in series]))
    grid = grid[(grid >= low) & (grid <= high)]
    return grid, np.stack([np.interp(grid, x, y) for x, y in series])


def mean_ci(ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and the half-width t_{0.975,n-1} * std / sqrt(n) of its 95% CI."""
    n = len(ys)
    if n < 2:
        return ys.mean(0), np.zeros(ys.shape[1:])
    return ys.mean(0), stats.t.ppf(0.975, n - 1) * ys.std(0, ddof=1) / np.sqrt(n)


def seed_curve(trials: list[Trial], key: str) -> Curve | None:
    """The curve of `key` over the trials (seeds) that report it; None if none does."""
    series = [s for s in (trial.series(key) for trial in trials) if len(s[0])]
    if not series:
        return None
    x, ys = common_grid(series)
    mean, half_width = mean_ci(ys)
    return Curve(x, mean, half_width, len(series))


def value_at(trial: Trial, key: str, mark: float) -> float:
    """The last value of `key` at or before env step `mark` (NaN if none, or if the run has not
    reached `mark`: a run still going or cut short does not stand in with an earlier value)."""
    x, y = trial.series(key)
    i = np.searchsorted(x, mark, side="right") - 1
    return float(y[i]) if i >= 0 and x[-1] >= mark else float("nan")


def default_marks(trials: list[Trial], metric: str) -> list[int]:
    """Evenly spaced env steps up to the end of the shortest run."""
    end = min(trial.series(metric)[0][-1] for trial in trials)
    return sorted({round(end * i / NUM_DEFAULT_MARKS) for i in range(1, NUM_DEFAULT_MARKS + 1)})


def parse_marks(text: str) -> list[int]:
    """'100000,300000' -> [100000, 300000], or a UsageError."""
    try:
        marks = [int(float(part)) for part in text.split(",")]
    except ValueError:
        marks = []
    if not marks or min(marks) < 0:
        raise UsageError(f"--marks {text!r} is not a comma-separated list of env steps; use e.g. --marks 100000,300000,600000")
    return sorted(set(marks))


def steps_label(steps: int) -> str:
    """600000 -> '600k', 20000000 -> '20M', 384 -> '384'."""
    if steps >= 1_000_000:
        return f"{steps / 1e6:g}M"
    return f"{steps / 1e3:g}k" if steps >= 1000 else str(steps)


def table_cell(values: list[float], num_seeds: int) -> str:
    """'mean ± std' over the seeds with a value (sample std; the mean alone for one seed)."""
    values = [v for v in values if not np.isnan(v)]
    if not values:
        return "—"
    cell = f"{np.mean(values):.3f}" + (f" ± {np.std(values, ddof=1):.3f}" if len(values) > 1 else "")
    return cell + (f" (n={len(values)})" if len(values) < num_seeds else "")


def last_evaluations_mean(trial: Trial, key: str, until: float, n: int = LAST_EVALUATIONS) -> float:
    """The mean of the last n values of `key` (NaN if none, or if the run has not reached env step `until`)."""
    x, y = trial.series(key)
    return float(y[-n:].mean()) if len(x) and x[-1] >= until else float("nan")


def marks_table(results: TaskSetResults) -> list[str]:
    """The Markdown table of one task set: a row per method, a column per mark, and the mean
    of each seed's last evaluations."""
    lines = ["| method | seeds | " + " | ".join(steps_label(m) for m in results.marks)
             + f" | last {LAST_EVALUATIONS} evaluations |",
             "|---|---|" + "---|" * (len(results.marks) + 1)]
    for method, trials in results.methods.items():
        cells = [table_cell([value_at(t, results.metric, m) for t in trials], len(trials)) for m in results.marks]
        cells.append(table_cell([last_evaluations_mean(t, results.metric, results.marks[-1]) for t in trials], len(trials)))
        lines.append(f"| {method} | {len(trials)} | " + " | ".join(cells) + " |")
    return lines


def per_task_table(results: TaskSetResults) -> list[str]:
    """Per task at the last mark: a row per method, a column per task (empty without per-task keys)."""
    if not results.per_task:
        return []
    mark = results.marks[-1]
    lines = [f"Per task at {steps_label(mark)} env steps:", "",
             "| method | " + " | ".join(results.per_task) + " |", "|---|" + "---|" * len(results.per_task)]
    for method, trials in results.methods.items():
        cells = [table_cell([value_at(t, key, mark) for t in trials], len(trials)) for key in results.per_task.values()]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines + [""]


# ---------------------------------------------------------------------------------------
# Figures.


def new_figure(num_plots: int, width: float = 5.0, height: float = 3.6) -> tuple[Figure, list]:
    """An Agg figure with num_plots subplots, up to 4 a row."""
    cols = min(4, num_plots)
    rows = -(-num_plots // cols)
    fig = Figure(figsize=(width * cols, height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[num_plots:]:
        ax.set_visible(False)
    return fig, list(axes[:num_plots])


def draw_curve(ax, curve: Curve, label: str, color: str) -> None:
    """The mean line and, for two seeds or more, its 95% CI band."""
    ax.plot(curve.x, curve.mean, label=f"{label} (n={curve.num_seeds})", color=color)
    if curve.num_seeds > 1:
        ax.fill_between(curve.x, curve.mean - curve.half_width, curve.mean + curve.half_width,
                        color=color, alpha=0.2, linewidth=0)


def plot_curves(panels: list[tuple[str, dict[str, list[Trial]], str]], path: Path) -> None:
    """One subplot per (title, {method: trials}, key): a curve per method, one colour a method."""
    methods = sorted({method for _, by_method, _ in panels for method in by_method})
    colors = {method: f"C{i % 10}" for i, method in enumerate(methods)}
    fig, axes = new_figure(len(panels))
    for ax, (title, by_method, key) in zip(axes, panels):
        for method, trials in by_method.items():
            curve = seed_curve(trials, key)
            if curve is not None:
                draw_curve(ax, curve, method, colors[method])
        ax.set(title=title, xlabel="env steps", ylabel=key.rpartition("/")[2])
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.savefig(path, dpi=100)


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


# ---------------------------------------------------------------------------------------
# The checkpoint: task-weight PCA and the experts' cosine.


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

    with torch.no_grad():
        u = torch.nn.functional.normalize(actor.expert_representations(obs, task_ids).double(), dim=-1)
    k = u.shape[1]
    if k < 2:
        return None
    i, j = torch.triu_indices(k, k, offset=1)
    return float((u @ u.transpose(1, 2))[:, i, j].abs().mean())


def analyse_checkpoint(path: str) -> CheckpointAnalysis:
    """The task-weight PCA and the experts' mean |cosine| of a checkpoint's actor."""
    from rllib_moore.checkpoints import load_policy

    policy = load_policy(Path(path).expanduser().absolute())  # RLlib reads a relative path as a bad URI
    actor, task_set, config = policy.module.actor, policy.task_set, policy.config
    obs, task_ids = collect_observations(task_set)
    pca = task_weight_pca(actor)
    label = method_label({"model_config": config.model_config, "pcgrad": getattr(config, "pcgrad", False),
                          "cosine_loss_coeff": getattr(config, "cosine_loss_coeff", 0)})
    return CheckpointAnalysis(
        path=str(path), env=str(config.env), method=label, tasks=task_set.task_names,
        num_experts=actor.cfg.k, num_observations=len(obs), mean_abs_cosine=mean_abs_cosine(actor, obs, task_ids),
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


# ---------------------------------------------------------------------------------------
# The report.


def task_set_results(trials: list[Trial], metric: str | None, marks: str | None) -> list[TaskSetResults]:
    """The report's part of every task set, of the trials that report the task set's metric."""
    metrics = choose_metrics(trials, metric)
    given_marks = parse_marks(marks) if marks is not None else None
    parts = []
    for env, methods in group_trials([t for t in trials if metrics[t.env] in t.keys]).items():
        env_trials = [t for seeds in methods.values() for t in seeds]
        parts.append(TaskSetResults(
            env=env, metric=metrics[env], methods=methods,
            marks=given_marks or default_marks(env_trials, metrics[env]),
            per_task=per_task_keys(env_trials, metrics[env]),
        ))
    return parts


def summary_text(results_dir: str, parts: list[TaskSetResults], left_out: list[Trial],
                 analysis: CheckpointAnalysis | None) -> str:
    """summary.md: per task set the metric and the table, the seeds per method, the checkpoint."""
    lines = [f"# Report: {results_dir}", "",
             (f"x axis: `{X_KEY}`; an evaluation sits at `{EVAL_X_KEY}`, the env steps of the weights it evaluated, where its run logs them. Curves: mean over seeds and its 95% confidence interval "
              "(mean ± t_{0.975,n-1}·std/√n). Tables: mean ± std over seeds (sample std) of each seed's "
              "last evaluation at or before the env-step mark; the last column, the mean of each seed's last "
              f"{LAST_EVALUATIONS} evaluations. Runs that have not reached a mark (still running, or "
              "stopped early) are left out of its cells, which then say n=."), "",
             "![learning curves](learning_curves.png)", ""]
    if any(part.per_task for part in parts):
        lines += ["![per-task curves](per_task_curves.png)", ""]
    for part in parts:
        lines += [f"## {part.env}", "", f"Metric: `{part.metric}`.", "", *marks_table(part), "", *per_task_table(part)]
    lines += ["## Seeds", ""]
    lines += [f"- {part.env} {method}: {len(trials)} seed(s): {', '.join(t.path.name for t in trials)}"
              for part in parts for method, trials in part.methods.items()]
    if left_out:
        lines.append(f"- left out, no results of their task set's metric: {', '.join(t.path.name for t in left_out)}")
    if analysis is not None:
        lines += ["", *checkpoint_lines(analysis)]
    return "\n".join(lines) + "\n"


def write_figures(parts: list[TaskSetResults], analysis: CheckpointAnalysis | None, out_dir: Path) -> list[Path]:
    """learning_curves.png, per_task_curves.png (if any per-task results), task_weights_pca.png."""
    written = [out_dir / "learning_curves.png"]
    plot_curves([(part.env, part.methods, part.metric) for part in parts], written[0])
    panels = [(task if len(parts) == 1 else f"{part.env}: {task}", part.methods, key)
              for part in parts for task, key in part.per_task.items()]
    if panels:
        written.append(out_dir / "per_task_curves.png")
        plot_curves(panels, written[-1])
    if analysis is not None and analysis.pca is not None:
        written.append(out_dir / "task_weights_pca.png")
        plot_pca(analysis, written[-1])
    return written


def make_report(results_dir: str, out: str | None = None, metric: str | None = None,
                marks: str | None = None, checkpoint: str | None = None) -> Report:
    """Reads and checks everything first, then writes the figures and summary.md under `out`."""
    trials = load_trials(results_dir)
    parts = task_set_results(trials, metric, marks)
    reported = {t.path for part in parts for seeds in part.methods.values() for t in seeds}
    analysis = analyse_checkpoint(checkpoint) if checkpoint else None

    out_dir = Path(out).expanduser() if out else Path(results_dir).expanduser() / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summary_text(results_dir, parts, [t for t in trials if t.path not in reported], analysis)
    files = write_figures(parts, analysis, out_dir)
    (out_dir / "summary.md").write_text(summary)
    return Report(summary, [*files, out_dir / "summary.md"])
