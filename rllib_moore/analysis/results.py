"""Reading a sweep's Tune results (`<experiment>/<trial>/result.json` + `params.json`) and grouping
its trials by task set and method; the seeds of a method are the trials of its group."""

from __future__ import annotations

import json
import re
from collections import defaultdict
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from rllib_moore.envs.task_sets import short_task_name
from rllib_moore.errors import UsageError
from rllib_moore.provenance import PROVENANCE_FILE
from rllib_moore.trial_files import FINAL_EVALUATION_FILE, checkpoint_dir_of

X_KEY = "num_env_steps_sampled_lifetime"
# An evaluation's x: the env steps of the weights it evaluated (older runs lack it: X_KEY).
EVAL_X_KEY = "evaluation/weights_env_steps"
SUCCESS_KEY = "evaluation/env_runners/success_rate_mean"
RETURN_KEY = "evaluation/env_runners/episode_return_mean"
# Config keys (settings' names) that method_label spells out, that tell the seeds of one method
# apart, or that Trial.env groups by; any other key that differs between trials joins the label.
LABELLED_KEYS = frozenset({
    "seed", "env", "env_config/tasks", "model_config/method", "model_config/heads", "model_config/transfer_from",
    "pcgrad", "cosine_loss_coeff", "learner_precision",
})
# settings()' value of a key the trial's network does not read: it neither differs nor shows.
IGNORED = "ignored"


@dataclass
class Trial:
    """One trial: its directory, its config (params.json), its results (one flat dict a row), its
    provenance.json (one record per start; empty where the trial has none) and whether its last row
    is its final_evaluation.json."""

    path: Path
    config: dict
    rows: list[dict]
    provenance: list[dict] = field(default_factory=list)
    final_evaluation: bool = False

    @property
    def env(self) -> str:
        """The task set, e.g. 'minigrid/MT3'; a run on a task list names it: 'minigrid/MT7 [LavaGapS7]'."""
        env = str(self.config.get("env", "?"))
        tasks = (self.config.get("env_config") or {}).get("tasks")
        return f"{env} [{', '.join(short_task_name(t) for t in tasks)}]" if tasks else env

    @property
    def start_iterations(self) -> list[int]:
        """The training iterations whose kept result.json rows begin a start (iterations_since_restore 1)."""
        return [int(row["training_iteration"]) for row in self.rows if row.get("iterations_since_restore") == 1]

    @cached_property
    def keys(self) -> set[str]:
        """Every result key of any iteration."""
        return {key for row in self.rows for key in row}

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(env steps, values) of the rows that have `key`, in env-step order; an evaluation key
        is placed at the env steps of the weights it evaluated where the row says them."""
        def x_key(row: dict) -> str:
            return EVAL_X_KEY if key.startswith("evaluation/") and EVAL_X_KEY in row else X_KEY

        points = sorted(((row[x_key(row)], row[key]) for row in self.rows if key in row and x_key(row) in row),
                        key=lambda point: point[0])
        return np.array([p[0] for p in points], dtype=float), np.array([p[1] for p in points], dtype=float)


def method_of(config: dict) -> str:
    """The trial's method by its current name (old runs' 'mtppo' / 'mtsac' too), silently."""
    from rllib_moore.modules.config import NetworkConfig
    from rllib_moore.modules.methods import current_name

    return current_name((config.get("model_config") or {}).get("method", NetworkConfig.method))


TRANSFER_TAG = "+transfer({source})"  # a transfer trial's part of its method label


def without_transfer(label: str) -> str:
    """A method label with its '+transfer(<base experiment>)' part taken out: the same method from scratch."""
    return re.sub(re.escape(TRANSFER_TAG).replace(r"\{source\}", r"[^)]*"), "", label)


def method_label(config: dict, precision_ran: str | None = None) -> str:
    """'moore/multi', plus '+transfer(<base experiment>)', '+pcgrad', '+cos' (its coefficient where
    not 1: '+cos(0.5)') when the config sets them, and '+bf16' when the learner ran bf16:
    `precision_ran` where the run recorded it, else the config's learner_precision ('+auto' where
    that is auto: bf16 or fp32 by hardware the run did not record)."""
    from rllib_moore.modules.config import NetworkConfig

    model = config.get("model_config") or {}
    label = f"{method_of(config)}/{model.get('heads', NetworkConfig.heads)}"
    if model.get("transfer_from"):
        label += TRANSFER_TAG.format(source=transfer_source(model["transfer_from"]))
    if config.get("pcgrad"):
        label += "+pcgrad"
    cosine = config.get("cosine_loss_coeff") or 0
    if cosine > 0:
        label += "+cos" if cosine == 1 else f"+cos({cosine:g})"
    precision = precision_ran or config.get("learner_precision")
    if precision in ("bf16", "auto"):
        label += f"+{precision}"
    return label


def precision_ran(provenance: list[dict]) -> str | None:
    """The learner precision that every start of a trial ran (its provenance.json's records:
    learner_precision), None where a start did not record it or the starts differ."""
    ran = [record.get("learner_precision") for record in provenance]
    return ran[0] if ran and isinstance(ran[0], str) and ran.count(ran[0]) == len(ran) else None


def transfer_source(source: str | dict) -> str:
    """The base run a transfer trial loaded its experts from: {experiment: NAME} -> NAME; a path
    <experiment>/<trial>/checkpoint_N[/...] -> <experiment>; any other path as it is."""
    if isinstance(source, dict):
        return str(source.get("experiment", source))
    trial_dir = trial_dir_of_checkpoint(Path(str(source)))
    return trial_dir.parent.name if trial_dir is not None and trial_dir.parent.name else str(source)


def trial_dir_of_checkpoint(path: Path) -> Path | None:
    """The trial directory of a path <trial>/checkpoint_N[/...] (its last checkpoint_N's parent), else None."""
    checkpoint = checkpoint_dir_of(path)
    return None if checkpoint is None else checkpoint.parent


def settings(config: dict) -> dict[str, str]:
    """{'a/b': JSON of its value} of a trial's config, model_config keys it leaves out at their
    defaults, and IGNORED for num_experts of a one-expert method (its network has one expert)."""
    from rllib_moore.modules.methods import METHODS, default_settings

    defaults = default_settings(method_of(config))
    full = {**config, "model_config": {**defaults, **(config.get("model_config") or {})}}

    def flat(value, prefix: str) -> dict[str, str]:
        if isinstance(value, dict) and value:
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}{key}/").items()}
        return {prefix.rstrip("/"): json.dumps(value, sort_keys=True)}

    values = flat(full, "")
    if method_of(config) in METHODS and METHODS[method_of(config)].one_expert:
        values["model_config/num_experts"] = IGNORED
    return values


