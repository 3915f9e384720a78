"""Multi-task envs: the fast MiniGrid observation, task sets, task ids, pinning, seeding."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from rllib_moore.envs import get_task_set, make_multitask_env
from rllib_moore.envs.minigrid import fast_gen_obs
from rllib_moore.envs.task_sets import MINIGRID_TASK_SETS

# The spec's task lists (copied, not imported: the expectation must not come from the code).
EXPECTED = {
    "MT3": ["LavaGapS7", "RedBlueDoors-6x6", "MemoryS11"],
    "MT5": ["DoorKey-6x6", "LavaGapS7", "RedBlueDoors-6x6", "DistShift1", "MemoryS11"],
    "MT7": [
        "DoorKey-6x6",
        "DistShift1",
        "RedBlueDoors-6x6",
        "LavaGapS7",
        "MemoryS11",
        "SimpleCrossingS9N2",
        "MultiRoom-N2-S4",
    ],
}

# forward-heavy random policy: explores more, picks up / toggles often enough to carry keys
# and open doors. Actions: left, right, forward, pickup, drop, toggle, done.
ACTION_P = np.array([0.15, 0.15, 0.35, 0.12, 0.06, 0.12, 0.05])


def _compare_obs(base, fast: dict, where: str):
    ref = type(base).gen_obs(base)  # MiniGrid's own (class) method, not the patched one
    assert fast["image"].shape == ref["image"].shape == (7, 7, 3), where
    assert fast["image"].dtype == ref["image"].dtype, where
    np.testing.assert_array_equal(fast["image"], ref["image"], err_msg=where)
    assert fast["direction"] == ref["direction"], where
    assert fast["mission"] == ref["mission"], where
    return ref


@pytest.mark.parametrize("walls", ["default", "flipped"])
@pytest.mark.parametrize("task_index", range(7))
def test_fast_gen_obs_matches_minigrid(task_index, walls):
    """Every MT7 task, with its own see_through_walls and with the other value (both branches)."""
    task_set = get_task_set("minigrid/MT7")
    env = task_set.make(task_index)
    base = env.unwrapped
    assert base.spec.id == MINIGRID_TASK_SETS["MT7"][task_index] == f"MiniGrid-{EXPECTED['MT7'][task_index]}-v0"
    if walls == "flipped":
        base.see_through_walls = not base.see_through_walls
    rng = np.random.default_rng(task_index)
    resets, need_reset = 0, True
    for step in range(300):  # random rollouts with resets (episode end, or every 100 steps)
        if need_reset or step % 100 == 0:
            obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
            resets, need_reset = resets + 1, False
        else:
            obs, _, terminated, truncated, _ = env.step(int(rng.choice(7, p=ACTION_P)))
            need_reset = terminated or truncated
        where = f"task {task_index} step {step} pos {base.agent_pos} dir {base.agent_dir}"
        ref = _compare_obs(base, fast_gen_obs(base), where)
        # The env's own observation is the same view, channels-first, float32.
        np.testing.assert_array_equal(obs["obs"], ref["image"].transpose(2, 0, 1).astype(np.float32), err_msg=where)
    assert resets >= 3
    env.close()


def test_fast_gen_obs_covers_carrying_and_open_doors():
    """The comparison meets the hard cases: a carried object (drawn in the agent's cell)
    and an open door in view (open doors do not hide what lies behind them). DoorKey-6x6."""
    task_set = get_task_set("minigrid/MT7")
    env = task_set.make(0)  # DoorKey-6x6
    base = env.unwrapped
    rng = np.random.default_rng(123)
    carried = opened = 0
    for episode in range(40):
        env.reset(seed=episode)
        for _ in range(60):
            # Scripted-ish: mostly forward/pickup/toggle so the key is found and the door opened.
            _, _, terminated, truncated, _ = env.step(int(rng.choice(7, p=[0.2, 0.2, 0.3, 0.15, 0.0, 0.15, 0.0])))
            ref = _compare_obs(base, fast_gen_obs(base), f"DoorKey episode {episode}")
            carried += base.carrying is not None
            doors = ref["image"][:, :, 0] == 4
            opened += bool(doors.any() and (ref["image"][:, :, 2][doors] == 0).any())
            if terminated or truncated:
                break
    assert carried > 0 and opened > 0, (carried, opened)
    env.close()


def test_fast_gen_obs_is_installed():
    env = get_task_set("minigrid/MT3").make(0)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    # Hidden cells are zero in MiniGrid's encoding; the fast path must keep them zero too.
    ref = type(base).gen_obs(base)
    np.testing.assert_array_equal(obs["obs"], ref["image"].transpose(2, 0, 1))
    assert base.gen_obs.__func__ is fast_gen_obs


@pytest.mark.parametrize("name", ["MT3", "MT5", "MT7"])
def test_task_sets(name):
    task_set = get_task_set(f"minigrid/{name}")
    expected_ids = tuple(f"MiniGrid-{t}-v0" for t in EXPECTED[name])
    assert task_set.task_ids == expected_ids
    assert task_set.num_tasks == len(EXPECTED[name])
    assert task_set.task_names == EXPECTED[name]
    assert task_set.name == f"minigrid/{name}"


@pytest.mark.parametrize("name", ["MT3", "MT7"])
def test_observations_carry_task_id(name):
    task_set = get_task_set(f"minigrid/{name}")
    for i in range(task_set.num_tasks):
        env = task_set.make(i)
        assert env.task_id == i
        assert env.unwrapped.spec.id == f"MiniGrid-{EXPECTED[name][i]}-v0"
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict) and set(space.spaces) == {"obs", "task_id"}
        assert space["task_id"] == gym.spaces.Discrete(task_set.num_tasks)
        assert space["obs"].shape == (3, 7, 7) and space["obs"].dtype == np.float32
        obs, info = env.reset(seed=i)
        observations = [obs]
        for a in [2, 0, 2, 1, 2, 3, 5]:
            obs, _, terminated, truncated, info = env.step(a)
            observations.append(obs)
            if terminated or truncated:
                break
        assert info["task_id"] == i
        for obs in observations:
            assert set(obs) == {"obs", "task_id"}
            assert isinstance(obs["obs"], np.ndarray)
            assert obs["obs"].dtype == np.float32 and obs["obs"].shape == (3, 7, 7)
            assert isinstance(obs["task_id"], (int, np.integer)) and obs["task_id"] == i
            assert space.contains(obs), obs
        env.close()


def test_task_index_out_of_range():
    task_set = get_task_set("minigrid/MT3")
    for bad in (3, -1):
        with pytest.raises(ValueError, match="task id"):
            task_set.make(bad)


def test_pinned_vector_env():
    env = make_multitask_env({"num_envs": 6}, "minigrid/MT3")
    assert isinstance(env, gym.vector.VectorEnv)
    assert env.num_envs == 6
    expected_tasks = [i % 3 for i in range(6)]
    classes = {0: "LavaGapEnv", 1: "RedBlueDoorEnv", 2: "MemoryEnv"}
    for i, sub in enumerate(env.envs):
        assert sub.task_id == expected_tasks[i]
        assert sub.unwrapped.spec.id == f"MiniGrid-{EXPECTED['MT3'][i % 3]}-v0"
        assert type(sub.unwrapped).__name__ == classes[i % 3]
    assert env.single_observation_space["task_id"] == gym.spaces.Discrete(3)
    obs, _ = env.reset(seed=0)
    assert obs["obs"].shape == (6, 3, 7, 7) and obs["obs"].dtype == np.float32
    np.testing.assert_array_equal(obs["task_id"], expected_tasks)
    rng = np.random.default_rng(0)
    done_seen = False
    for _ in range(150):  # long enough for episodes to end and sub-envs to auto-reset
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 7, size=6))
        np.testing.assert_array_equal(obs["task_id"], expected_tasks)
        assert env.observation_space.contains(obs)
        done_seen |= bool((terminated | truncated).any())
    assert done_seen
    for i, sub in enumerate(env.envs):  # still pinned after auto-resets
        assert sub.task_id == expected_tasks[i]
    env.close()


def test_single_env_without_num_envs():
    env = make_multitask_env({"task_index": 2}, "minigrid/MT3")
    assert env.task_id == 2 and env.unwrapped.spec.id == "MiniGrid-MemoryS11-v0"
    assert env.reset(seed=0)[0]["task_id"] == 2


def test_num_envs_not_multiple_of_tasks():
    with pytest.raises(ValueError, match="multiple of 3"):
        make_multitask_env({"num_envs": 4}, "minigrid/MT3")
    with pytest.raises(ValueError, match="multiple of 5"):
        make_multitask_env({"num_envs": 3}, "minigrid/MT5")


def test_custom_task_list():
    ids = ["MiniGrid-Empty-5x5-v0", "MiniGrid-DoorKey-5x5-v0"]
    task_set = get_task_set("custom", ids)
    assert task_set.num_tasks == 2
    assert task_set.task_ids == tuple(ids)
    assert task_set.task_names == ["Empty-5x5", "DoorKey-5x5"]
    for i, gym_id in enumerate(ids):
        env = task_set.make(i)
        assert env.unwrapped.spec.id == gym_id
        obs, _ = env.reset(seed=0)
        assert obs["task_id"] == i and obs["obs"].shape == (3, 7, 7)
        assert env.observation_space["task_id"] == gym.spaces.Discrete(2)
        assert env.observation_space.contains(obs)
        env.close()
    # Through the env creator too, with pinning over the custom list.
    venv = make_multitask_env({"num_envs": 4, "tasks": ids}, "custom")
    np.testing.assert_array_equal(venv.reset(seed=0)[0]["task_id"], [0, 1, 0, 1])
    venv.close()


def test_unknown_task_id():
    with pytest.raises(ValueError, match="unknown task"):
        get_task_set("custom", ["MiniGrid-Empty-5x5-v0", "MiniGrid-NoSuchTask-v0"])


def test_unknown_env_name_suggests():
    with pytest.raises(ValueError, match="did you mean") as err:
        get_task_set("minigrid/MT4")
    assert "minigrid/MT" in str(err.value)


@pytest.mark.parametrize("task_index", [0, 2, 4, 6])  # DoorKey, RedBlueDoors, MemoryS11, MultiRoom
def test_seeding_is_reproducible(task_index):
    task_set = get_task_set("minigrid/MT7")
    actions = np.random.default_rng(7).integers(0, 7, size=60)
    rollouts = []
    for _ in range(2):
        env = task_set.make(task_index)
        obs, _ = env.reset(seed=42)
        trace = [obs["obs"].copy()]
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(int(a))
            trace.append(obs["obs"].copy())
            trace.append(np.array([reward, terminated, truncated], dtype=np.float32))
            if terminated or truncated:
                obs, _ = env.reset()
                trace.append(obs["obs"].copy())
        rollouts.append(trace)
        env.close()
    assert len(rollouts[0]) == len(rollouts[1])
    for a, b in zip(*rollouts):
        np.testing.assert_array_equal(a, b)


def test_different_seeds_give_different_layouts():
    """Seeding matters: across a few seeds, DoorKey's first observation is not always the same."""
    env = get_task_set("minigrid/MT7").make(0)
    firsts = {env.reset(seed=s)[0]["obs"].tobytes() for s in range(8)}
    assert len(firsts) > 1
    env.close()
