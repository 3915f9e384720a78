"""Multi-task SAC: per-task alpha, task-balanced replay, the critic's action input, target networks,
one update per vector step, and the replay's place in checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

from rllib_moore.algorithms import MTSACConfig
from rllib_moore.algorithms.replay import COLUMNS, TaskBalancedReplay
from rllib_moore.envs import TASK_ID, get_task_set
from rllib_moore.modules import sac_module as out

SMALL = {"learning_starts_per_task": 10, "actor_warmup_per_task": 10, "steps_per_iteration": 20, "batch_size_per_task": 8,
         "eval_episodes_per_task": 1, "replay_capacity_per_task": 500, "seed": 0}


pytestmark = pytest.mark.usefixtures("ray_local")


def small_config(method: str = "moore", **overrides) -> MTSACConfig:
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(
        model_config={"method": method, "num_experts": 2})
    return cfg.update_from_dict({**SMALL, **overrides})


@pytest.fixture(scope="module")
def learner():
    cfg = small_config()
    cfg.validate()
    return cfg.build_learner(env=get_task_set("metaworld/MT10-rand").make(0))


def fake_transitions(num_tasks: int, per_task: int, seed: int = 0) -> dict:
    """per_task transitions of every task; obs[:, 0] holds the task id, obs[:, 1] a counter."""
    rng = np.random.default_rng(seed)
    n = num_tasks * per_task
    task = np.repeat(np.arange(num_tasks), per_task)
    obs = rng.normal(size=(n, 39)).astype(np.float32)
    obs[:, 0], obs[:, 1] = task, np.tile(np.arange(per_task), num_tasks)
    return {"task_id": task, Columns.OBS: obs, Columns.NEXT_OBS: obs + 1, Columns.ACTIONS: rng.uniform(-1, 1, (n, 4)),
            Columns.REWARDS: rng.normal(size=n), Columns.TERMINATEDS: np.zeros(n)}


def as_batch(batch: dict) -> MultiAgentBatch:
    return MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(batch)}, env_steps=len(batch[TASK_ID]))


def update(learner, batch: dict) -> None:
    learner.update(batch=as_batch(batch), minibatch_size=len(batch[TASK_ID]), num_epochs=1)


# -- replay -------------------------------------------------------------------------------------


def test_replay_draws_equal_counts_from_every_task():
    replay = TaskBalancedReplay(num_tasks=4, capacity_per_task=100, obs_dim=39, act_dim=4, seed=0)
    data = fake_transitions(4, 30)
    keep = data["task_id"] != 2
    replay.add(data.pop("task_id")[keep], **{k: v[keep] for k, v in data.items()})
    replay.add(np.full(5, 2), **{k: v[:5] for k, v in fake_transitions(4, 30).items() if k != "task_id"})
    assert replay.size.tolist() == [30, 30, 5, 30]  # task 2 holds fewer, still sampled as often
    batch = replay.sample(per_task=16, num_batches=3)
    assert len(batch[TASK_ID]) == 3 * 4 * 16
    for b in batch[TASK_ID].view(3, 4 * 16):
        assert torch.bincount(b, minlength=4).tolist() == [16] * 4
        assert bool((b[1:] >= b[:-1]).all())  # grouped by task: rows t*16 .. t*16+15
    obs_task = batch[Columns.OBS][:, 0].long()
    is_task_2 = batch[TASK_ID] == 2
    assert torch.equal(obs_task[~is_task_2], batch[TASK_ID][~is_task_2])  # a task's rows are its own data
    assert set(batch[Columns.OBS][is_task_2, 1].tolist()) <= set(range(5))  # only the filled slots
    assert torch.equal(batch[Columns.NEXT_OBS], batch[Columns.OBS] + 1)  # columns stay aligned


def test_replay_ring_keeps_the_newest_and_restores_its_state():
    replay = TaskBalancedReplay(num_tasks=2, capacity_per_task=10, obs_dim=39, act_dim=4, seed=0)
    for chunk in range(3):  # 3 x 7 transitions per task into 10 slots
        data = fake_transitions(2, 7, seed=chunk)
        data[Columns.OBS][:, 1] += 7 * chunk
        replay.add(data.pop("task_id"), **data)
    assert replay.size.tolist() == [10, 10]
    assert sorted(replay.storage[Columns.OBS][0, :, 1].tolist()) == list(range(11, 21))
    copy = TaskBalancedReplay(num_tasks=2, capacity_per_task=10, obs_dim=39, act_dim=4, seed=5)
    copy.set_state(replay.get_state())
    a, b = replay.sample(4, 2), copy.sample(4, 2)
    assert all(torch.equal(a[c], b[c]) for c in COLUMNS)  # same buffers, same random stream


def test_replay_takes_real_episodes_transition_by_transition():
    cfg = small_config().env_runners(num_env_runners=0).evaluation(evaluation_interval=None)
    algo = cfg.build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=10 * 25, explore=True)
        replay = algo.replay
        assert replay.add_episodes(episodes) == 250
        assert replay.size.tolist() == [25] * 10  # sub-env i is task i: equal counts
        for t in range(10):
            stored = replay.storage[Columns.OBS][t, :25]
            assert torch.equal(replay.storage[Columns.NEXT_OBS][t, :24], stored[1:])  # s' of step i = s of i+1
        assert replay.storage[Columns.TERMINATEDS][:, :25].sum() == 0  # the horizon is a truncation
    finally:
        algo.stop()


# -- module and learner ---------------------------------------------------------------------------


def test_critic_sees_the_action(learner):
    module = learner.module[DEFAULT_MODULE_ID]
    obs = torch.randn(6, 39)
    task = torch.arange(6)
    a1, a2 = torch.zeros(6, 4), torch.ones(6, 4) * 0.5
    q1 = module._q(module.critic, obs, a1, task)
    q2 = module._q(module.critic, obs, a2, task)
    assert not torch.allclose(q1, q2)
    action = a1.clone().requires_grad_(True)
    module._q(module.critic_twin, obs, action, task).sum().backward()
    assert action.grad.abs().sum() > 0


def test_actor_loss_does_not_reach_the_critics(learner):
    module = learner.module[DEFAULT_MODULE_ID]
    batch = {k: v for k, v in fake_transitions(10, 4).items()}
    batch = {k: torch.as_tensor(v, dtype=torch.long if k == TASK_ID else torch.float32) for k, v in batch.items()}
    module.zero_grad(set_to_none=True)
    fwd = module.forward_train(batch)
    (-fwd[out.Q_NEW_ACTION].mean()).backward()
    assert all(p.grad is None for p in module.critic.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.actor.parameters())
    module.zero_grad(set_to_none=True)


def test_per_task_alpha_moves_only_with_its_tasks_samples(learner):
    module = learner.module[DEFAULT_MODULE_ID]
    assert module.log_alpha.shape == (10,)
    data = fake_transitions(10, 8)
    rows = np.isin(data["task_id"], [3, 7])
    before = module.log_alpha.detach().clone()
    update(learner, {k: v[rows] for k, v in data.items()})
    moved = (module.log_alpha.detach() != before).nonzero().flatten().tolist()
    assert moved == [3, 7]


def test_target_networks_follow_with_tau(learner):
    module = learner.module[DEFAULT_MODULE_ID]
    tau = learner.config.tau
    old_target = [p.detach().clone() for p in module.target_critic.parameters()]
    update(learner, fake_transitions(10, 8, seed=1))
    for old, new, main in zip(old_target, module.target_critic.parameters(), module.critic.parameters()):
        torch.testing.assert_close(new, (1 - tau) * old + tau * main.detach())
    assert not any(p.requires_grad for p in module.target_critic_twin.parameters())


def test_mtsac_baseline_concatenates_the_task_id_to_the_state():
    cfg = small_config(method="single_expert")
    cfg.rl_module(model_config={"method": "single_expert", "heads": "single", "task_id_in_input": True})
    cfg.validate()
    module = cfg.get_rl_module_spec(env=get_task_set("metaworld/MT10-rand").make(0)).build()
    assert module.actor.experts.num_experts == 1 and module.actor.task_encoder is None
    assert module.actor.experts.weights[0].shape == (1, 39 + 10, 400)
    assert module.critic.experts.weights[0].shape == (1, 39 + 4 + 10, 400)


# -- the algorithm ----------------------------------------------------------------------------------


def test_one_update_per_vector_step_after_learning_starts():
    algo = small_config(rollout_fragment_length=5).env_runners(num_env_runners=0).evaluation(
        evaluation_interval=None).build_algo()
    try:
        result = algo.train()  # 20 vector steps: 10 of warm-up, then 2 fragments of 5
        assert result["num_env_steps_sampled_lifetime"] == 200
        assert result["learners"][DEFAULT_MODULE_ID]["num_module_steps_trained_lifetime"] == 10 * 80
        learner = result["learners"][DEFAULT_MODULE_ID]
        assert all(np.isfinite(learner[k]) for k in ("critic_loss", "actor_loss", "alpha_loss"))
    finally:
        algo.stop()


def test_timers_sum_each_iteration_exactly():
    """Beside RLlib's per-call EMA timers, MTSAC logs each timer's sum over the iteration, and
    benchmarks/learning_curve.py's split reads them (no EMA x calls estimate)."""
    import importlib.util

    from ray.rllib.utils.metrics import ENV_RUNNER_SAMPLING_TIMER, LEARNER_UPDATE_TIMER, REPLAY_BUFFER_SAMPLE_TIMER

    from console import ROOT
    from rllib_moore.algorithms.common import ITERATION_TOTAL

    spec = importlib.util.spec_from_file_location("learning_curve", ROOT / "benchmarks" / "learning_curve.py")
    learning_curve = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(learning_curve)
    algo = small_config(learning_starts_per_task=1, actor_warmup_per_task=1).env_runners(
        num_env_runners=0).evaluation(evaluation_interval=None).build_algo()
    try:
        for _ in range(3):
            result = algo.train()
            timers = result["timers"]
            totals = {t: timers[t + ITERATION_TOTAL] for t in (ENV_RUNNER_SAMPLING_TIMER, LEARNER_UPDATE_TIMER,
                                                               REPLAY_BUFFER_SAMPLE_TIMER)}
            assert all(v > 0 for v in totals.values()), totals
            # This iteration's time only: a running sum would outgrow the iteration from the second on.
            assert sum(totals.values()) <= result["time_this_iter_s"], (totals, result["time_this_iter_s"])
            assert sum(totals.values()) >= 0.5 * result["time_this_iter_s"], (totals, result["time_this_iter_s"])
            split = learning_curve.time_split(result)
            assert split["split"] == "exact" and split["updates_s"] == totals[LEARNER_UPDATE_TIMER]
    finally:
        algo.stop()


