"""The `rllib` console script: a real one-iteration run, `rllib evaluate`, and bad input."""

from __future__ import annotations

import json
import shutil

import pytest

from rllib_moore.cli import LOCK_SUFFIX

from console import MT3, ROOT, rllib, rllib_main


# The options of the trained fixture's run, which a --resume of it must repeat.
TRAINED_OPTIONS = ("--local-mode", "--stop", '{"training_iteration": 1}', "--checkpoint-at-end", "--ray-num-cpus", "2")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """One real iteration of the MT3 tuned example, sampling in the driver, checkpointed."""
    work = tmp_path_factory.mktemp("train")
    out = rllib("train", "file", str(MT3), *TRAINED_OPTIONS, "--storage-path", str(work / "results"), cwd=work)
    assert out.returncode == 0, out.stderr[-3000:]
    checkpoints = sorted((work / "results").glob("minigrid-mt3-moore/*/checkpoint_*"))
    assert checkpoints, out.stdout[-2000:]
    return {"work": work, "stdout": out.stdout, "checkpoint": checkpoints[-1]}


def test_a_trial_records_its_provenance(trained):
    """The real run writes provenance.json beside result.json: one record, of this checkout."""
    import subprocess

    from rllib_moore.provenance import PACKAGES, PROVENANCE_FILE, git_commit, machine, package_versions

    trial = trained["checkpoint"].parent
    (record,) = json.loads((trial / PROVENANCE_FILE).read_text())
    assert record["packages"] == package_versions() and set(record["packages"]) == set(PACKAGES)
    assert record["machine"] == machine()
    assert record["git"] == git_commit()  # the trial's process runs the same checkout
    assert record["learner_precision"] == "fp32"  # what the learner ran (MTPPO's default)
    if (ROOT / ".git").exists() and shutil.which("git"):
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        assert record["git"]["commit"] == head.stdout.strip()
    # The results themselves are unchanged: no provenance columns in progress.csv.
    assert "provenance" not in (trial / "progress.csv").read_text().splitlines()[0]


def test_train_file_runs_one_iteration(trained):
    trial_dir = trained["checkpoint"].parent
    result = json.loads((trial_dir / "result.json").read_text().splitlines()[-1])
    assert result["training_iteration"] == 1
    assert result["num_env_steps_sampled_lifetime"] == 6000  # 2000 vector steps x 3 tasks
    ev = result["evaluation"]["env_runners"]
    assert set(ev["per_task"]) == {"LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"}
    assert ev["num_episodes"] == 48  # 16 per task
    per_task = [v["episode_return_mean"] for v in ev["per_task"].values()]
    assert ev["episode_return_mean"] == pytest.approx(sum(per_task) / 3)
    assert "it 1 | 6000 steps | eval return" in trained["stdout"]  # per-task progress line
    assert list(trial_dir.glob("events.out.tfevents.*")), "no TensorBoard file"
    learner = result["learners"]["default_policy"]
    assert all(abs(learner[k]) < 1e6 for k in ("policy_loss", "vf_loss", "entropy"))


def test_evaluate_checkpoint(trained):
    out = rllib("evaluate", str(trained["checkpoint"]), "--episodes", "2", "--json", cwd=trained["work"])
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads(out.stdout[out.stdout.index("{"):])
    assert results["num_episodes"] == 6
    assert set(results["per_task"]) == {"LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"}


