"""`rllib report`: figures, the env-step table and the checkpoint figures of a real 2 x 2 sweep."""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_cli import RLLIB, rllib

from rllib_moore.analysis.report import common_grid, mean_ci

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
COSINE = re.compile(r"Mean \|cosine\| between the 2 expert representations .*: (\S+) \(MOORE")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """The experiment directory of 2 seeds x {moore, moe}, 2 iterations each, checkpointed."""
    work = tmp_path_factory.mktemp("sweep")
    (work / "sweep.yaml").write_text(SWEEP)
    out = rllib("train", "file", "sweep.yaml", "--local-mode", "--checkpoint-at-end", "--max-concurrent-trials", "1",
                "--storage-path", str(work / "results"), "--ray-num-cpus", "2", cwd=work)
    assert out.returncode == 0, out.stderr[-3000:]
    return work / "results" / "sweep"


def checkpoint_of(sweep: Path, method: str) -> Path:
    """The seed-0 trial's checkpoint of a method."""
    return next(sweep.glob(f"*method={method},seed=0_*/checkpoint_*"))


def report(*args: str, cwd: Path, script: str = RLLIB) -> subprocess.CompletedProcess:
    """`rllib report ...` (or `rllib-moore report ...`): the output, checked to succeed."""
    env = {**os.environ, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}
    out = subprocess.run([script, "report", *args], check=False, cwd=cwd, capture_output=True, text=True, timeout=600, env=env)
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


def expected_cell(sweep: Path, method: str, mark: int | None, task: str | None = None) -> tuple[float, float]:
    """(mean, sample std) over seeds of the last evaluation at or before `mark` (None: the mean of
    all of a seed's evaluations, which are fewer than 10), from result.json; of one task if given."""
    values = []
    for params in sweep.glob("*/params.json"):
        trial = params.parent
        if json.loads(params.read_text())["model_config"]["method"] == method:
            rows = [json.loads(line) for line in (trial / "result.json").read_text().splitlines()]
            evals = [r["evaluation"]["env_runners"] for r in rows
                     if mark is None or r["num_env_steps_sampled_lifetime"] <= mark]
            evals = [e["per_task"][task] if task else e for e in evals]
            returns = [e["episode_return_mean"] for e in evals]
            values.append(np.mean(returns) if mark is None else returns[-1])
    assert len(values) == 2
    return float(np.mean(values)), float(np.std(values, ddof=1))


def test_report_writes_curves_and_summary(sweep):
    out = report(str(sweep), cwd=sweep.parent)
    files = sorted(p.name for p in (sweep / "report").iterdir())
    assert files == ["learning_curves.png", "per_task_curves.png", "summary.md"]
    assert all((sweep / "report" / f).read_bytes()[:4] == b"\x89PNG" for f in files[:2])
    summary = (sweep / "report" / "summary.md").read_text()
    assert f"`{METRIC}`" in summary and summary in out.stdout
    rows = table_rows(summary)
    assert set(rows) == {"moore/multi", "moe/multi"}
    assert all(cells[0] == "2" and len(cells) == 1 + 5 + 1 for cells in rows.values())  # 2 seeds, 5 default marks
    # evenly spaced up to 384 steps, and the mean of the last evaluations
    assert "| method | seeds | 77 | 154 | 230 | 307 | 384 | last 10 evaluations |" in summary


def test_table_matches_result_json(sweep, moore_report):
    rows = table_rows((moore_report / "summary.md").read_text())
    assert set(rows) == {"moore/multi", "moe/multi"}
    for label, cells in rows.items():
        assert cells[0] == "2"
        for mark, cell in zip([*MARKS, None], cells[1:], strict=True):
            mean, std = (float(v) for v in cell.split("±"))
            assert (mean, std) == pytest.approx(expected_cell(sweep, label.split("/")[0], mark), abs=6e-4)
    # Per task at the last mark.
    per_task = table_rows((moore_report / "summary.md").read_text(), header="| method | LavaGapS7 |")
    assert set(per_task) == {"moore/multi", "moe/multi"}
    for label, cells in per_task.items():
        for task, cell in zip(("LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"), cells, strict=True):
            mean, std = (float(v) for v in cell.split("±"))
            assert (mean, std) == pytest.approx(expected_cell(sweep, label.split("/")[0], MARKS[-1], task), abs=6e-4)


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


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["no/such/dir"], ["results directory 'no/such/dir' does not exist"]),
        (["empty"], ["'empty' holds no result.json"]),
        (["SWEEP", "--metric", "evaluation/env_runners/success_rate_mean"],
         ["no trial has the metric 'evaluation/env_runners/success_rate_mean'; pass --metric with one of:", METRIC]),
        (["SWEEP", "--marks", "100k"], ["--marks '100k' is not a comma-separated list"]),
        (["SWEEP", "--checkpoint", "no/such/checkpoint"], ["no/such/checkpoint' does not exist"]),
    ],
)
def test_bad_input(sweep, tmp_path, args, fragments):
    (tmp_path / "empty").mkdir()
    args = [str(sweep) if a == "SWEEP" else a for a in args]
    out = rllib("report", *args, "--out", str(tmp_path / "out"), cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rllib: error:"), out.stderr
    assert all(fragment in lines[0] for fragment in fragments), lines[0]
    assert not (tmp_path / "out").exists()


def test_confidence_interval_and_common_grid():
    mean, half = mean_ci(np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]))
    assert mean == pytest.approx([2.0, 3.0])
    assert half == pytest.approx([4.302653 * 2.0 / np.sqrt(3)] * 2)  # t_{0.975,2} * std / sqrt(3)
    assert mean_ci(np.array([[1.0, 2.0]]))[1] == pytest.approx([0.0, 0.0])  # one seed: the line alone
    x, ys = common_grid([(np.array([0.0, 10.0, 20.0]), np.array([0.0, 1.0, 2.0])),
                         (np.array([5.0, 15.0]), np.array([5.0, 15.0]))])
    assert x == pytest.approx([5.0, 10.0, 15.0])  # the union within the range both seeds cover
    assert ys == pytest.approx(np.array([[0.5, 1.0, 1.5], [5.0, 10.0, 15.0]]))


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


def test_a_run_that_has_not_reached_a_mark_is_left_out_of_its_cell():
    from rllib_moore.analysis.report import TaskSetResults, marks_table
    from rllib_moore.analysis.results import RETURN_KEY, X_KEY, Trial

    def trial(seed: int, values: list[float]) -> Trial:
        rows = [{X_KEY: 100 * (i + 1), RETURN_KEY: v} for i, v in enumerate(values)]
        return Trial(Path(f"seed{seed}"), {"env": "minigrid/MT3", "seed": seed}, rows)

    done, running = trial(0, [0.1, 0.2, 0.3, 0.4]), trial(1, [0.3, 0.4])  # to 400 and 200 env steps
    part = TaskSetResults(env="minigrid/MT3", metric=RETURN_KEY, methods={"moore/multi": [done, running]},
                          marks=[200, 400], per_task={})
    row = marks_table(part)[2]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:3] == ["moore/multi", "2", "0.300 ± 0.141"]  # at 200 both runs count
    assert cells[3:] == ["0.400 (n=1)", "0.250 (n=1)"]  # at 400 and over the last 10 only the finished one
