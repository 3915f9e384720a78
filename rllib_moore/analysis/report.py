"""A sweep's report, summary.md and its figures: the tables of rliable's IQM and mean at env-step marks,
the probability of improvement of MOORE over every other method, each claim's status in several
windows and with Holm's correction, each seed's scores, each trial's starts and the code that ran
(claims.py computes them, figures.py draws, checkpoint_analysis.py reads a checkpoint)."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from rllib_moore.analysis.checkpoint_analysis import (
    CheckpointAnalysis, analyse_checkpoint, checkpoint_lines, plot_pca,
)
from rllib_moore.analysis.claims import (
    LAST_EVALUATIONS, ROBUSTNESS_WINDOWS, TaskSetResults, TaskSetStatistics, steps_label,
    task_set_results, task_set_statistics, window_title,
)
from rllib_moore.analysis.figures import plot_curves, plot_profiles
from rllib_moore.analysis.results import EVAL_X_KEY, FINAL_EVALUATION_FILE, X_KEY, Trial, load_trials
from rllib_moore.analysis.statistics import CONFIDENCE, RLIABLE_VERSION, Bootstrap, Interval
from rllib_moore.errors import UsageError
from rllib_moore.provenance import PROVENANCE_FILE


@dataclass
class Report:
    """The Markdown summary and the files written."""

    summary: str
    files: list[Path]


def interval_cell(interval: Interval | None, num_seeds: int | None = None) -> str:
    """'0.712 [0.650, 0.780]', with '(n=3)' where it rests on fewer seeds than num_seeds; '—' for none."""
    if interval is None:
        return "—"
    cell = f"{interval.point:.3f} [{interval.low:.3f}, {interval.high:.3f}]"
    return cell + (f" (n={interval.num_seeds})" if num_seeds is not None and interval.num_seeds < num_seeds else "")


def aggregate_table(part: TaskSetResults, stats: TaskSetStatistics, aggregate: str) -> list[str]:
    """A row per method: its seeds and the aggregate ('IQM' or 'mean') with its CI in every column."""
    titles = [column.title for column in part.columns]
    lines = ["| method | seeds | " + " | ".join(titles) + " |", "|---|---|" + "---|" * len(titles)]
    for method, trials in part.methods.items():
        cells = [interval_cell(stats.aggregates[t].get(method, {}).get(aggregate), len(trials)) for t in titles]
        lines.append(f"| {method} | {len(trials)} | " + " | ".join(cells) + " |")
    return lines


def improvement_table(part: TaskSetResults, stats: TaskSetStatistics) -> list[str]:
    """A row per compared pair: P(X > Y) with its CI in every column, and the seeds of X and Y."""
    titles = [column.title for column in part.columns]
    pairs = list(dict.fromkeys(pair for title in titles for pair in stats.improvement[title]))
    if not pairs:
        return []
    lines = ["| P(X > Y) | seeds X, Y | " + " | ".join(titles) + " |", "|---|---|" + "---|" * len(titles)]
    for x, y in pairs:
        seeds = (len(part.methods[x]), len(part.methods[y]))
        cells = []
        for title in titles:
            interval = stats.improvement[title].get((x, y))
            cells.append("—" if interval is None else interval_cell(interval) + (
                f" (n={interval.num_seeds[0]}, {interval.num_seeds[1]})" if interval.num_seeds != seeds else ""))
        lines.append(f"| {x} > {y} | {seeds[0]}, {seeds[1]} | " + " | ".join(cells) + " |")
    return lines


def robustness_table(stats: TaskSetStatistics) -> list[str]:
    """A row per compared pair: P(X > Y) [95% CI] and its status in every robustness window, with
    Holm's correction, and the weakest of them."""
    titles = [window_title(n) for n in ROBUSTNESS_WINDOWS]
    pairs = list(stats.holm)
    if not pairs:
        return []
    lines = ["| P(X > Y) | " + " | ".join(titles) + f" | {window_title(LAST_EVALUATIONS)}, Holm | status |",
             "|---|" + "---|" * (len(titles) + 2)]
    for pair in pairs:
        cells = [f"{interval_cell(stats.improvement[t][pair])}: {stats.status(t, pair)}" if pair in stats.improvement[t]
                 else "—" for t in titles]
        holm = stats.holm[pair]
        cells.append(f"{interval_cell(holm.interval)} at {holm.confidence:.1%} (m = {holm.num_pairs}): {stats.holm_status(pair)}")
        lines.append(f"| {pair[0]} > {pair[1]} | " + " | ".join(cells) + f" | {stats.robust_status(pair) or '—'} |")
    return lines


