"""`rllib report`: figures, rliable's tables and the checkpoint figures of a real 2 x 2 sweep, and the
labels that keep a transfer sweep's transfer and from-scratch trials apart."""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats
from console import RLLIB, cli_env, rllib, rllib_main

from rllib_moore.analysis.claims import common_grid
from rllib_moore.analysis.statistics import Bootstrap
from rllib_moore.provenance import git_commit

SWEEP = """\
sweep:
  run: MTPPO
  env: minigrid/MT3
  stop: {training_iteration: 2}
  config:
    seed: {grid_search: [0, 1]}
    model_config: {method: {grid_search: [moore, moe]}, num_experts: 2}
    steps_per_task: 64
    minibatch_size_per_task: 32
    num_epochs: 1
    eval_episodes_per_task: 1
    evaluation_num_env_runners: 0
    evaluation_parallel_to_training: false
"""
METRIC = "evaluation/env_runners/episode_return_mean"
MARKS = (192, 384)  # the env steps after iterations 1 and 2 (64 vector steps x 3 tasks each)
RLLIB_MOORE = str(Path(RLLIB).with_name("rllib-moore"))
REPS = ("--bootstrap-reps", "100")  # few replications: the tests check the numbers' making, not their precision
ROOT = Path(__file__).resolve().parents[1]
COSINE = re.compile(r"Mean \|cosine\| between the 2 expert representations .*: (\S+) \(MOORE")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """The experiment directory of 2 seeds x {moore, moe}, 2 iterations each, checkpointed."""
    work = tmp_path_factory.mktemp("sweep")
    (work / "sweep.yaml").write_text(SWEEP)
    out = rllib("train", "file", "sweep.yaml", "--local-mode", "--checkpoint-at-end", "--max-concurrent-trials", "2",
                "--storage-path", str(work / "results"), "--ray-num-cpus", "2", cwd=work)
    assert out.returncode == 0, out.stderr[-3000:]
    return work / "results" / "sweep"


def checkpoint_of(sweep: Path, method: str) -> Path:
    """The seed-0 trial's checkpoint of a method."""
    return next(sweep.glob(f"*method={method},seed=0_*/checkpoint_*"))


def report(*args: str, cwd: Path, script: str = RLLIB) -> subprocess.CompletedProcess:
    """`rllib report ...` (or `rllib-moore report ...`): the output, checked to succeed."""
    env = cli_env()
    out = subprocess.run([script, "report", *args, *REPS], check=False, cwd=cwd, capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def moore_report(sweep) -> Path:
    """The report with the table at MARKS and the moore checkpoint's figures."""
    out = sweep.parent / "moore_report"
    report(str(sweep), "--out", str(out), "--marks", ",".join(map(str, MARKS)),
           "--checkpoint", str(checkpoint_of(sweep, "moore")), cwd=sweep.parent)
    return out


def table_rows(summary: str, header: str = "| method | seeds |") -> dict[str, list[str]]:
    """{method: its cells} of the summary's table that starts with `header`."""
    lines = summary.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append(line.strip("|").split("|"))
    return {cells[0].strip(): [c.strip() for c in cells[1:]] for cells in rows}


TASKS = ("LavaGapS7", "RedBlueDoors-6x6", "MemoryS11")


def expected_scores(sweep: Path, method: str, mark: int | None) -> np.ndarray:
    """[seeds, tasks] from result.json: each seed's last evaluation at or before `mark` of every
    task (None: the mean of all of a seed's evaluations, which are fewer than 10)."""
    scores = []
    for params in sorted(sweep.glob("*/params.json")):
        if json.loads(params.read_text())["model_config"]["method"] == method:
            rows = [json.loads(line) for line in (params.parent / "result.json").read_text().splitlines()]
            evals = [r["evaluation"]["env_runners"]["per_task"] for r in rows
                     if mark is None or r["num_env_steps_sampled_lifetime"] <= mark]
            per_task = np.array([[e[task]["episode_return_mean"] for task in TASKS] for e in evals])
            scores.append(per_task.mean(0) if mark is None else per_task[-1])
    assert len(scores) == 2
    return np.array(scores)


def interval(cell: str) -> tuple[float, float, float]:
    """'0.712 [0.650, 0.780]' -> (0.712, 0.650, 0.780)."""
    point, low, high = re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cell).groups()
    return float(point), float(low), float(high)


