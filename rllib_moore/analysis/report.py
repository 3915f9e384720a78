"""A sweep's report: learning curves (the mean over seeds with its stratified bootstrap 95% CI),
per-task curves, tables at env-step marks of rliable's IQM and mean and of the probability of
improvement of MOORE over every other method, each such claim's status in several windows of the
last evaluations and with Holm's correction, each seed's scores, performance profiles, each trial's
starts and, from a checkpoint, the task-weight PCA and the experts' mean |cosine| (statistics.py
holds the statistics)."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from rliable import plot_utils

from rllib_moore.analysis.results import (
    EVAL_X_KEY,
    FINAL_EVALUATION_FILE,
    X_KEY,
    Trial,
    choose_metrics,
    group_trials,
    load_trials,
    method_label,
    per_task_keys,
    precision_ran,
    read_provenance,
    trial_dir_of_checkpoint,
    without_transfer,
)
from rllib_moore.analysis.statistics import CONFIDENCE, RLIABLE_VERSION, Bootstrap, Interval
from rllib_moore.errors import UsageError
from rllib_moore.modules.moore import MOORE
from rllib_moore.provenance import PROVENANCE_FILE

NUM_DEFAULT_MARKS = 5
OBSERVATION_STEPS_PER_TASK = 32
LAST_EVALUATIONS = 10  # the tables' last column: the mean of each seed's last 10 evaluations
ROBUSTNESS_WINDOWS = (1, 5, 10, 20)  # the windows (last n evaluations; 1: the final one) every claim is checked in
SUPPORTED, CONSISTENT, NOT_SUPPORTED = "supported", "consistent", "not supported"
STATUSES = (NOT_SUPPORTED, CONSISTENT, SUPPORTED)  # weakest first
REFERENCE_METHOD = MOORE.name  # the probability of improvement of this method's labels over every other


@dataclass
class Curve:
    """The mean over seeds on a common env-step grid and its bootstrap CI (the line alone for one seed)."""

    x: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    num_seeds: int


@dataclass(frozen=True)
class Column:
    """A table column: each seed's last evaluation at or before env step `mark`, or (a window,
    `last` > 0) the mean of its last `last` evaluations, of a run that reached `mark`."""

    mark: int
    last: int = 0

    @property
    def title(self) -> str:
        return window_title(self.last) if self.last else steps_label(self.mark)

    def value(self, trial: Trial, key: str) -> float:
        """The trial's value of `key` in this column (NaN if the run has not reached the mark)."""
        return last_evaluations_mean(trial, key, self.mark, self.last) if self.last else value_at(trial, key, self.mark)


@dataclass
class TaskSetResults:
    """One task set's part of the report: its metric, its methods' trials, the table's marks."""

    env: str
    metric: str
    methods: dict[str, list[Trial]]  # method -> its seeds
    marks: list[int]
    per_task: dict[str, str]  # task -> the metric's per-task key

    @property
    def score_keys(self) -> list[str]:
        """The columns of the [seeds, tasks] score matrices: the per-task keys where every trial
        has them all, else the metric alone (one 'task')."""
        keys = list(self.per_task.values())
        trials = [t for seeds in self.methods.values() for t in seeds]
        return keys if keys and all(set(keys) <= t.keys for t in trials) else [self.metric]

    @property
    def columns(self) -> list[Column]:
        """The tables' columns: every mark, then the last evaluations' mean."""
        return [*(Column(mark) for mark in self.marks), self.window(LAST_EVALUATIONS)]

    def window(self, last: int) -> Column:
        """The column of each seed's last `last` evaluations (runs that reached the last mark)."""
        return Column(self.marks[-1], last=last)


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
# Score matrices and curves.