def per_task_table(part: TaskSetResults, stats: TaskSetStatistics) -> list[str]:
    """Per task at the last mark: a row per method, a column per task (empty without per-task keys)."""
    if not part.per_task:
        return []
    lines = [f"Per task at {steps_label(part.marks[-1])} env steps, mean over seeds [95% CI]:", "",
             "| method | seeds | " + " | ".join(part.per_task) + " |", "|---|---|" + "---|" * len(part.per_task)]
    for method, trials in part.methods.items():
        cells = [interval_cell(stats.per_task[method].get(task), len(trials)) for task in part.per_task]
        lines.append(f"| {method} | {len(trials)} | " + " | ".join(cells) + " |")
    return lines + [""]


def seed_table(part: TaskSetResults, stats: TaskSetStatistics) -> list[str]:
    """Each seed's row of the last column's score matrices (the ones its statistics and profiles
    use): a row per method and seed, a column per task, and their mean."""
    if not stats.seed_scores:
        return []
    names = {key: task for task, key in part.per_task.items()}
    tasks = [names.get(key, key.rpartition("/")[2]) for key in part.score_keys]
    lines = [(f"Each seed, window `{part.columns[-1].title}`: the rows of the score matrices its statistics use "
              "(runs short of the last mark left out):"), "",
             "| method | seed | " + " | ".join(tasks) + " | mean over tasks |", "|---|---|" + "---|" * (len(tasks) + 1)]
    for method, (trials, scores) in stats.seed_scores.items():
        for trial, row in sorted(zip(trials, scores), key=lambda pair: seed_order(pair[0])):
            cells = " | ".join(f"{value:.3f}" for value in row)
            lines.append(f"| {method} | {trial.config.get('seed')} | {cells} | {row.mean():.3f} |")
    return lines + [""]


def seed_order(trial: Trial) -> tuple[bool, int]:
    """Sort key of trials by seed, trials without one last."""
    seed = trial.config.get("seed")
    return seed is None, seed or 0


def start_lines(parts: list[TaskSetResults]) -> list[str]:
    """## Starts: a row per trial, its starts as provenance.json records them and where result.json
    shows them."""
    lines = ["## Starts", "",
             (f"Each trial's starts: the records of its `{PROVENANCE_FILE}` (one per start: the time and the "
              "commit) and the iterations of its `result.json` rows with `iterations_since_restore` = 1 (a start "
              "that continued from a checkpoint after iteration k begins at k + 1; a start whose rows a later "
              "start replaced, one that began again from iteration 1, leaves no row of its own):"), "",
             "| task set | method | seed | starts | recorded at (commit) | result.json: first iterations |",
             "|---|---|---|---|---|---|"]
    for part in parts:
        for method, trials in part.methods.items():
            for trial in sorted(trials, key=seed_order):
                records = ", ".join(f"{r.get('recorded_at', '?')} ({(r.get('git') or {}).get('commit', 'no git')[:7]})"
                                    for r in trial.provenance) or f"no {PROVENANCE_FILE}"
                first = ", ".join(map(str, trial.start_iterations)) or "—"
                lines.append(f"| {part.env} | {method} | {trial.config.get('seed')} | "
                             f"{len(trial.provenance) or '?'} | {records} | {first} |")
    return lines