def test_report_writes_curves_and_summary(sweep):
    out = report(str(sweep), cwd=sweep.parent)
    files = sorted(p.name for p in (sweep / "report").iterdir())
    assert files == ["aggregates.json", "learning_curves.png", "per_task_curves.png", "performance_profiles.png", "summary.md"]
    assert all((sweep / "report" / f).read_bytes()[:4] == b"\x89PNG" for f in files if f.endswith(".png"))
    summary = (sweep / "report" / "summary.md").read_text()
    assert f"`{METRIC}`" in summary and summary in out.stdout
    for header in ("| method | seeds |", "| P(X > Y) |"):
        rows = table_rows(summary, header)
        assert len(rows) == (2 if header.startswith("| method") else 1)
        assert all(cells[0] in ("2", "2, 2") and len(cells) == 1 + 5 + 1 for cells in rows.values())  # 2 seeds, 5 default marks
    # evenly spaced up to 384 steps, and the mean of the last evaluations
    assert "| method | seeds | 77 | 154 | 230 | 307 | 384 | last 10 |" in summary
    aggregates = json.loads((sweep / "report" / "aggregates.json").read_text())
    assert aggregates["bootstrap_reps"] == 100 and aggregates["rliable"] == "1.2.0"
    # the code and packages every trial ran with: this checkout's commit and torch, all four trials
    [(version, seeds)] = aggregates["code_and_packages"].items()
    assert version.startswith(git_commit()["commit"][:7]) and f"torch {torch.__version__}" in version
    assert seeds == {"minigrid/MT3 moe/multi": [0, 1], "minigrid/MT3 moore/multi": [0, 1]}
    assert f"- {version}: minigrid/MT3 moe/multi seed(s) 0, 1; minigrid/MT3 moore/multi seed(s) 0, 1" in summary


def test_tables_are_rliables_aggregates_of_result_json(sweep, moore_report):
    from rliable import metrics

    summary = (moore_report / "summary.md").read_text()
    iqm, mean = table_rows(summary), table_rows(summary.split("Mean over tasks of the mean over seeds")[1])
    improvement = table_rows(summary, "| P(X > Y) |")
    assert set(iqm) == set(mean) == {"moore/multi", "moe/multi"} and list(improvement) == ["moore/multi > moe/multi"]
    for column, mark in enumerate([*MARKS, None], start=1):
        scores = {m: expected_scores(sweep, m, mark) for m in ("moore", "moe")}
        for method, s in scores.items():
            # within what resampling seeds within each task can reach
            for table, expected, reach in ((iqm, metrics.aggregate_iqm(s), (s.min(), s.max())),
                                           (mean, s.mean(), (s.min(0).mean(), s.max(0).mean()))):
                point, low, high = interval(table[f"{method}/multi"][column])
                assert point == pytest.approx(expected, abs=6e-4)
                assert reach[0] - 6e-4 <= low <= point + 6e-4 and point - 6e-4 <= high <= reach[1] + 6e-4
        # P(X > Y) per task from the Mann-Whitney U statistic, averaged over tasks
        u = [stats.mannwhitneyu(scores["moore"][:, j], scores["moe"][:, j], alternative="greater").statistic / 4
             if not np.array_equal(scores["moore"][:, j], scores["moe"][:, j]) else 0.5 for j in range(3)]
        point, low, high = interval(improvement["moore/multi > moe/multi"][column])
        assert point == pytest.approx(np.mean(u), abs=6e-4) and 0 <= low <= point + 6e-4 <= high + 12e-4 <= 1 + 12e-4
    # Per task at the last mark: each task's mean over the 2 seeds.
    per_task = table_rows(summary, header="| method | seeds | LavaGapS7 |")
    for method in ("moore", "moe"):
        for task, cell in zip(TASKS, per_task[f"{method}/multi"][1:], strict=True):
            assert interval(cell)[0] == pytest.approx(expected_scores(sweep, method, MARKS[-1])[:, TASKS.index(task)].mean(), abs=6e-4)


