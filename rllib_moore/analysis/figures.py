"""The report's figures: learning curves (the mean over seeds with its stratified bootstrap 95% CI), per-task curves and performance profiles."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from rliable import plot_utils

from rllib_moore.analysis.claims import (
    Curve, LAST_EVALUATIONS, TaskSetResults, TaskSetStatistics, seed_curve, steps_label,
)
from rllib_moore.analysis.results import Trial
from rllib_moore.analysis.statistics import Bootstrap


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
    """The mean line and, for two seeds or more, its bootstrap CI band."""
    ax.plot(curve.x, curve.mean, label=f"{label} (n={curve.num_seeds})", color=color)
    if curve.num_seeds > 1:
        ax.fill_between(curve.x, curve.low, curve.high, color=color, alpha=0.2, linewidth=0)


def method_colors(methods) -> dict[str, str]:
    """One colour a method, the same in every figure."""
    return {method: f"C{i % 10}" for i, method in enumerate(sorted(set(methods)))}


def plot_curves(panels: list[tuple[str, dict[str, list[Trial]], list[str]]], bootstrap: Bootstrap, path: Path) -> None:
    """One subplot per (title, {method: trials}, keys): a curve per method of the mean over the keys."""
    colors = method_colors(method for _, by_method, _ in panels for method in by_method)
    fig, axes = new_figure(len(panels))
    legend = {}  # label -> line: one legend under all panels, where long labels cover no curve
    for ax, (title, by_method, keys) in zip(axes, panels):
        for method, trials in by_method.items():
            curve = seed_curve(trials, keys, bootstrap)
            if curve is not None:
                draw_curve(ax, curve, method, colors[method])
        title += f": mean over {len(keys)} tasks" if len(keys) > 1 else ""
        ax.set(title=title, xlabel="env steps", ylabel=keys[0].rpartition("/")[2])
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: steps_label(int(x))))  # 400k, not 400000 (they overlap)
        ax.grid(alpha=0.3)
        for line, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, line)
    if legend:
        ncols = min(4, len(panels), len(legend))
        fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncols=ncols, fontsize="small")
        width, height = fig.get_size_inches()
        fig.set_size_inches(width, height + 0.25 * -(-len(legend) // ncols))  # room for its rows
    fig.savefig(path, dpi=100)


def plot_profiles(parts: list[TaskSetResults], stats: list[TaskSetStatistics], bootstrap: Bootstrap, path: Path) -> None:
    """Per task set, the performance profiles of the last column's seed-task scores (rliable's plot)."""
    colors = method_colors(method for part in parts for method in part.methods)
    fig, axes = new_figure(len(parts), width=6.0, height=4.2)
    for ax, part, stat in zip(axes, parts, stats):
        ax.set_title(part.env)
        if not stat.profile_scores:  # runs still going: none has reached the last mark
            ax.text(0.5, 0.5, f"no run has reached {steps_label(part.marks[-1])} env steps yet", ha="center",
                    va="center", transform=ax.transAxes)
            continue
        taus, profiles, cis = bootstrap.performance_profiles(stat.profile_scores)
        names = {m: f"{m} (n={len(s)})" for m, s in stat.profile_scores.items()}
        plot_utils.plot_performance_profiles(
            {names[m]: p for m, p in profiles.items()}, taus, performance_profile_cis={names[m]: c for m, c in cis.items()},
            ax=ax, colors={names[m]: colors[m] for m in names},
            xlabel=f"{part.metric.rpartition('/')[2]} τ (last {LAST_EVALUATIONS} mean)",
            ylabel="fraction of seed-task scores > τ", labelsize="medium", ticklabelsize="small")
        ax.legend(fontsize="small")
    fig.savefig(path, dpi=100)
