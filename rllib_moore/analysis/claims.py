"""A sweep's scores and claims: each method's seed x task score matrices at the report's columns (env-step
marks and windows of the last evaluations), rliable's aggregates and probabilities of improvement over
them, and each claim's status in every window and with Holm's correction (statistics.py: rliable's calls)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rllib_moore.analysis.results import Trial, choose_metrics, group_trials, per_task_keys, without_transfer
from rllib_moore.analysis.statistics import CONFIDENCE, Bootstrap, Interval
from rllib_moore.errors import UsageError
from rllib_moore.modules.moore import MOORE


NUM_DEFAULT_MARKS = 5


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