def test_unbalanced_env_counts_are_an_error():
    with pytest.raises(ValueError, match="multiple of 10"):
        small_config().env_runners(num_envs_per_env_runner=15).validate()
    with pytest.raises(ValueError, match="eval_protocol"):
        small_config(eval_protocol="gym").validate()


# -- the tuned example through the console script -------------------------------------------------

CLI_SMALL = {**SMALL, "replay_capacity_per_task": 1000, "learner_num_threads": 1, "eval_envs_per_task": 1}


@pytest.fixture(scope="module")
def mt10_run(tmp_path_factory) -> dict:
    """Two iterations of tuned_examples/mt10_moore.yaml with a small schedule: sampling in the
    trial's process, evaluation on its own env runner in parallel (as the tuned example has it)."""
    from console import ROOT, rllib

    work = tmp_path_factory.mktemp("mt10")
    res = rllib("train", "file", str(ROOT / "tuned_examples" / "mt10_moore.yaml"),
                "--stop", '{"training_iteration": 2}', "--config", json.dumps(CLI_SMALL),
                "--checkpoint-at-end", "--storage-path", str(work / "results"), "--ray-num-cpus", "2", cwd=work)
    assert res.returncode == 0, res.stderr[-3000:]
    checkpoints = sorted((work / "results").glob("mt10-moore/*/checkpoint_*"))
    assert checkpoints, res.stdout[-2000:]
    return {"work": work, "stdout": res.stdout, "checkpoint": checkpoints[-1], "rllib": rllib}


