"""MiniGrid tasks as the paper used them: the 7x7x3 symbolic view, channels-first, float."""

from __future__ import annotations

import functools
from itertools import chain

import gymnasium as gym
import numpy as np

_EMPTY = (1, 0, 0)  # OBJECT_TO_IDX["empty"], no colour, no state
_WALL = (2, 5, 0)  # a Wall() outside the grid: OBJECT_TO_IDX["wall"], COLOR_TO_IDX["grey"]
_DOOR = 4  # OBJECT_TO_IDX["door"]; state 0 = open
_UNSEEN = (0, 0, 0)  # a cell the agent cannot see: MiniGrid zeroes it


def fast_gen_obs(env) -> dict:
    """MiniGridEnv.gen_obs, exactly, without building and rotating Grid objects.

    MiniGrid builds a sub-grid, rotates it cell by cell and encodes it, which costs ~200 us
    a step; this reads the same cells once, in plain Python lists, and puts them in the view's
    order with a cached permutation. tests/test_envs.py checks it against MiniGrid's own gen_obs
    on random rollouts of every task.
    """
    n = env.agent_view_size
    top_x, top_y, _, _ = env.get_view_exts(n)
    grid = env.grid
    width, height, cells = grid.width, grid.height, grid.grid
    world = []  # the view's cells in world orientation, [x][y] flattened: (type, colour, state)
    for x in range(top_x, top_x + n):
        if 0 <= x < width:
            world += [
                (_EMPTY if (v := cells[y * width + x]) is None else v.encode()) if 0 <= y < height else _WALL
                for y in range(top_y, top_y + n)
            ]
        else:
            world += [_WALL] * n
    view = [world[k] for k in _rotation(n, env.agent_dir)]  # [i][j] flattened, as the agent sees it
    agent = (n // 2) * n + n - 1  # the agent's cell (n // 2, n - 1)
    if not env.see_through_walls:
        # Only walls and closed doors hide what lies behind them (WorldObj.see_behind).
        opaque = bytes([t == _WALL[0] or (t == _DOOR and state != 0) for t, _, state in view])
        seen = _visibility(opaque, n, n // 2, n - 1)
        view = [cell if visible else _UNSEEN for cell, visible in zip(view, seen)]
    view[agent] = env.carrying.encode() if env.carrying else _EMPTY
    image = np.frombuffer(bytearray(chain.from_iterable(view)), dtype=np.uint8).reshape(n, n, 3)
    return {"image": image, "direction": env.agent_dir, "mission": env.mission}


@functools.lru_cache(maxsize=None)
def _rotation(n: int, agent_dir: int) -> list[int]:
    """For each view cell [i][j] (flattened), its index in the world-oriented [x][y] list.

    Grid.rotate_left, applied agent_dir + 1 times, is a clockwise np.rot90 on [x, y].
    """
    return np.rot90(np.arange(n * n).reshape(n, n), -(agent_dir + 1), axes=(0, 1)).ravel().tolist()


@functools.lru_cache(maxsize=1 << 16)
def _visibility(opaque_bytes: bytes, n: int, agent_x: int, agent_y: int) -> tuple[bool, ...]:
    """Grid.process_vis on an [i][j] opacity table (flattened): which cells the agent sees (cached)."""
    opaque = [list(opaque_bytes[i * n : (i + 1) * n]) for i in range(n)]
    mask = [[False] * n for _ in range(n)]
    mask[agent_x][agent_y] = True
    for j in reversed(range(n)):
        for i in range(n - 1):
            if not mask[i][j] or opaque[i][j]:
                continue
            mask[i + 1][j] = True
            if j > 0:
                mask[i + 1][j - 1] = True
                mask[i][j - 1] = True
        for i in reversed(range(1, n)):
            if not mask[i][j] or opaque[i][j]:
                continue
            mask[i - 1][j] = True
            if j > 0:
                mask[i - 1][j - 1] = True
                mask[i][j - 1] = True
    return tuple(visible for column in mask for visible in column)


class MiniGridImage(gym.ObservationWrapper):
    """The agent's 7x7x3 view as a float32 [3, 7, 7] array (channels-first, not normalised)."""

    def __init__(self, env: gym.Env, fast: bool = True):
        super().__init__(env)
        if fast:
            base = env.unwrapped
            base.gen_obs = fast_gen_obs.__get__(base)  # same output, ~5x faster step
        h, w, c = env.observation_space["image"].shape
        self.observation_space = gym.spaces.Box(0.0, 255.0, (c, h, w), np.float32)

    def observation(self, obs: dict) -> np.ndarray:
        return np.ascontiguousarray(obs["image"].transpose(2, 0, 1), dtype=np.float32)


def make_minigrid_task(gym_id: str, fast: bool = True) -> gym.Env:
    """One MiniGrid task with the paper's observation; the env's own max_steps truncation applies."""
    import minigrid  # noqa: F401  (registers the MiniGrid-* ids)

    return MiniGridImage(gym.make(gym_id, disable_env_checker=True), fast=fast)