def task_set_lines(part: TaskSetResults, stats: TaskSetStatistics) -> list[str]:
    """The summary's section of one task set: its metric, its tables."""
    tasks = (f"the {len(part.score_keys)} tasks' `{part.score_keys[0].rpartition('/')[2]}`" if len(part.score_keys) > 1
             else "the metric itself (one column: no per-task results)")
    trials = [trial for seeds in part.methods.values() for trial in seeds]
    finals = sum(trial.final_evaluation for trial in trials)
    lines = [f"## {part.env}", "", f"Metric: `{part.metric}`; score matrix [seeds, tasks]: {tasks}.", "",
             f"Final evaluations: {finals} of the {len(trials)} trials have `{FINAL_EVALUATION_FILE}`.", "",
             "Interquartile mean (IQM) over seeds x tasks [95% CI]:", "", *aggregate_table(part, stats, "IQM"), "",
             "Mean over tasks of the mean over seeds [95% CI]:", "", *aggregate_table(part, stats, "mean"), ""]
    improvement = improvement_table(part, stats)
    if improvement:
        lines += ["Probability of improvement P(X > Y) [95% CI] (0.5: no difference; a CI above 0.5: X better):", "",
                  *improvement, ""]
    robustness = robustness_table(stats)
    if robustness:
        lines += [("Robustness of each comparison: P(X > Y) [95% CI] and its status (supported: the CI lies above "
                   "0.5; consistent: it contains 0.5 and X's IQM and mean are both above Y's; not supported "
                   "otherwise) in each window of each seed's last evaluations, and at the last "
                   f"{LAST_EVALUATIONS} with Holm's step-down over the m pairs of X (the CI at the level that "
                   "decided the pair); status: the weakest of them, so supported only where every one is:"), "",
                  *robustness, ""]
    return lines + per_task_table(part, stats) + seed_table(part, stats)


def code_version(record: dict) -> str:
    """One start of a trial in words: '8c0afa3; torch 2.13.0+cpu, ray 2.61.0, ...; Python 3.11.7; AMD EPYC
    (AVX512), 2 cores' (the machine, and its ISA, only in records that have them)."""
    git = record.get("git")
    code = "no git checkout"
    if git:
        code = git["commit"][:7] + (" with uncommitted changes" if git.get("dirty") else "")
    packages = ", ".join(f"{name} {v}" for name, v in (record.get("packages") or {}).items() if v)
    words = f"{code}; {packages}; Python {record.get('python', '?')}"
    machine = record.get("machine")
    if not machine:
        return words
    isa = f" ({machine['isa']})" if machine.get("isa") else ""
    return f"{words}; {machine['cpu']}{isa}, {machine['cores']} cores"


def code_versions(parts: list[TaskSetResults]) -> dict[str, dict[str, list]]:
    """{code version (code_version): {'<task set> <method>': the seeds of its trials that ran with it}}
    over the reported trials' provenance.json (a resumed trial has a record per start)."""
    runs: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for part in parts:
        for method, trials in part.methods.items():
            for trial in trials:
                for version in dict.fromkeys(map(code_version, trial.provenance)) or ["no provenance.json"]:
                    runs[version][f"{part.env} {method}"].append(trial.config.get("seed"))
    return {version: dict(methods) for version, methods in runs.items()}


def code_version_lines(parts: list[TaskSetResults]) -> list[str]:
    """## Code and packages: each code version and package set, and the seeds that ran with it."""
    lines = ["## Code and packages", "",
             "From each trial's provenance.json (one record per start of a trial: a resumed trial can list several):", ""]
    for version, methods in code_versions(parts).items():
        seeds = "; ".join(f"{method} seed(s) {', '.join(map(str, s))}" for method, s in methods.items())
        lines.append(f"- {version}: {seeds}")
    return lines


