"""Issue 22: a resumed run is the same run. N iterations straight give the same weights, to the
last bit, as N/2, a checkpoint, a restore and N/2 more: through the Python API (MTPPO on MT3,
MTSAC on MT10 with reset_envs_each_iteration, the rule for the MuJoCo envs a checkpoint cannot
save) and through `rllib train file` with Ctrl-C (MTPPO) or SIGKILL in the middle of a
checkpoint's replay write (MTSAC) and `--resume`; SIGTERM and SIGHUP as Ctrl-C, and one run at a
time per experiment (issue 41). Also: the package's own checkpoint file (the replay) is written
atomically and loads with weights_only=True, and the sub-env states."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from ray.rllib.algorithms.algorithm import Algorithm

from console import cli_env, session_states, signal_session
from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.algorithms.mtsac import REPLAY_STATE_FILE, load_replay_file, save_atomically
from rllib_moore.algorithms.replay import TaskBalancedReplay
from rllib_moore.algorithms.run_state import BetweenEpisodesPickler, env_state, restore_env
from rllib_moore.checkpoints import load_policy
from rllib_moore.cli import lock_file
from rllib_moore.envs import get_task_set

TESTS = Path(__file__).resolve().parent
RLLIB = shutil.which("rllib") or str(Path(sys.executable).with_name("rllib"))
PROGRESS = re.compile(r"_(\d{5}) \| it (\d+) \| (\d+) steps")


def _weights(module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _learner_weights(algo) -> dict[str, torch.Tensor]:
    """The learner's module weights (the first learner's, where they run in processes of their own)."""
    return {k: torch.as_tensor(v).clone() for k, v in algo.learner_group.get_weights()["default_policy"].items()}


def _assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    different = {k: float((a[k] - b[k]).abs().max()) for k in a if not torch.equal(a[k], b[k])}
    assert not different, f"weights differ (max |diff| per tensor): {different}"


# ---------------------------------------------------------------------------------------
# The pieces: sub-envs and the replay file.


def _roll(env, actions) -> list:
    """(obs, reward) of every step of `actions`, resetting (unseeded) when an episode ends."""
    out = []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        out.append((obs["obs"].copy(), reward))
        if terminated or truncated:
            out.append((env.reset()[0]["obs"].copy(), 0.0))
    return out


def test_minigrid_sub_env_continues_exactly_from_its_saved_state():
    rng = np.random.default_rng(0)
    env = get_task_set("minigrid/MT3").make(2)  # MemoryS11
    env.reset(seed=3)
    _roll(env, rng.integers(7, size=40))  # mid-episode, after resets
    copy = restore_env(env_state(env))
    actions = rng.integers(7, size=300)
    for (o1, r1), (o2, r2) in zip(_roll(env, actions), _roll(copy, actions), strict=True):
        assert np.array_equal(o1, o2) and r1 == r2


def test_metaworld_env_is_not_saved_mid_episode_but_exactly_between_episodes():
    rng = np.random.default_rng(0)
    env = get_task_set("metaworld/MT10-rand").make(2)
    env.reset(seed=3)
    assert env_state(env) is None  # MuJoCo: the rule covers it (reset_envs_each_iteration)
    for _ in range(150):  # to the 150-step horizon
        *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4))
        if terminated or truncated:
            break
    blob = BetweenEpisodesPickler.dumps(env)
    assert len(blob) < 1_000_000  # without the 44 MB MjModel / MjData
    copy = restore_env(blob)
    first = env.reset()[0]["obs"], copy.reset()[0]["obs"]
    assert np.array_equal(*first)
    actions = rng.uniform(-1, 1, (200, 4))
    for (o1, r1), (o2, r2) in zip(_roll(env, actions), _roll(copy, actions), strict=True):
        assert np.array_equal(o1, o2) and r1 == r2


def _filled_replay(n: int) -> TaskBalancedReplay:
    """A 2-task replay (capacity 50) holding n random transitions of each task."""
    replay = TaskBalancedReplay(2, 50, obs_dim=3, act_dim=1, seed=0)
    replay.add(np.repeat([0, 1], n), obs=np.random.rand(2 * n, 3), actions=np.random.rand(2 * n, 1),
               rewards=np.random.rand(2 * n), new_obs=np.random.rand(2 * n, 3), terminateds=np.zeros(2 * n))
    return replay


def _assert_restores_to_the_same_draws(replay: TaskBalancedReplay, state: dict) -> None:
    """A fresh replay given `state` draws the same samples as `replay` from here on."""
    restored = TaskBalancedReplay(2, 50, obs_dim=3, act_dim=1, seed=1)
    restored.set_state(state)
    ours, theirs = replay.sample(5, num_batches=2), restored.sample(5, num_batches=2)
    for key, value in ours.items():
        assert torch.equal(value, theirs[key]), key


def test_replay_file_is_atomic_loads_weights_only_and_a_cut_file_fails_clearly(tmp_path):
    n = 30
    replay = _filled_replay(n)
    replay.sample(4)  # the generator moves on
    file = tmp_path / REPLAY_STATE_FILE
    save_atomically({"replay": replay.get_state(), "steps_per_task": n}, str(file))
    assert sorted(p.name for p in tmp_path.iterdir()) == [REPLAY_STATE_FILE]  # no temporary file left
    state = torch.load(file, weights_only=True)  # tensors and plain containers only
    _assert_restores_to_the_same_draws(replay, state["replay"])
    with pytest.raises(ValueError, match="capacity"):
        TaskBalancedReplay(2, 20, obs_dim=3, act_dim=1).set_state(state["replay"])

    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])  # as a kill in mid-write would leave it
    with pytest.raises(ValueError, match="not a complete replay file"):
        load_replay_file(str(file))


def test_replay_file_of_the_older_numpy_format_restores(tmp_path):
    """Checkpoints written before the replay state became tensors hold numpy arrays (the generator
    state a uint8 one): load_replay_file takes them through torch's allow-list of numpy types."""
    n = 30
    replay = _filled_replay(n)
    state = replay.get_state()
    older = {"size": state["size"].numpy(), "next_index": state["next_index"].numpy(),
             "generator": state["generator"].numpy(),  # uint8
             "storage": {c: v.numpy() for c, v in state["storage"].items()}}
    file = tmp_path / REPLAY_STATE_FILE
    torch.save({"replay": older, "steps_per_task": n}, file)
    loaded = load_replay_file(str(file))
    _assert_restores_to_the_same_draws(replay, loaded["replay"])
    assert loaded["steps_per_task"] == n