def distances(points: np.ndarray) -> np.ndarray:
    """[n, n] Euclidean distances between the rows."""
    return np.linalg.norm(points[:, None] - points[None], axis=-1)


def test_checkpoint_pca_and_expert_cosine(sweep, moore_report):
    from rllib_moore.checkpoints import load_policy

    summary = (moore_report / "summary.md").read_text()
    assert (moore_report / "task_weights_pca.png").read_bytes()[:4] == b"\x89PNG"
    pca = np.array([[float(v) for v in line.strip("|").split("|")[1:]]
                    for line in summary.splitlines() if line.startswith(("| LavaGapS7", "| RedBlueDoors", "| MemoryS11"))])
    w = load_policy(checkpoint_of(sweep, "moore")).module.actor.task_encoder.weight.detach().numpy().T
    assert distances(pca) == pytest.approx(distances(w), abs=3e-4)  # k = 2: two components keep all of w_c
    moore_cos = float(COSINE.search(summary).group(1))
    assert moore_cos < 1e-4

    moe_out = sweep.parent / "moe_report"
    report(str(sweep), "--out", str(moe_out), "--checkpoint", str(checkpoint_of(sweep, "moe")),
           cwd=sweep.parent, script=RLLIB_MOORE)
    moe_cos = float(COSINE.search((moe_out / "summary.md").read_text()).group(1))
    assert moe_cos > 1e-3 and moe_cos > moore_cos