def test_mt10_tuned_example_runs_two_iterations(mt10_run):
    trial_dir = mt10_run["checkpoint"].parent
    lines = (trial_dir / "result.json").read_text().splitlines()
    result = json.loads(lines[-1])
    assert result["training_iteration"] == 2
    assert result["num_env_steps_sampled_lifetime"] == 2 * 20 * 10
    learner = result["learners"][DEFAULT_MODULE_ID]
    assert all(np.isfinite(learner[k]) for k in ("critic_loss", "actor_loss", "alpha_loss", "q_mean"))
    ev = result["evaluation"]["env_runners"]
    assert set(ev["per_task"]) == {"reach", "push", "pick-place", "door-open", "drawer-open", "drawer-close",
                                   "button-press-topdown", "peg-insert-side", "window-open", "window-close"}
    assert all("success_rate" in v for v in ev["per_task"].values())
    assert 0.0 <= ev["success_rate_mean"] <= 1.0 and ev["num_episodes"] == 10
    assert "eval success" in mt10_run["stdout"]
    assert list(trial_dir.glob("events.out.tfevents.*")), "no TensorBoard file"
    assert (mt10_run["checkpoint"] / "task_balanced_replay.pt").is_file()


def test_the_tuned_example_ends_with_an_evaluation_of_its_final_weights(mt10_run):
    """Parallel evaluation: iteration i evaluates the weights it started with; when the trial
    ends, the final ones are evaluated from the checkpoint at end."""
    from rllib_moore.analysis.results import load_trials
    from rllib_moore.trial_files import FINAL_EVALUATION_FILE

    trial_dir = mt10_run["checkpoint"].parent
    rows = [json.loads(line) for line in (trial_dir / "result.json").read_text().splitlines()]
    assert [r["evaluation"]["weights_env_steps"] for r in rows] == [0, 200]  # one iteration behind
    final = json.loads((trial_dir / FINAL_EVALUATION_FILE).read_text())
    assert final["evaluation"]["weights_env_steps"] == final["num_env_steps_sampled_lifetime"] == 400
    assert final["evaluation"]["env_runners"]["num_episodes"] == 10
    [trial] = load_trials(trial_dir.parent)
    x, _ = trial.series("evaluation/env_runners/success_rate_mean")
    assert x.tolist() == [0, 200, 400]  # the two parallel evaluations, then the final weights'