# ---------------------------------------------------------------------------------------
# Python API: 1 + save_to_path + 1 against Algorithm.from_checkpoint of that checkpoint + 1.


def _mtppo_config() -> MTPPOConfig:
    return (
        MTPPOConfig()
        .environment("minigrid/MT3")
        .rl_module(model_config={"method": "moore", "num_experts": 2, "heads": "multi"})
        .multitask(steps_per_task=32, minibatch_size_per_task=16, eval_episodes_per_task=1, pcgrad=True)
        .training(num_epochs=2)
        .debugging(seed=0)
    )


def _mtppo_remote_config() -> MTPPOConfig:
    # A remote env runner's sampling state goes into the algorithm's, a remote learner's
    # generators into its own state (without either, the weights differ by 0.007 / 0.002), and
    # so does the remote evaluation env runner's (without it, the evaluations differ).
    # (The runners take no CPU of their own: with one each, the 2-CPU Ray instance has one left for the learner.)
    return (_mtppo_config().env_runners(num_env_runners=1, num_cpus_per_env_runner=0).learners(num_learners=1)
            .evaluation(evaluation_num_env_runners=1))


def _mtsac_config() -> MTSACConfig:
    # Meta-World's MuJoCo envs are not saved mid-episode: the rule makes the continuation exact.
    return (
        MTSACConfig()
        .environment("metaworld/MT10-rand")
        .rl_module(model_config={"method": "moore", "num_experts": 2, "expert_hidden": [64, 64]})
        .multitask(steps_per_iteration=20, batch_size_per_task=8, replay_capacity_per_task=1000,
                   learning_starts_per_task=10, actor_warmup_per_task=15, eval_episodes_per_task=1,
                   eval_envs_per_task=1)
        .update_from_dict({"reset_envs_each_iteration": True})
        .debugging(seed=0)
    )