def method_labels(trials: list[Trial]) -> dict[Path, str]:
    """{trial directory: its method's label}: method_label, plus 'key=value' for every other config
    key (leaf name for model_config keys) whose value differs between these trials, the seed aside,
    so that trials of different settings never count as seeds of one method."""
    values = {trial.path: settings(trial.config) for trial in trials}
    keys = sorted({key for v in values.values() for key in v} - LABELLED_KEYS)
    differing = [key for key in keys if len({v.get(key) for v in values.values()} - {IGNORED}) > 1]

    def label(trial: Trial) -> str:
        own = values[trial.path]
        extra = "".join(f"+{key.removeprefix('model_config/')}={show(own.get(key))}"
                        for key in differing if own.get(key) != IGNORED)
        return method_label(trial.config, precision_ran(trial.provenance)) + extra

    return {trial.path: label(trial) for trial in trials}


def show(value: str | None) -> str:
    """A setting's JSON as a label shows it: 'moore' for '"moore"', 'unset' for a missing key."""
    if value is None:
        return "unset"
    loaded = json.loads(value)
    return loaded if isinstance(loaded, str) else json.dumps(loaded, separators=(",", ":"))


def flatten(result: dict, prefix: str = "") -> dict:
    """{'a': {'b': 1}} -> {'a/b': 1}, numbers only; the per-row copy of the config is left out."""
    flat = {}
    for key, value in result.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and name != "config":
            flat.update(flatten(value, name + "/"))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            flat[name] = value
    return flat


def read_rows(result_file: Path) -> list[dict]:
    """The iterations of a result.json; of repeated iterations (a resumed trial) the last one."""
    by_iteration: dict[int, dict] = {}
    for line in result_file.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a run killed mid-write leaves a partial last line
            continue
        by_iteration[row.get("training_iteration", len(by_iteration))] = flatten(row)
    return [by_iteration[i] for i in sorted(by_iteration)]