def test_checkpoint_section_labels_the_precision_its_trial_recorded(sweep, tmp_path):
    """A checkpoint's method says what its trial's learners ran (provenance.json), as the curves do."""
    import shutil

    from rllib_moore.analysis.checkpoint_analysis import analyse_checkpoint

    trial = checkpoint_of(sweep, "moore").parent
    copy = tmp_path / trial.name
    shutil.copytree(trial, copy)
    assert analyse_checkpoint(str(copy / checkpoint_of(sweep, "moore").name)).method == "moore/multi"
    (copy / "provenance.json").write_text(json.dumps([{"learner_precision": "bf16"}]))
    assert analyse_checkpoint(str(copy / checkpoint_of(sweep, "moore").name)).method == "moore/multi+bf16"


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["no/such/dir"], ["results directory 'no/such/dir' does not exist"]),
        (["empty"], ["'empty' holds no result.json"]),
        (["SWEEP", "--metric", "evaluation/env_runners/success_rate_mean"],
         ["no trial has the metric 'evaluation/env_runners/success_rate_mean'; pass --metric with one of:", METRIC]),
        (["SWEEP", "--marks", "100k"], ["--marks '100k' is not a comma-separated list"]),
        (["SWEEP", "--bootstrap-reps", "0"], ["--bootstrap-reps 0 is not a number of replications"]),
        (["SWEEP", "--checkpoint", "no/such/checkpoint"], ["no/such/checkpoint' does not exist"]),
        (["SWEEP", "SWEEP"], ["hold some trials twice", "give each experiment directory once"]),
    ],
)
def test_bad_input(sweep, tmp_path, args, fragments):
    (tmp_path / "empty").mkdir()
    args = [str(sweep) if a == "SWEEP" else a for a in args]
    # One through the `rllib` command itself, the others through its main() (console.py's rllib_main).
    args = ["report", *args, "--out", str(tmp_path / "out")]
    out = rllib(*args, cwd=tmp_path, timeout=120) if "no/such/dir" in args else rllib_main(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rllib: error:"), out.stderr
    assert all(fragment in lines[0] for fragment in fragments), lines[0]
    assert not (tmp_path / "out").exists()


def test_trial_directories_given_one_by_one_report_as_their_sweep_does(sweep, tmp_path):
    marks = ("--marks", ",".join(map(str, MARKS)))
    report(str(sweep), "--out", str(tmp_path / "whole"), *marks, cwd=tmp_path)
    trials = sorted(str(p.parent) for p in sweep.glob("*/result.json"))
    assert len(trials) == 4
    report(*trials, "--out", str(tmp_path / "each"), *marks, cwd=tmp_path)
    whole, each = ((tmp_path / d / "summary.md").read_text() for d in ("whole", "each"))
    assert table_rows(each) == table_rows(whole) and table_rows(whole)
    assert each.startswith(f"# Report: {', '.join(trials)}\n")


def test_several_results_directories_need_an_output_directory(sweep, tmp_path):
    trials = sorted(str(p.parent) for p in sweep.glob("*/result.json"))[:2]
    out = rllib("report", *trials, cwd=tmp_path, timeout=120)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "give --out DIR" in out.stderr
    assert not any((Path(t) / "report").exists() for t in trials)


def test_bootstrap_interval_stays_within_the_scores_where_t_runs_outside():
    returns = np.array([[0.0], [0.0], [1.0]])  # 3 seeds of a return in [0, 1]
    t_half = stats.t.ppf(0.975, 2) * returns.std(ddof=1) / np.sqrt(3)
    assert returns.mean() - t_half < 0 and returns.mean() + t_half > 1  # the t band: about [-1.1, 1.8]
    mean = Bootstrap(reps=500).aggregates(returns)["mean"]
    assert (mean.point, mean.num_seeds) == (pytest.approx(1 / 3), 3) and 0 <= mean.low < mean.point < mean.high <= 1
    scores = np.random.default_rng(1).random((5, 3))
    first = Bootstrap(reps=200).aggregates(scores)
    state = np.random.get_state()
    assert Bootstrap(reps=200, seed=1).aggregates(scores) != first  # the seed matters
    assert np.array_equal(np.random.get_state()[1], state[1])  # and the global RNG is left as it was
    np.random.rand(7)
    assert Bootstrap(reps=200).aggregates(scores) == first  # reproducible whatever the global RNG's state
    constant = Bootstrap(reps=50).aggregates(np.full((4, 2), 0.5))["IQM"]
    assert (constant.low, constant.point, constant.high) == pytest.approx((0.5, 0.5, 0.5))


def test_common_grid():
    x, ys = common_grid([(np.array([0.0, 10.0, 20.0]), np.array([0.0, 1.0, 2.0])),
                         (np.array([5.0, 15.0]), np.array([5.0, 15.0]))])
    assert x == pytest.approx([5.0, 10.0, 15.0])  # the union within the range both seeds cover
    assert ys == pytest.approx(np.array([[0.5, 1.0, 1.5], [5.0, 10.0, 15.0]]))
    x, ys = common_grid([(np.array([0.0, 10.0]), np.array([[0.0, 1.0], [2.0, 4.0]])),  # [tasks, len]
                         (np.array([0.0, 5.0, 10.0]), np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))])
    assert ys.shape == (2, 2, 3) and ys[0] == pytest.approx(np.array([[0.0, 0.5, 1.0], [2.0, 3.0, 4.0]]))


def test_labels_tell_apart_every_setting_that_differs():
    from rllib_moore.analysis.results import Trial, method_labels

    def trial(name: str, **config) -> Trial:
        return Trial(Path(name), {"env": "minigrid/MT7", "seed": 0, **config}, [])

    checkpoint = "/r/mt5-base/MTPPO_x_00000_0_method=moore,seed=0/checkpoint_000000"
    trials = [trial("scratch", model_config={"method": "moore", "num_experts": 3}),
              trial("scratch1", seed=1, model_config={"method": "moore", "num_experts": 3}),
              trial("transfer", model_config={"method": "moore", "num_experts": 3, "transfer_from": checkpoint}),
              trial("k4", model_config={"method": "moore", "num_experts": 4}),
              trial("cos", cosine_loss_coeff=0.5, model_config={"method": "moe", "num_experts": 3}),
              trial("pcgrad_bf16", pcgrad=True, learner_precision="bf16", model_config={"method": "mtppo", "num_experts": 3})]
    labels = method_labels(trials)
    assert labels == {Path("scratch"): "moore/multi+num_experts=3", Path("scratch1"): "moore/multi+num_experts=3",
                      Path("transfer"): "moore/multi+transfer(mt5-base)+num_experts=3", Path("k4"): "moore/multi+num_experts=4",
                      Path("cos"): "moe/multi+cos(0.5)+num_experts=3", Path("pcgrad_bf16"): "single_expert/multi+pcgrad+bf16"}
    # a setting that only some trials name shows as unset in the others; equal settings stay out of the label
    labels = method_labels([trial("a", lr=1e-4, model_config={"method": "moe", "num_experts": 2}), trial("b", model_config={"method": "moe"})])
    assert labels == {Path("a"): "moe/multi+lr=0.0001", Path("b"): "moe/multi+lr=unset"}
    # a one-expert network ignores num_experts: the MT10 pair differs in the task id input, not in experts
    labels = method_labels([trial("moore", model_config={"method": "moore", "num_experts": 4}),
                            trial("mtsac", model_config={"method": "single_expert", "heads": "single", "task_id_in_input": True})])
    assert labels == {Path("moore"): "moore/multi+task_id_in_input=false", Path("mtsac"): "single_expert/single+task_id_in_input=true"}