def statistics_json(parts: list[TaskSetResults], stats: list[TaskSetStatistics], bootstrap: Bootstrap) -> dict:
    """aggregates.json: every number of the tables, with the bootstrap's settings."""
    def interval(i: Interval) -> dict:
        return {"point": i.point, "ci": [i.low, i.high], "num_seeds": i.num_seeds}

    return {
        "rliable": RLIABLE_VERSION, "bootstrap_reps": bootstrap.reps, "bootstrap_seed": bootstrap.seed,
        "confidence": CONFIDENCE,
        "task_sets": {part.env: {
            "metric": part.metric, "score_keys": part.score_keys, "marks": part.marks,
            "seeds": {m: [t.path.name for t in trials] for m, trials in part.methods.items()},
            "aggregates": {title: {m: {a: interval(i) for a, i in by.items()} for m, by in methods.items()}
                           for title, methods in stat.aggregates.items()},
            "probability_of_improvement": {title: {f"{x} > {y}": interval(i) for (x, y), i in pairs.items()}
                                           for title, pairs in stat.improvement.items()},
            "per_task_mean_at_last_mark": {m: {task: interval(i) for task, i in tasks.items()}
                                           for m, tasks in stat.per_task.items()},
            "robustness": {f"{x} > {y}": {
                "windows": {window_title(n): stat.status(window_title(n), (x, y)) for n in ROBUSTNESS_WINDOWS
                            if (x, y) in stat.improvement[window_title(n)]},
                "holm": {**interval(test.interval), "confidence": test.confidence, "num_pairs": test.num_pairs,
                         "holds": test.holds, "status": stat.holm_status((x, y))},
                "status": stat.robust_status((x, y)),
            } for (x, y), test in stat.holm.items()},
        } for part, stat in zip(parts, stats)},
        "code_and_packages": code_versions(parts),
    }


def summary_text(title: str, parts: list[TaskSetResults], stats: list[TaskSetStatistics],
                 bootstrap: Bootstrap, left_out: list[Trial], analysis: CheckpointAnalysis | None) -> str:
    """summary.md under the heading `title`: how the numbers are made, per task set the metric and
    the tables, the seeds per method, each trial's starts, the checkpoint, the code and packages."""
    lines = [f"# {title}", "",
             (f"x axis: `{X_KEY}`; an evaluation sits at `{EVAL_X_KEY}`, the env steps of the weights it evaluated, "
              "where its run logs them. A method is one label: `model_config.method`/`heads`, `+transfer(<base "
              "experiment>)` for a trial that loaded its experts from a base run, `+pcgrad`, `+cos`, `+bf16`, and "
              "`key=value` for any other setting that differs between the task set's trials; its seeds are its trials."),
             "",
             (f"Statistics: rliable {RLIABLE_VERSION} (Agarwal et al. 2021) on [seeds, tasks] score matrices: in a "
              "column, each seed's last evaluation at or before the env-step mark of every task (the last column: "
              f"the window `{window_title(LAST_EVALUATIONS)}`); runs that have not reached a mark are "
              "left out of its cells, which then say n=. IQM: `metrics.aggregate_iqm` (the mean of the middle 50% "
              "of all seed-task scores); mean: `metrics.aggregate_mean`. Brackets: 95% percentile CIs of "
              "`library.get_interval_estimates`' stratified bootstrap (seeds resampled within each task, "
              f"{bootstrap.reps} replications, NumPy's RNG seeded with {bootstrap.seed} for each). P(X > Y): "
              "`metrics.probability_of_improvement` (per task the probability that a seed of X scores above one "
              "of Y, averaged over tasks), its CI from the same bootstrap of both methods' seeds. Curves: the mean "
              "with its bootstrap CI at every evaluation. With a handful of seeds the CIs are wide and their ends "
              "rest on few distinct values: read them as such."), "",
             ("Windows, of each seed's evaluations in the env-step order of the weights they evaluated: `final`: "
              f"its final weights' evaluation (`{FINAL_EVALUATION_FILE}`, which a run writes where its last "
              "in-training evaluation ran on earlier weights; a run without one: its last in-training evaluation); "
              "`last n`: the mean of its last n evaluations, the final one and the n - 1 in-training ones before it "
              f"(all of them where it has fewer). Robustness: each compared pair in the windows "
              f"{', '.join(f'`{window_title(n)}`' for n in ROBUSTNESS_WINDOWS)} and with Holm's step-down "
              f"over the m pairs of its X at `{window_title(LAST_EVALUATIONS)}`: step i = 1..m takes the CIs of "
              "P(X > Y) at 1 - 0.05/(m - i + 1) and holds while at least i of them lie above 0.5; the pairs above "
              "0.5 at the last step that held count as supported."), "",
             "![learning curves](learning_curves.png)", ""]
    if any(part.per_task for part in parts):
        lines += ["![per-task curves](per_task_curves.png)", ""]
    lines += ["![performance profiles](performance_profiles.png)", ""]
    for part, stat in zip(parts, stats):
        lines += task_set_lines(part, stat)
    lines += ["## Seeds", ""]
    lines += [f"- {part.env} {method}: {len(trials)} seed(s): {', '.join(t.path.name for t in trials)}"
              for part in parts for method, trials in part.methods.items()]
    if left_out:
        lines.append(f"- left out, no results of their task set's metric: {', '.join(t.path.name for t in left_out)}")
    lines += ["", *start_lines(parts), "", *code_version_lines(parts)]
    if analysis is not None:
        lines += ["", *checkpoint_lines(analysis)]
    return "\n".join(lines) + "\n"


