"""Meta-World MT10-rand / MT50-rand task sets: task ids, variations, horizon, success, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from rllib_moore.envs import get_task_set, make_multitask_env
from rllib_moore.envs.metaworld import HORIZON

MT10 = ["reach", "push", "pick-place", "door-open", "drawer-open", "drawer-close",
        "button-press-topdown", "peg-insert-side", "window-open", "window-close"]


@pytest.fixture(scope="module")
def mt10():
    return get_task_set("metaworld/MT10-rand")


def test_task_sets_and_spaces(mt10):
    assert mt10.task_names == MT10
    assert get_task_set("metaworld/MT50-rand").num_tasks == 50
    env = mt10.make(1)
    obs, info = env.reset(seed=0)
    assert obs["task_id"] == 1 and info["task_id"] == 1
    assert obs["obs"].shape == (39,) and obs["obs"].dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (4,)
    assert np.any(obs["obs"][-3:] != 0)  # the goal is observable (MT benchmarks)


def test_horizon_is_a_truncation_with_success_info(mt10):
    env = mt10.make(0)
    env.reset(seed=0)
    env.action_space.seed(0)
    for t in range(1, HORIZON + 1):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert "success" in info
        assert not terminated
        if t < HORIZON:
            assert not truncated
    assert truncated


def _goals(env, seed: int, resets: int) -> list[np.ndarray]:
    goals = [env.reset(seed=seed)[0]["obs"][-3:].copy()]
    goals += [env.reset()[0]["obs"][-3:].copy() for _ in range(resets - 1)]
    return goals


def test_every_reset_draws_a_variation_fixed_by_the_seed(mt10):
    a, b = mt10.make(0), mt10.make(0)
    goals_a, goals_b = _goals(a, 7, 6), _goals(b, 7, 6)
    assert all(np.array_equal(x, y) for x, y in zip(goals_a, goals_b))  # same seed, same variations
    assert len({tuple(np.round(g, 5)) for g in goals_a}) > 1  # a new variation on reset
    goals_c = _goals(b, 8, 6)
    assert any(not np.array_equal(x, y) for x, y in zip(goals_a, goals_c))


def test_sub_envs_pinned_to_tasks():
    env = make_multitask_env({"num_envs": 10}, "metaworld/MT10-rand")
    obs, _ = env.reset(seed=0)
    assert obs["task_id"].tolist() == list(range(10))
    obs, *_ = env.step(env.action_space.sample())
    assert obs["task_id"].tolist() == list(range(10))
    env.close()