def test_transfer_sweep_report_keeps_transfer_and_scratch_apart(transfer_sweep):  # conftest.py's sweep
    results = transfer_sweep.results
    report(str(results), "--out", str(results.parent / "report"), cwd=results.parent)
    summary = (results.parent / "report" / "summary.md").read_text()
    novel = summary.split("## minigrid/MT5-novel")[1]
    assert {m: cells[0] for m, cells in table_rows(novel).items()} == {"moore/multi": "3", "moore/multi+transfer(mt3-comparison)": "3"}
    assert list(table_rows(novel, "| P(X > Y) |")) == ["moore/multi > moore/multi+transfer(mt3-comparison)"]
    assert "- minigrid/MT5-novel moore/multi+transfer(mt3-comparison): 3 seed(s): " in summary
    assert list(table_rows(summary.split("## minigrid/MT3")[1])) == ["moore/multi"]


def test_transfer_methods_are_compared_with_moore_and_with_themselves_from_scratch():
    from rllib_moore.analysis.claims import compared_pairs

    methods = ["moe/multi", "moe/multi+transfer(mt3-comparison)", "moore/multi", "moore/multi+transfer(mt3-comparison)"]
    assert compared_pairs(methods) == [
        ("moore/multi", "moe/multi"), ("moore/multi", "moe/multi+transfer(mt3-comparison)"),
        ("moore/multi", "moore/multi+transfer(mt3-comparison)"),
        ("moore/multi+transfer(mt3-comparison)", "moe/multi"),
        ("moore/multi+transfer(mt3-comparison)", "moe/multi+transfer(mt3-comparison)"),
        ("moe/multi+transfer(mt3-comparison)", "moe/multi")]  # Transfer-MOE against MOE: the transfer's gain
    # without its from-scratch run a transfer method is compared with MOORE only
    assert compared_pairs(["moore/multi", "moe/multi+transfer(b)"]) == [("moore/multi", "moe/multi+transfer(b)")]


def test_single_task_runs_are_grouped_by_their_task():
    from rllib_moore.analysis.results import Trial, group_trials

    def trial(seed: int, tasks: list[str] | None) -> Trial:
        config = {"env": "minigrid/MT7", "seed": seed, "model_config": {"method": "mtppo", "heads": "multi"}}
        if tasks:
            config["env_config"] = {"tasks": tasks}
        return Trial(Path(f"trial_{seed}_{tasks}"), config, [])

    trials = [trial(s, [t]) for s in (0, 1) for t in ("MiniGrid-LavaGapS7-v0", "MiniGrid-MemoryS11-v0")]
    groups = group_trials(trials + [trial(0, None)])
    assert list(groups) == ["minigrid/MT7", "minigrid/MT7 [LavaGapS7]", "minigrid/MT7 [MemoryS11]"]
    assert [len(g["single_expert/multi"]) for g in groups.values()] == [1, 2, 2]