@pytest.mark.parametrize("make_config", [_mtppo_config, _mtppo_remote_config, _mtsac_config],
                         ids=["mtppo", "mtppo-remote-runners-and-learner", "mtsac"])
def test_resumed_run_is_the_same_run(ray_local, tmp_path, make_config):
    def evaluation(result: dict) -> tuple[float, int]:
        # The steps too: early returns are mostly 0, episode lengths follow every sampled action.
        evaluated = result["evaluation"]["env_runners"]
        return evaluated["episode_return_mean"], evaluated["num_env_steps_sampled"]

    # The run that saved goes straight on; the one restored from its checkpoint must do the same.
    algo = make_config().build_algo()
    try:
        algo.train()
        checkpoint = algo.save_to_path(str(tmp_path / "checkpoint"))
        straight = evaluation(algo.train())
        straight_weights = _learner_weights(algo)
    finally:
        algo.stop()
    algo = Algorithm.from_checkpoint(checkpoint)
    try:
        result = algo.train()
        assert result["training_iteration"] == 2
        resumed, resumed_weights = evaluation(result), _learner_weights(algo)
    finally:
        algo.stop()
    assert resumed == straight  # the evaluation's envs and actions too
    _assert_same_weights(straight_weights, resumed_weights)  # bit for bit: CPU kernels are deterministic


# ---------------------------------------------------------------------------------------
# rllib train file: Ctrl-C, SIGKILL during a checkpoint write, --resume.

# Two trials of the same seed, one after the other: the first, uninterrupted, is the reference of
# the second, stopped and resumed.
SMALL_MT3 = """\
resume-mt3:
  run: MTPPO
  env: minigrid/MT3
  stop: {training_iteration: 4}
  config:
    seed: {grid_search: [0, 0]}
    model_config: {method: moore, num_experts: 2, heads: multi}
    steps_per_task: 32
    minibatch_size_per_task: 16
    num_epochs: 1
    eval_episodes_per_task: 1
    evaluation_parallel_to_training: false
"""
# Two 20,000-d tasks (tests/wide_env.py): iteration i's checkpoint writes i x 100 transitions of
# 160 kB each (48 MB at iteration 3), long enough to be killed in the middle.
WIDE_SAC = """\
resume-wide:
  run: MTSAC
  env: metaworld/MT10-rand
  stop: {training_iteration: 4}
  config:
    seed: {grid_search: [0, 0]}  # trial 00000 runs straight through: the reference of 00001
    env_config: {tasks: ["wide_env:WideObs-v0", "wide_env:WideObs2-v0"]}
    model_config: {method: moore, num_experts: 2, expert_hidden: [16]}
    steps_per_iteration: 50
    learning_starts_per_task: 10
    actor_warmup_per_task: 20
    batch_size_per_task: 8
    replay_capacity_per_task: 1000
    evaluation_interval: null
"""


def _cli_env(tmp_path: Path) -> dict:
    pythonpath = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p)
    (tmp_path / "tmp").mkdir(exist_ok=True)
    # TMPDIR: where Tune's trainables write a checkpoint before it is recorded (the kill test
    # watches it); Ray's own session files stay in /tmp (socket paths have a length limit).
    return {**cli_env(), "PYTHONPATH": pythonpath,
            "TUNE_GLOBAL_CHECKPOINT_S": "2", "TMPDIR": str(tmp_path / "tmp"), "RAY_TMPDIR": "/tmp"}


def _train_args(yaml_file: Path, storage: Path) -> list[str]:
    return [RLLIB, "train", "file", str(yaml_file), "--local-mode", "--checkpoint-freq", "1",
            "--checkpoint-at-end", "--storage-path", str(storage), "--ray-num-cpus", "2"]


def _last_checkpoint_weights(trial_dir: Path) -> dict[str, torch.Tensor]:
    """The module weights of the trial's last checkpoint."""
    last = max(trial_dir.glob("checkpoint_*"), key=lambda p: int(p.name.rsplit("_", 1)[1]))
    return _weights(load_policy(last).module)