def read_provenance(trial_dir: Path) -> list[dict]:
    """A trial directory's provenance.json records (one per start); [] where it has none."""
    record = trial_dir / PROVENANCE_FILE
    return json.loads(record.read_text()) if record.is_file() else []


def load_trials(results_dir: str | Path) -> list[Trial]:
    """Every trial under an experiment directory (or a storage directory of experiments)."""
    root = Path(results_dir).expanduser()
    if not root.is_dir():
        raise UsageError(f"results directory '{results_dir}' does not exist; pass an experiment directory written by `rllib train file` (e.g. ray_results/<experiment>)")
    trials = []
    for result_file in sorted(root.rglob("result.json")):
        params = result_file.with_name("params.json")
        if not params.is_file():
            raise UsageError(f"trial '{result_file.parent}' has no params.json; pass a directory written by `rllib train file`")
        rows = read_rows(result_file)
        final = result_file.with_name(FINAL_EVALUATION_FILE)  # the final weights' evaluation: a last row
        if rows and final.is_file():
            rows.append(flatten(json.loads(final.read_text())))
        if rows:
            trials.append(Trial(result_file.parent, json.loads(params.read_text()), rows, read_provenance(result_file.parent),
                                final.is_file()))
    if not trials:
        raise UsageError(f"'{results_dir}' holds no result.json with results; pass an experiment directory written by `rllib train file` (e.g. ray_results/<experiment>)")
    return trials


def group_trials(trials: list[Trial]) -> dict[str, dict[str, list[Trial]]]:
    """{task set: {method label (method_labels, among that task set's trials): its trials (the seeds)}},
    both sorted."""
    by_env: dict[str, list[Trial]] = defaultdict(list)
    for trial in trials:
        by_env[trial.env].append(trial)
    groups = {}
    for env, env_trials in sorted(by_env.items()):
        labels, methods = method_labels(env_trials), defaultdict(list)
        for trial in env_trials:
            methods[labels[trial.path]].append(trial)
        groups[env] = dict(sorted(methods.items()))
    return groups


def choose_metrics(trials: list[Trial], metric: str | None) -> dict[str, str]:
    """{task set: its metric}: `metric` if given, else the success rate where the task set's results
    have it (Meta-World), else the return; a UsageError if no trial has its task set's metric."""
    keys: dict[str, set[str]] = defaultdict(set)
    for trial in trials:
        keys[trial.env].update(trial.keys)
    metrics = {env: metric or (SUCCESS_KEY if SUCCESS_KEY in env_keys else RETURN_KEY) for env, env_keys in keys.items()}
    if not any(metrics[env] in env_keys for env, env_keys in keys.items()):
        known = ", ".join(known_metrics(set().union(*keys.values())))
        raise UsageError(f"no trial has the metric '{metric or RETURN_KEY}'; pass --metric with one of: {known}")
    return metrics


def known_metrics(keys: set[str]) -> list[str]:
    """The keys worth naming in an error: the mean results, not the per-task or timing ones."""
    wanted = ("evaluation/env_runners/", "env_runners/")
    shown = sorted(k for k in keys if k.startswith(wanted) and "/per_task/" not in k and k.endswith("_mean"))
    return shown or sorted(keys)[:10]


def per_task_keys(trials: list[Trial], metric: str) -> dict[str, str]:
    """{task: its key} of the metric's per-task results ('.../per_task/<task>/<leaf>', the leaf
    without '_mean' where only that exists: success_rate_mean -> success_rate)."""
    parent, _, leaf = metric.rpartition("/")
    prefix = f"{parent}/per_task/"
    leaves: dict[str, set[str]] = defaultdict(set)
    for trial in trials:
        for row in trial.rows:
            for key in row:
                if key.startswith(prefix):
                    task, _, task_leaf = key[len(prefix):].rpartition("/")
                    leaves[task].add(task_leaf)
    keys = {}
    for task in sorted(leaves, key=task_order(trials)):
        for candidate in (leaf, leaf.removesuffix("_mean")):
            if candidate in leaves[task]:
                keys[task] = f"{prefix}{task}/{candidate}"
                break
    return keys


def task_order(trials: list[Trial]):
    """Sort key of task names: their order in the trials' task set, unknown names after, by name."""
    from rllib_moore.envs.multitask import task_set_of

    try:
        names = task_set_of(trials[0].config).task_names
    except Exception:  # a task set this install does not know: by name
        names = []
    return lambda task: (names.index(task) if task in names else len(names), task)