def table(summary: str, header: str) -> list[list[str]]:
    """The cells of every row of the summary's table that starts with `header`."""
    lines = summary.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def test_robustness_rows_are_the_windows_and_holms_test_of_each_pair(moore_report):
    """No final_evaluation.json here (evaluation after each iteration's update): `final` is the last
    evaluation, the 384 column; every window of 5 or more is both evaluations, the `last 10` column."""
    summary = (moore_report / "summary.md").read_text()
    assert "Final evaluations: 0 of the 4 trials have `final_evaluation.json`." in summary
    [improvement] = table_rows(summary, "| P(X > Y) |").values()
    [row] = table(summary, "| P(X > Y) | final | last 5 | last 10 | last 20 | last 10, Holm | status |")
    assert row[0] == "moore/multi > moe/multi"
    cells = [cell.rpartition(": ") for cell in row[1:5]]
    assert cells[0][0] == improvement[2] and all(c[0] == improvement[3] for c in cells[1:])  # 384, last 10
    assert row[5].startswith(f"{improvement[3]} at 95.0% (m = 1): ")  # one baseline: Holm is the 95% CI itself
    statuses = [c[2] for c in cells] + [row[5].rpartition(": ")[2]]
    assert set(statuses) <= {"supported", "consistent", "not supported"}
    weakest = min(statuses, key=("not supported", "consistent", "supported").index)
    assert row[6] == weakest
    robustness = json.loads((moore_report / "aggregates.json").read_text())["task_sets"]["minigrid/MT3"]["robustness"]
    assert robustness["moore/multi > moe/multi"]["status"] == weakest
    assert list(robustness["moore/multi > moe/multi"]["windows"]) == ["final", "last 5", "last 10", "last 20"]


def test_seed_table_is_the_score_matrix_of_the_last_column(sweep, moore_report):
    rows = table((moore_report / "summary.md").read_text(), "| method | seed | LavaGapS7 |")
    assert [(r[0], r[1]) for r in rows] == [(f"{m}/multi", s) for m in ("moe", "moore") for s in ("0", "1")]
    for method in ("moe", "moore"):
        expected = expected_scores(sweep, method, None)  # seeds 0, 1: the mean of their evaluations
        cells = np.array([[float(c) for c in r[2:]] for r in rows if r[0] == f"{method}/multi"])
        assert cells[:, :3] == pytest.approx(expected, abs=6e-4) and cells[:, 3] == pytest.approx(expected.mean(1), abs=6e-4)


def test_windows_end_with_the_final_evaluation_and_claims_need_every_one():
    from rllib_moore.analysis.claims import TaskSetResults, task_set_statistics
    from rllib_moore.analysis.results import RETURN_KEY, X_KEY, Trial

    def trial(seed: int, values: list[float]) -> Trial:  # the last value: its final_evaluation.json's
        rows = [{X_KEY: 100 * i, RETURN_KEY: v} for i, v in enumerate(values)]
        return Trial(Path(f"seed{seed}"), {"env": "minigrid/MT3", "seed": seed}, rows, final_evaluation=True)

    # MOORE above MOE in every window but the final evaluation, where it is below
    moore = [trial(s, [0.8] * 20 + [0.0]) for s in range(4)]
    moe = [trial(s, [0.1] * 20 + [0.5]) for s in range(4)]
    part = TaskSetResults(env="minigrid/MT3", metric=RETURN_KEY, methods={"moe/multi": moe, "moore/multi": moore},
                          marks=[2000], per_task={})
    stats = task_set_statistics(part, Bootstrap(reps=50))
    pair = ("moore/multi", "moe/multi")
    means = {title: stats.aggregates[title]["moore/multi"]["mean"].point for title in ("final", "last 5", "last 20")}
    assert means == pytest.approx({"final": 0.0, "last 5": 0.8 * 4 / 5, "last 20": 0.8 * 19 / 20})
    assert [stats.status(t, pair) for t in ("final", "last 5", "last 10", "last 20")] == [
        "not supported", "supported", "supported", "supported"]
    assert stats.holm[pair].holds and stats.holm_status(pair) == "supported"
    assert stats.robust_status(pair) == "not supported"  # the weakest