def write_figures(parts: list[TaskSetResults], stats: list[TaskSetStatistics], bootstrap: Bootstrap,
                  analysis: CheckpointAnalysis | None, out_dir: Path) -> list[Path]:
    """learning_curves.png, per_task_curves.png (if any per-task results), performance_profiles.png,
    task_weights_pca.png (with a checkpoint)."""
    written = [out_dir / "learning_curves.png"]
    plot_curves([(part.env, part.methods, part.score_keys) for part in parts], bootstrap, written[0])
    panels = [(task if len(parts) == 1 else f"{part.env}: {task}", part.methods, [key])
              for part in parts for task, key in part.per_task.items()]
    if panels:
        written.append(out_dir / "per_task_curves.png")
        plot_curves(panels, bootstrap, written[-1])
    written.append(out_dir / "performance_profiles.png")
    plot_profiles(parts, stats, bootstrap, written[-1])
    if analysis is not None and analysis.pca is not None:
        written.append(out_dir / "task_weights_pca.png")
        plot_pca(analysis, written[-1])
    return written


def make_report(results_dirs: str | list[str], out: str | None = None, metric: str | None = None,
                marks: str | None = None, checkpoint: str | None = None, bootstrap: Bootstrap = Bootstrap(),
                title: str | None = None) -> Report:
    """Reads and checks everything first, then writes the figures, aggregates.json and summary.md
    (headed `title`, default 'Report: <results dirs>') under `out` (default <the one results dir>/report)."""
    dirs = [results_dirs] if isinstance(results_dirs, str) else list(results_dirs)
    if bootstrap.reps < 1:
        raise UsageError(f"--bootstrap-reps {bootstrap.reps} is not a number of replications; use e.g. --bootstrap-reps 2000")
    if out is None and len(dirs) > 1:
        raise UsageError(f"{len(dirs)} results directories have no one default output directory; give --out DIR")
    trials = [trial for directory in dirs for trial in load_trials(directory)]
    if len({t.path.resolve() for t in trials}) < len(trials):
        raise UsageError(f"the results directories {' '.join(dirs)} hold some trials twice (one lies inside another); "
                         "give each experiment directory once")
    parts = task_set_results(trials, metric, marks)
    reported = {t.path for part in parts for seeds in part.methods.values() for t in seeds}
    analysis = analyse_checkpoint(checkpoint) if checkpoint else None

    stats = [task_set_statistics(part, bootstrap) for part in parts]
    out_dir = Path(out).expanduser() if out else Path(dirs[0]).expanduser() / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summary_text(title or f"Report: {', '.join(dirs)}", parts, stats, bootstrap, [t for t in trials if t.path not in reported], analysis)
    files = write_figures(parts, stats, bootstrap, analysis, out_dir)
    (out_dir / "aggregates.json").write_text(json.dumps(statistics_json(parts, stats, bootstrap), indent=1))
    (out_dir / "summary.md").write_text(summary)
    return Report(summary, [*files, out_dir / "aggregates.json", out_dir / "summary.md"])