@pytest.mark.parametrize("damaged", ["learner_group/learner/rl_module/default_policy/module_state.pkl", "class_and_ctor_args.pkl"])
def test_evaluate_and_transfer_of_a_damaged_checkpoint_name_the_file_and_the_previous_checkpoint(trained, tmp_path, damaged):
    """A checkpoint file cut in half (a full disk, a copy that stopped): one line naming it and the
    trial's previous checkpoint, exit 2, for `rllib evaluate` and for transfer's loader; the
    previous checkpoint still evaluates."""
    from rllib_moore.modules.transfer import load_saved_module

    trial = tmp_path / "trial"
    previous, latest = trial / "checkpoint_000000", trial / "checkpoint_000001"
    for copy in (previous, latest):
        shutil.copytree(trained["checkpoint"], copy)
    file = latest / damaged
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    out = rllib("evaluate", str(latest), "--episodes", "1", cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    (line,) = [line for line in out.stderr.splitlines() if line.startswith("rllib:")]  # no traceback
    assert "Traceback" not in out.stderr and out.stderr.strip().endswith(line)
    assert line.startswith(f"rllib: error: checkpoint file {file} is damaged (") and line.endswith(
        f"use the trial's previous checkpoint, {previous}"), line
    if damaged.startswith("learner_group"):
        with pytest.raises(ValueError, match=f"transfer_from: checkpoint file {file} is damaged .*; use the trial's previous checkpoint"):
            load_saved_module(latest)
    assert rllib("evaluate", str(previous), "--episodes", "1", cwd=tmp_path).returncode == 0


@pytest.fixture
def read_only_dir(tmp_path):
    """A real read-only file system (a tmpfs mounted ro): root may write anywhere else."""
    import subprocess

    mount = tmp_path / "ro"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("needs to mount a tmpfs (root in a container that allows it)")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


def test_a_read_only_storage_path_is_refused_before_ray_starts(read_only_dir, tmp_path):
    out = rllib("train", "file", str(MT3), "--local-mode", "--storage-path", str(read_only_dir / "results"), cwd=tmp_path, timeout=60)
    assert out.returncode == 2, out.stderr[-2000:]
    (line,) = out.stderr.strip().splitlines()
    assert line == (f"rllib: error: cannot write in {read_only_dir / 'results'} (Read-only file system); "
                    f"pass a --storage-path you can write to"), line
    assert "Started a local Ray instance" not in out.stdout + out.stderr


def test_existing_results_are_not_overwritten(trained):
    results = trained["work"] / "results"
    before = sorted(p.name for p in results.rglob("*"))
    out = rllib("train", "file", str(MT3), "--local-mode", "--storage-path", str(results), cwd=trained["work"])
    assert out.returncode == 2
    assert "already exists" in out.stderr and "--resume" in out.stderr
    assert sorted(p.name for p in results.rglob("*")) == before


def test_resume_a_finished_experiment_reruns_nothing(trained):
    results = trained["work"] / "results"
    trials = sorted(p.name for p in (results / "minigrid-mt3-moore").iterdir() if p.is_dir())
    result_file = trained["checkpoint"].parent / "result.json"
    lines_before = result_file.read_text().count("\n")
    out = rllib("train", "file", str(MT3), *TRAINED_OPTIONS, "--resume", "--storage-path", str(results), cwd=trained["work"])
    assert out.returncode == 0, out.stderr[-3000:]
    assert sorted(p.name for p in (results / "minigrid-mt3-moore").iterdir() if p.is_dir()) == trials
    assert result_file.read_text().count("\n") == lines_before  # the finished trial did not run again


def test_resume_refuses_options_that_tune_would_ignore(trained):
    """A resumed experiment keeps its first start's stop, configs and checkpointing: a --resume that
    changes one is an error that names it, not a run that silently goes on without it."""
    results = trained["work"] / "results"
    before = sorted((p.name, p.stat().st_mtime_ns) for p in results.rglob("*") if not p.name.endswith(LOCK_SUFFIX))  # each run's PID
    longer = [a.replace('"training_iteration": 1', '"training_iteration": 3') for a in TRAINED_OPTIONS]
    for options, message in ((longer, "stop.training_iteration = 1, this command gives 3"),
                             ([*TRAINED_OPTIONS, "--config", '{"seed": 5}'], "config.seed = 0, this command gives 5")):
        out = rllib("train", "file", str(MT3), *options, "--resume", "--storage-path", str(results), cwd=trained["work"])
        assert out.returncode == 2, out.stderr[-2000:]
        assert f"--resume: experiment 'minigrid-mt3-moore' started with {message}" in out.stderr, out.stderr[-2000:]
    assert sorted((p.name, p.stat().st_mtime_ns) for p in results.rglob("*") if not p.name.endswith(LOCK_SUFFIX)) == before


# The file-level errors; every setting's error is tests/test_spec.py's (in-process, and seven of
# them through this command).
BAD_YAML = {
    "missing.yaml": (None, "does not exist"),
    "syntax.yaml": ("exp:\n  run: MTPPO\n  env: [minigrid/MT3\n", "is not valid YAML"),
    "notamapping.yaml": ("- a\n- b\n", "must map experiment names"),
    "method.yaml": ("exp:\n  run: MTPPO\n  env: minigrid/MT3\n  config:\n    model_config: {method: moorr}\n",
                    "config.model_config.method: 'moorr' is invalid; did you mean 'moore'?"),
    "latin1.yaml": ("exp:\n  run: MTPPO  # caf\u00e9\n  env: minigrid/MT3\n".encode("latin-1"),
                    "'latin1.yaml' is not UTF-8 text (byte 0xe9 at line 2); save it as UTF-8"),
    "experiment_twice.yaml": ("exp:\n  run: MTPPO\n  env: minigrid/MT3\nexp:\n  run: MTPPO\n  env: minigrid/MT5\n",
                              "'experiment_twice.yaml' names experiment 'exp' twice (lines 1 and 4: only the last would run); "
                              "give each experiment its own name"),
    "key_twice.yaml": ("exp:\n  run: MTPPO\n  env: minigrid/MT3\n  config:\n    model_config: {method: moore, method: moe}\n",
                       "'key_twice.yaml' gives exp.config.model_config the key 'method' twice (line 5: only the last would "
                       "count); keep one of them"),
    "task_twice.yaml": ("exp:\n  run: MTPPO\n  env: custom\n  config:\n    env_config:\n      tasks: [MiniGrid-Empty-5x5-v0, "
                        "MiniGrid-DoorKey-5x5-v0, MiniGrid-Empty-5x5-v0]\n",
                        "experiment 'exp': env_config.tasks: task 'MiniGrid-Empty-5x5-v0' is listed twice (items 0 and 2); "
                        "list each task once"),
}
# Run through the `rllib` command itself (the others through its main(), console.py's rllib_main).
THROUGH_THE_COMMAND = ("method.yaml", "latin1.yaml", "experiment_twice.yaml")


@pytest.mark.parametrize("name", sorted(BAD_YAML))
def test_bad_experiment_file(tmp_path, name):
    text, message = BAD_YAML[name]
    if text is not None:
        (tmp_path / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    args = ("train", "file", name, "--storage-path", str(tmp_path / "results"))
    out = rllib(*args, cwd=tmp_path, timeout=120) if name in THROUGH_THE_COMMAND else rllib_main(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rllib: error:"), out.stderr
    assert message in lines[0]
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "file", str(MT3), "--stop", "{not json"], "is not a JSON object"),
        (["train", "file", str(MT3), "--resume"], "no experiment of this file ('minigrid-mt3-moore')"),
        (["evaluate", "no/such/checkpoint"], "does not exist"),
        (["evaluate", str(ROOT / "tuned_examples")], "is not an RLlib algorithm checkpoint"),
        (["evaluate", str(ROOT), "--episodes", "0"], "--episodes 0 is invalid"),
        (["train", "file", str(MT3), "--num-seeds", "0"], "--num-seeds 0 is invalid"),
        (["train", "file", str(MT3), "--config", "[1]"], "--config '[1]' is not a JSON object"),
        (["train", "file", str(MT3), "--config", '{"num_learners": 2}', "--ray-num-cpus", "2"],
         "a trial needs 4 CPUs (main process, env runners, learners) but the local Ray instance has 2"),
        (["train", "file", str(MT3), "--experiments", "mt3"], "--experiments: unknown experiment 'mt3' (valid: minigrid-mt3-moore)"),
    ],
)
def test_bad_command_line(tmp_path, args, message):
    # All are refused before Ray starts: through main() (console.py's rllib_main), but the first of
    # each command through the `rllib` command itself.
    args = [*args, "--storage-path", str(tmp_path / "r")] if args[0] == "train" else list(args)
    through_the_command = "{not json" in args or "no/such/checkpoint" in args
    out = rllib(*args, cwd=tmp_path, timeout=120) if through_the_command else rllib_main(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr


def test_list(tmp_path):
    out = rllib("list", cwd=tmp_path, timeout=120)
    assert out.returncode == 0
    for word in ("minigrid/MT3", "minigrid/MT5", "minigrid/MT7", "metaworld/MT10-rand", "metaworld/MT50-rand",
                 "LavaGapS7", "pick-place", "(50 tasks)", "moore", "moe", "single_expert", "MTPPO"):
        assert word in out.stdout


def test_a_reader_that_stops_early_ends_rllib_list_quietly(capsys):
    """`rllib list | head`: the closed pipe ends the command with status 1 and no traceback."""
    import contextlib
    import os

    from rllib_moore.cli import main

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has gone
    with open(write_end, "w") as closed_pipe, contextlib.redirect_stdout(closed_pipe):
        code = main(["list"])
    assert code == 1 and capsys.readouterr().err == ""