def test_holm_step_down_tests_the_ith_pair_at_1_minus_alpha_over_m_minus_i_plus_1():
    from rllib_moore.analysis.claims import holm_step_down
    from rllib_moore.analysis.statistics import Interval

    def test_of(lows: dict[str, tuple[float, ...]]):
        """Each pair's CI low end at 1 - 0.05/m, ..., 1 - 0.05 (its upper end 0.9)."""
        def test(pair, confidence):
            levels = [round(1 - 0.05 / k, 6) for k in range(len(lows), 0, -1)]
            return Interval(0.7, lows[pair][levels.index(round(confidence, 6))], 0.9, (5, 5))
        return test

    # A above 0.5 at 97.5%, B at 95% only: both hold (A at step 1, B at step 2)
    tests = holm_step_down(["A", "B"], test_of({"A": (0.52, 0.55), "B": (0.48, 0.51)}))
    assert {p: (t.holds, t.confidence) for p, t in tests.items()} == {"A": (True, 0.975), "B": (True, 0.95)}
    # neither above at 97.5%: step 1 stops, B's 95% CI above 0.5 does not count
    tests = holm_step_down(["A", "B"], test_of({"A": (0.49, 0.55), "B": (0.48, 0.51)}))
    assert {p: (t.holds, t.confidence, t.interval.low) for p, t in tests.items()} == {
        "A": (False, 0.975, 0.49), "B": (False, 0.975, 0.48)}
    # m = 3: A holds at 1 - 0.05/3, step 2 (97.5%) finds only A: B and C fail there
    tests = holm_step_down(["A", "B", "C"], test_of({"A": (0.6, 0.6, 0.6), "B": (0.4, 0.45, 0.55), "C": (0.4, 0.4, 0.4)}))
    assert {p: (t.holds, t.confidence, t.num_pairs) for p, t in tests.items()} == {
        "A": (True, pytest.approx(1 - 0.05 / 3), 3), "B": (False, 0.975, 3), "C": (False, 0.975, 3)}


def test_starts_are_listed_per_trial(moore_report):
    from rllib_moore.analysis.claims import TaskSetResults
    from rllib_moore.analysis.report import start_lines
    from rllib_moore.analysis.results import Trial

    rows = table((moore_report / "summary.md").read_text(), "| task set | method | seed | starts |")
    assert len(rows) == 4 and all(r[3] == "1" and r[5] == "1" for r in rows), rows  # each trial started once
    assert all(re.fullmatch(rf"\S+ \({git_commit()['commit'][:7]}\)", r[4]) for r in rows), rows
    # a trial resumed after iteration 10's checkpoint (two records), one begun again from iteration 1
    def rows_from(*starts: int) -> list[dict]:
        return [{"training_iteration": i, "iterations_since_restore": i - max(s for s in starts if s <= i) + 1}
                for i in range(1, 21)]

    record = {"recorded_at": "2026-12-20T10:00:00+00:00", "git": {"commit": "a" * 40}}
    resumed = Trial(Path("r"), {"seed": 0}, rows_from(1, 11), [record, {**record, "git": {"commit": "b" * 40}}])
    again = Trial(Path("a"), {"seed": 1}, rows_from(1), [record, record])
    part = TaskSetResults(env="minigrid/MT3", metric="m", methods={"moore/multi": [again, resumed]}, marks=[], per_task={})
    lines = start_lines([part])
    assert lines[-2:] == [
        "| minigrid/MT3 | moore/multi | 0 | 2 | 2026-12-20T10:00:00+00:00 (aaaaaaa), 2026-12-20T10:00:00+00:00 (bbbbbbb) | 1, 11 |",
        "| minigrid/MT3 | moore/multi | 1 | 2 | 2026-12-20T10:00:00+00:00 (aaaaaaa), 2026-12-20T10:00:00+00:00 (aaaaaaa) | 1 |"]