def _snapshot(exp_dir: Path) -> dict[str, tuple[str, int]]:
    """What --resume will read: Tune's experiment state, {trial number: (status, iteration
    of its latest recorded checkpoint, 0 if none)}."""
    from ray.tune import ExperimentAnalysis, ResultGrid

    analysis = ExperimentAnalysis(str(exp_dir))
    out = {}
    for trial, result in zip(analysis.trials, ResultGrid(analysis)):
        its = [metrics["training_iteration"] for _, metrics in (result.best_checkpoints or [])]
        out[trial.trial_id.rsplit("_", 1)[1]] = (trial.status, max(its, default=0))
    return out


def _recorded_checkpoint(exp_dir: Path, trial: int = 0) -> int:
    """The iteration of a trial's latest checkpoint in Tune's experiment state (what --resume restores)."""
    return _snapshot(exp_dir)[f"{trial:05d}"][1]


def _recorded_checkpoint_now(exp_dir: Path, trial: int = 0) -> int:
    """_recorded_checkpoint, or 0 while Tune has not written (or is writing) its experiment state."""
    try:
        return _recorded_checkpoint(exp_dir, trial) if list(exp_dir.glob("experiment_state-*.json")) else 0
    except Exception:  # a state file in the middle of being written: read it again later
        return 0