def test_mt10_checkpoint_is_evaluated(mt10_run):
    res = mt10_run["rllib"]("evaluate", str(mt10_run["checkpoint"]), "--episodes", "1", "--json", cwd=mt10_run["work"])
    assert res.returncode == 0, res.stderr[-3000:]
    results = json.loads(res.stdout[res.stdout.index("{"):])
    assert results["num_episodes"] == 10 and results["num_env_steps_sampled"] == 10 * 150
    assert set(results["per_task"]["reach"]) == {"episode_return_mean", "success_rate"}


def test_mt10_checkpoint_restores_replay_alpha_and_counters(mt10_run):
    from ray.rllib.algorithms.algorithm import Algorithm

    algo = Algorithm.from_checkpoint(str(mt10_run["checkpoint"]))
    try:
        saved = torch.load(mt10_run["checkpoint"] / "task_balanced_replay.pt", weights_only=False)
        assert algo.replay.size.tolist() == [40] * 10 == saved["replay"]["size"].tolist()
        assert algo._steps_per_task == 40
        assert algo.training_iteration == 2
        log_alpha = algo.learner_group._learner.module[DEFAULT_MODULE_ID].log_alpha
        assert log_alpha.shape == (10,) and not torch.allclose(log_alpha, torch.zeros(10))  # trained, restored
        result = algo.train()  # and training goes on from there
        assert result["training_iteration"] == 3 and result["num_env_steps_sampled_lifetime"] == 600
    finally:
        algo.stop()