def test_a_run_that_has_not_reached_a_mark_is_left_out_of_its_cell():
    from rllib_moore.analysis.claims import TaskSetResults, task_set_statistics
    from rllib_moore.analysis.report import aggregate_table
    from rllib_moore.analysis.results import RETURN_KEY, X_KEY, Trial

    def trial(seed: int, values: list[float]) -> Trial:
        rows = [{X_KEY: 100 * (i + 1), RETURN_KEY: v} for i, v in enumerate(values)]
        return Trial(Path(f"seed{seed}"), {"env": "minigrid/MT3", "seed": seed}, rows)

    done, running = trial(0, [0.1, 0.2, 0.3, 0.4]), trial(1, [0.3, 0.4])  # to 400 and 200 env steps
    part = TaskSetResults(env="minigrid/MT3", metric=RETURN_KEY, methods={"moore/multi": [done, running]},
                          marks=[200, 400], per_task={})
    row = aggregate_table(part, task_set_statistics(part, Bootstrap(reps=50)), "mean")[2]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:2] == ["moore/multi", "2"] and interval(cells[2])[0] == pytest.approx(0.3)  # at 200 both runs count
    assert cells[3] == "0.400 [0.400, 0.400] (n=1)" and cells[4] == "0.250 [0.250, 0.250] (n=1)"  # at 400 and over the last 10 only the finished one


def test_code_versions_list_every_start_of_every_trial():
    from rllib_moore.analysis.claims import TaskSetResults
    from rllib_moore.analysis.report import code_versions
    from rllib_moore.analysis.results import Trial

    def start(commit: str, dirty: bool = False, torch_version: str = "2.13.0+cpu") -> dict:
        return {"git": {"commit": commit * 40, "dirty": dirty}, "packages": {"torch": torch_version, "metaworld": None},
                "python": "3.11.7"}

    resumed = Trial(Path("s0"), {"seed": 0}, [], [start("a"), start("b", dirty=True), start("b", dirty=True)])
    others = [Trial(Path("s1"), {"seed": 1}, [], [start("a")]), Trial(Path("s2"), {"seed": 2}, [], [])]
    part = TaskSetResults(env="minigrid/MT3", metric="m", methods={"moore/multi": [resumed, *others]}, marks=[], per_task={})
    assert code_versions([part]) == {
        "aaaaaaa; torch 2.13.0+cpu; Python 3.11.7": {"minigrid/MT3 moore/multi": [0, 1]},
        "bbbbbbb with uncommitted changes; torch 2.13.0+cpu; Python 3.11.7": {"minigrid/MT3 moore/multi": [0]},
        "no provenance.json": {"minigrid/MT3 moore/multi": [2]},
    }


def test_a_code_version_names_the_machine_where_the_record_has_it():
    from rllib_moore.analysis.report import code_version

    record = {"git": None, "packages": {"torch": "2.13.0+cpu"}, "python": "3.11.7"}
    assert code_version(record) == "no git checkout; torch 2.13.0+cpu; Python 3.11.7"  # an older record
    assert code_version({**record, "machine": {"cpu": "AMD EPYC", "cores": 2}}) == (
        "no git checkout; torch 2.13.0+cpu; Python 3.11.7; AMD EPYC, 2 cores")  # before the ISA was recorded
    assert code_version({**record, "machine": {"cpu": "AMD EPYC", "isa": "AVX512", "cores": 2}}) == (
        "no git checkout; torch 2.13.0+cpu; Python 3.11.7; AMD EPYC (AVX512), 2 cores")


def test_a_report_of_runs_short_of_every_mark_is_written(sweep, tmp_path):
    """Runs still going (every mark beyond their end): the tables say so, the figures are still drawn."""
    out = tmp_path / "early"
    report(str(sweep), "--out", str(out), "--marks", "100000000,200000000", "--title", "MT3 so far", cwd=tmp_path)
    assert (out / "summary.md").read_text().startswith("# MT3 so far\n")
    rows = table_rows((out / "summary.md").read_text())
    assert rows and all(cells[1:] == ["—", "—", "—"] for cells in rows.values()), rows
    assert (out / "performance_profiles.png").stat().st_size > 0


def test_report_without_rliable_names_the_report_extra(tmp_path):
    """rliable is the `report` extra: without it `rllib report` exits 2 with one line saying what to install."""
    shadow = tmp_path / "no_rliable"
    shadow.mkdir()
    (shadow / "rliable.py").write_text("raise ImportError('rliable is not installed')\n")
    env = {**os.environ, "PYTHONPATH": f"{shadow}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run([RLLIB, "report", str(tmp_path)], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert 'pip install -c constraints.txt -e ".[report]"' in out.stderr
    assert not (tmp_path / "report").exists()