def _kill_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _wait_until_session_stopped(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Returns once every process of proc's session is stopped: SIGSTOP lands asynchronously, and a
    process on the other core can go on writing (and rename its file) for a moment after the signal."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(state in "tTZX" for state in session_states(proc.pid).values()):
            return
        time.sleep(0.001)
    raise AssertionError(f"the run's processes did not stop within {timeout_s} s of SIGSTOP")


def test_ctrl_c_stops_cleanly_says_how_to_resume_and_the_resumed_run_is_the_same(tmp_path):
    yaml_file = tmp_path / "mt3.yaml"
    yaml_file.write_text(SMALL_MT3)
    storage, env = tmp_path / "results", _cli_env(tmp_path)
    exp_dir = storage / "resume-mt3"
    lines = []
    proc = subprocess.Popen(_train_args(yaml_file, storage) + ["--max-concurrent-trials", "1"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        for line in proc.stdout:
            lines.append(line)
            if "_00001 | it 2 | " in line:
                _kill_group(proc, signal.SIGINT)  # Ctrl-C: the terminal signals the whole group
        proc.wait(timeout=120)
    finally:
        signal_session(proc.pid, signal.SIGKILL)
    output = "".join(lines)
    assert proc.returncode == 130, output[-3000:]
    hints = [line for line in lines if line.startswith("rllib: interrupted; resume with: ")]
    assert len(hints) == 1, output[-3000:]
    command = shlex.split(hints[0].split(": ", 2)[2])
    assert command[:3] == ["rllib", "train", "file"] and command[-1] == "--resume"
    finished_result = next(exp_dir.glob("*_00000_*/result.json"))
    finished_lines = finished_result.read_text().splitlines()
    assert len(finished_lines) == 4
    resume_from = _recorded_checkpoint(exp_dir, trial=1)
    assert resume_from >= 1  # iteration 1's checkpoint was recorded before iteration 2 ended

    out = subprocess.run([RLLIB, *command[1:]], cwd="/", env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert finished_result.read_text().splitlines() == finished_lines  # the finished trial did not run again
    progress = PROGRESS.findall(out.stdout)
    assert [(trial, int(it)) for trial, it, _ in progress] == [("00001", it) for it in range(resume_from + 1, 5)]
    result = json.loads(next(exp_dir.glob("*_00001_*/result.json")).read_text().splitlines()[-1])
    assert (result["training_iteration"], result["iterations_since_restore"]) == (4, 4 - resume_from)
    straight, resumed = (_last_checkpoint_weights(next(exp_dir.glob(f"*_{n}_*"))) for n in ("00000", "00001"))
    _assert_same_weights(straight, resumed)


def test_run_killed_while_writing_a_checkpoint_resumes_from_the_last_complete_one(tmp_path):
    """MTSAC, two trials of one seed one after the other; SIGKILL in the middle of the second's
    replay write: --resume continues it from its last recorded checkpoint, replay included, leaves
    the finished trial alone, and it ends with the first's weights, bit for bit."""
    yaml_file = tmp_path / "wide.yaml"
    yaml_file.write_text(WIDE_SAC)
    storage, env = tmp_path / "results", _cli_env(tmp_path)
    exp_dir = storage / "resume-wide"
    args = _train_args(yaml_file, storage) + ["--max-concurrent-trials", "1"]
    with open(tmp_path / "killed.out", "w") as log:
        proc = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        # First a checkpoint of trial 00001 in Tune's experiment state, then its next replay write: kill in it.
        deadline = time.monotonic() + 240
        while not _recorded_checkpoint_now(exp_dir, trial=1):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "killed.out").read_text()[-3000:]
            time.sleep(0.3)
        # Stop the run as soon as a write is seen; if it stopped in the middle of it, kill it there,
        # else (a quiet machine can finish a write before the stop lands) let it go on to the next.
        tried = set()
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "killed.out").read_text()[-3000:]
            partial = [p for p in (tmp_path / "tmp").glob(f"*/{REPLAY_STATE_FILE}.tmp-*") if p not in tried]
            if partial:
                signal_session(proc.pid, signal.SIGSTOP)  # the trial writes in a Ray worker, its own group
                _wait_until_session_stopped(proc)
                if partial[0].exists() and not (partial[0].parent / REPLAY_STATE_FILE).exists():
                    break
                tried.add(partial[0])
                signal_session(proc.pid, signal.SIGCONT)
            time.sleep(0.002)
        signal_session(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        signal_session(proc.pid, signal.SIGKILL)
    killed_in = partial[0].parent
    assert not (killed_in / REPLAY_STATE_FILE).exists()  # the kill came in the middle of the write
    snap = _snapshot(exp_dir)  # the experiment state the kill left behind
    assert snap["00000"] == ("TERMINATED", 4)
    resume_from = snap["00001"][1]
    assert 1 <= resume_from < 4
    finished_result = next(exp_dir.glob("*_00000_*/result.json"))
    finished_lines = finished_result.read_text().splitlines()

    out = subprocess.run(args + ["--resume"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert finished_result.read_text().splitlines() == finished_lines  # the finished trial did not run again
    progress = [(trial, int(it), int(steps)) for trial, it, steps in PROGRESS.findall(out.stdout)]
    assert progress == [("00001", it, it * 100) for it in range(resume_from + 1, 5)]
    last = json.loads(next(exp_dir.glob("*_00001_*/result.json")).read_text().splitlines()[-1])
    assert last["replay_transitions_per_task"] == 4 * 50  # the replay came back with the checkpoint
    assert last["iterations_since_restore"] == 4 - resume_from
    straight, resumed = (_last_checkpoint_weights(next(exp_dir.glob(f"*_{n}_*"))) for n in ("00000", "00001"))
    _assert_same_weights(straight, resumed)


# ---------------------------------------------------------------------------------------
# rllib train file: SIGTERM and SIGHUP as Ctrl-C; one run at a time per experiment.

# SMALL_MT3's first trial alone, four iterations.
ONE_TRIAL = ["--config", '{"seed": 0}']


def _start(yaml_file: Path, storage: Path, env: dict, cwd: Path) -> subprocess.Popen:
    """`rllib train file` of SMALL_MT3's first trial in its own session, its output piped."""
    yaml_file.write_text(SMALL_MT3)
    return subprocess.Popen(_train_args(yaml_file, storage) + ONE_TRIAL, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _read_until(proc: subprocess.Popen, marker: str, lines: list[str]) -> None:
    """Reads proc's output into lines until a line holds marker (AssertionError if it ends first)."""
    for line in proc.stdout:
        lines.append(line)
        if marker in line:
            return
    raise AssertionError("".join(lines)[-3000:])


# Two signals of one kind sent at once may reach Python's handler once: the second is another kind.
@pytest.mark.parametrize("signals, code", [((signal.SIGTERM,), 143), ((signal.SIGHUP, signal.SIGTERM), 129)])
def test_sigterm_and_sighup_stop_as_ctrl_c_does(tmp_path, signals, code):
    """SIGTERM (or SIGHUP) to the rllib process alone, as `kill PID` or Kubernetes sends it: the run
    stops, keeps its recorded checkpoints, prints the resume line and exits 128 + the signal;
    --resume continues. A second signal ends it at once (Tune's last save skipped)."""
    storage, env = tmp_path / "results", _cli_env(tmp_path)
    exp_dir = storage / "resume-mt3"
    proc, lines = _start(tmp_path / "mt3.yaml", storage, env, tmp_path), []
    try:
        _read_until(proc, "_00000 | it 2 | ", lines)
        while not _recorded_checkpoint_now(exp_dir):  # (a second signal skips Tune's last save)
            assert proc.poll() is None, "".join(lines)[-3000:]
            time.sleep(0.1)
        for sig in signals:
            os.kill(proc.pid, sig)
        lines += proc.stdout.readlines()
        proc.wait(timeout=120)
    finally:
        signal_session(proc.pid, signal.SIGKILL)
    output = "".join(lines)
    assert proc.returncode == code, output[-3000:]
    hints = [line for line in lines if line.startswith("rllib: interrupted; resume with: ")]
    assert len(hints) == 1 and "Traceback" not in output and "SIGTERM received" not in output, output[-3000:]
    resume_from = _recorded_checkpoint(exp_dir)
    assert resume_from >= 1
    trial_dir = next(exp_dir.glob("*_00000_*"))
    load_policy(trial_dir / f"checkpoint_{resume_from - 1:06d}")  # the recorded checkpoint is complete
    if len(signals) > 1:
        return  # the resume after a graceful stop is the single signal's
    command = shlex.split(hints[0].split(": ", 2)[2])
    out = subprocess.run([RLLIB, *command[1:]], cwd="/", env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert [(trial, int(it)) for trial, it, _ in PROGRESS.findall(out.stdout)] == [("00000", it) for it in range(resume_from + 1, 5)]


def test_one_run_at_a_time_per_experiment_and_a_killed_runs_lock_does_not_block_its_resume(tmp_path):
    """While a run holds its experiment's lock, a second `rllib train file` of it, --resume or not, is
    refused before it starts Ray, naming the holder's PID, and changes nothing; once the holder is
    killed (SIGKILL: its lock file stays), --resume runs."""
    storage, env = tmp_path / "results", _cli_env(tmp_path)
    exp_dir, yaml_file = storage / "resume-mt3", tmp_path / "mt3.yaml"
    proc, lines = _start(yaml_file, storage, env, tmp_path), []
    try:
        _read_until(proc, "_00000 | it 1 | ", lines)
        signal_session(proc.pid, signal.SIGSTOP)  # the holder stays, and stays at its iteration
        _wait_until_session_stopped(proc)
        before = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in exp_dir.rglob("*"))
        for resume in ([], ["--resume"]):
            out = subprocess.run(_train_args(yaml_file, storage) + ONE_TRIAL + resume, cwd=tmp_path, env=env,
                                 capture_output=True, text=True, timeout=120)
            assert out.returncode == 2, out.stdout[-2000:] + out.stderr[-2000:]
            assert out.stderr.splitlines() == [
                f"rllib: error: experiment 'resume-mt3' in {storage} is being run by another rllib train file (PID {proc.pid}); "
                f"wait for it to end (or stop it and --resume), or pass another --storage-path (nothing was changed)"]
        assert sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in exp_dir.rglob("*")) == before
        signal_session(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        signal_session(proc.pid, signal.SIGKILL)
    assert lock_file(exp_dir).read_text() == f"{proc.pid}\n"  # the killed run's lock file is still there
    out = subprocess.run(_train_args(yaml_file, storage) + ONE_TRIAL + ["--resume"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    last = json.loads(next(exp_dir.glob("*_00000_*/result.json")).read_text().splitlines()[-1])
    assert last["training_iteration"] == 4