def common_grid(series: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(x, ys [seeds, ..., len(x)]): the seeds' own x if they agree, else interpolated on the union
    of their x values within the range all seeds cover."""
    first = series[0][0]
    if all(np.array_equal(x, first) for x, _ in series):
        return first, np.stack([y for _, y in series])
    low, high = max(x[0] for x, _ in series), min(x[-1] for x, _ in series)
    grid = np.unique(np.concatenate([x for x, _ in series]))
    grid = grid[(grid >= low) & (grid <= high)]
    return grid, np.stack([np.apply_along_axis(lambda row: np.interp(grid, x, row), -1, y) for x, y in series])


def task_series(trial: Trial, keys: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """(env steps, values [tasks, len]) of the keys at the env steps of the first; None if it lacks one."""
    x, _ = trial.series(keys[0])
    rows = []
    for key in keys:
        xk, yk = trial.series(key)
        if not len(xk):
            return None
        rows.append(yk if np.array_equal(xk, x) else np.interp(x, xk, yk))
    return (x, np.stack(rows)) if len(x) else None


def seed_curve(trials: list[Trial], keys: list[str], bootstrap: Bootstrap) -> Curve | None:
    """The mean over seeds and tasks (keys) of the trials that report them all, with its stratified
    bootstrap CI at every env step; None if no trial does."""
    series = [s for s in (task_series(trial, keys) for trial in trials) if s is not None]
    if not series:
        return None
    x, scores = common_grid(series)  # scores [seeds, tasks, len(x)]
    mean, low, high = bootstrap.mean_curve(scores)
    return Curve(x, mean, low, high, len(series))


def seed_scores(trials: list[Trial], keys: list[str], column: Column) -> tuple[list[Trial], np.ndarray]:
    """(the trials that have every key in the column, their [seeds, tasks] values of the keys)."""
    scores = np.array([[column.value(trial, key) for key in keys] for trial in trials]).reshape(len(trials), len(keys))
    kept = ~np.isnan(scores).any(axis=1)
    return [trial for trial, keep in zip(trials, kept) if keep], scores[kept]


def score_matrix(trials: list[Trial], keys: list[str], column: Column) -> np.ndarray:
    """[seeds, tasks]: every trial's value of every key in the column, of the trials that have them all."""
    return seed_scores(trials, keys, column)[1]


def window_title(last: int) -> str:
    """The name of the window of each seed's last `last` evaluations: 'final' for 1, else 'last <last>'."""
    return "final" if last == 1 else f"last {last}"


def value_at(trial: Trial, key: str, mark: float) -> float:
    """The last value of `key` at or before env step `mark` (NaN if none, or if the run has not
    reached `mark`: a run still going or cut short does not stand in with an earlier value)."""
    x, y = trial.series(key)
    i = np.searchsorted(x, mark, side="right") - 1
    return float(y[i]) if i >= 0 and x[-1] >= mark else float("nan")


def last_evaluations_mean(trial: Trial, key: str, until: float, n: int = LAST_EVALUATIONS) -> float:
    """The mean of the last n values of `key` (NaN if none, or if the run has not reached env step `until`)."""
    x, y = trial.series(key)
    return float(y[-n:].mean()) if len(x) and x[-1] >= until else float("nan")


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


# ---------------------------------------------------------------------------------------
# The statistics of a task set and its tables.


@dataclass(frozen=True)
class HolmTest:
    """One pair (X, Y) in Holm's step-down over the m pairs of its X, at the last 10 evaluations."""

    interval: Interval  # P(X > Y) with its CI at `confidence`: the level of the step that decided it
    confidence: float
    holds: bool  # its CI lies above 0.5 at a step that held
    num_pairs: int  # m: the baselines X is compared with


@dataclass
class TaskSetStatistics:
    """rliable's numbers of one task set: per column and per robustness window, each method's
    aggregates and each pair's probability of improvement; Holm's step-down at the last 10
    evaluations; each task's mean at the last mark; the last column's score matrices."""

    aggregates: dict[str, dict[str, dict[str, Interval]]]  # column or window title -> method -> IQM / mean
    improvement: dict[str, dict[tuple[str, str], Interval]]  # column or window title -> (X, Y) -> P(X > Y)
    holm: dict[tuple[str, str], HolmTest]  # (X, Y) -> its test
    per_task: dict[str, dict[str, Interval]]  # method -> task -> mean at the last mark
    seed_scores: dict[str, tuple[list[Trial], np.ndarray]]  # method -> (its trials in the last column, their [seeds, tasks])

    @property
    def profile_scores(self) -> dict[str, np.ndarray]:
        """method -> [seeds, tasks] of the last column."""
        return {method: scores for method, (_, scores) in self.seed_scores.items()}

    def status(self, title: str, pair: tuple[str, str]) -> str:
        """claim_status of the pair in a column or window."""
        x, y = pair
        return claim_status(self.improvement[title][pair], self.aggregates[title][x], self.aggregates[title][y])

    def holm_status(self, pair: tuple[str, str]) -> str:
        """claim_status of the pair with its Holm-level CI (supported only where Holm's step-down holds)."""
        x, y = pair
        title = window_title(LAST_EVALUATIONS)
        return claim_status(self.holm[pair].interval, self.aggregates[title][x], self.aggregates[title][y])

    def robust_status(self, pair: tuple[str, str]) -> str | None:
        """The weakest of the pair's statuses in every robustness window and with Holm; None where a
        window lacks the pair (runs short of the last mark)."""
        titles = [window_title(n) for n in ROBUSTNESS_WINDOWS]
        if pair not in self.holm or any(pair not in self.improvement[t] for t in titles):
            return None
        statuses = [self.status(t, pair) for t in titles] + [self.holm_status(pair)]
        return min(statuses, key=STATUSES.index)


def claim_status(improvement: Interval, x: dict[str, Interval], y: dict[str, Interval]) -> str:
    """docs/results/README.md's rule for 'X above Y': supported where the CI of P(X > Y) lies above
    0.5; consistent where it contains 0.5 and X's IQM and mean are both above Y's; not supported otherwise."""
    if improvement.low > 0.5:
        return SUPPORTED
    higher = all(x[a].point > y[a].point for a in ("IQM", "mean"))
    return CONSISTENT if higher and improvement.high >= 0.5 else NOT_SUPPORTED


def holm_step_down(pairs: list[tuple[str, str]], test) -> dict[tuple[str, str], HolmTest]:
    """Holm's step-down over the m pairs of one X on their bootstrap CIs (`test(pair, confidence)`:
    P(X > Y) with its CI): step i = 1..m takes the CIs at 1 - 0.05 / (m - i + 1) and holds while at
    least i pairs lie above 0.5 there (the percentile test of P = 0.5 at that level); the pairs
    above 0.5 at the last step that held are supported. Each pair keeps its CI at the level that
    decided it: the first step it lies above 0.5 at, or the step that stopped."""
    alpha, m = 1 - CONFIDENCE, len(pairs)
    levels = [1 - alpha / (m - i) for i in range(m - 1)] + [CONFIDENCE]
    intervals = {pair: [test(pair, level) for level in levels] for pair in pairs}
    above = [{pair for pair in pairs if intervals[pair][i].low > 0.5} for i in range(m)]
    held = next((i for i in range(m) if len(above[i]) < i + 1), m)  # the number of steps that held
    tests = {}
    for pair in pairs:
        holds = held > 0 and pair in above[held - 1]
        step = next(i for i in range(held) if pair in above[i]) if holds else held
        tests[pair] = HolmTest(intervals[pair][step], levels[step], holds, m)
    return tests


def compared_pairs(methods: list[str]) -> list[tuple[str, str]]:
    """(X, Y) for every MOORE method X (its label starts with 'moore/') and every other method Y,
    a pair of two MOORE methods once; then each transfer method against the same method from
    scratch (Transfer-MOE > MOE: what the transfer gains), where both ran."""
    reference = [m for m in methods if m.startswith(f"{REFERENCE_METHOD}/")]
    pairs = []
    for x in reference:
        pairs += [(x, y) for y in methods if y != x and (y, x) not in pairs]
    for x in methods:
        scratch = without_transfer(x)
        if scratch != x and scratch in methods and (x, scratch) not in pairs and (scratch, x) not in pairs:
            pairs.append((x, scratch))
    return pairs


def task_set_statistics(part: TaskSetResults, bootstrap: Bootstrap) -> TaskSetStatistics:
    """Every number of the task set's tables, from its [seeds, tasks] score matrices."""
    aggregates, improvement, matrices = {}, {}, {}
    windows = [part.window(n) for n in ROBUSTNESS_WINDOWS]
    for column in dict.fromkeys([*part.columns, *windows]):
        seeds = {m: seed_scores(trials, part.score_keys, column) for m, trials in part.methods.items()}
        matrices[column.title] = {m: s for m, s in seeds.items() if len(s[1])}
        scores = {m: s for m, (_, s) in matrices[column.title].items()}
        aggregates[column.title] = {m: bootstrap.aggregates(s) for m, s in scores.items()}
        improvement[column.title] = {(x, y): bootstrap.probability_of_improvement(scores[x], scores[y])
                                     for x, y in compared_pairs(list(scores))}
    headline = window_title(LAST_EVALUATIONS)
    scores = {m: s for m, (_, s) in matrices[headline].items()}

    def test(pair: tuple[str, str], confidence: float) -> Interval:
        if confidence == CONFIDENCE:
            return improvement[headline][pair]
        return bootstrap.probability_of_improvement(scores[pair[0]], scores[pair[1]], confidence)

    holm = {}
    for x in dict.fromkeys(x for x, _ in improvement[headline]):
        holm.update(holm_step_down([pair for pair in improvement[headline] if pair[0] == x], test))
    last_mark = Column(part.marks[-1])
    per_task = {}
    for method, trials in part.methods.items():
        cells = {task: score_matrix(trials, [key], last_mark) for task, key in part.per_task.items()}
        per_task[method] = {task: bootstrap.aggregates(s)["mean"] for task, s in cells.items() if len(s)}
    return TaskSetStatistics(aggregates, improvement, holm, per_task, matrices[part.columns[-1].title])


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
