"""MiniGrid tasks as the paper used them: the 7x7x3 symbolic view, channels-first, float."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

_EMPTY = (1, 0, 0)  # OBJECT_TO_IDX["empty"], no colour, no state
_WALL = (2, 5, 0)  # a Wall() outside the grid: OBJECT_TO_IDX["wall"], COLOR_TO_IDX["grey"]
_DOOR = 4  # OBJECT_TO_IDX["door"]; state 0 = open


def fast_gen_obs(env) -> dict:
    """MiniGridEnv.gen_obs, exactly, without building and rotating Grid objects.

    MiniGrid builds a sub-grid, rotates it cell by cell and encodes it, which costs ~300 us
    a step; this reads the same cells once and rotates with numpy. tests/test_envs.py checks
    it against MiniGrid's own gen_obs on random rollouts of every task.
    """
    n = env.agent_view_size
    top_x, top_y, _, _ = env.get_view_exts(n)
    grid = env.grid
    width, height, cells = grid.width, grid.height, grid.grid
    columns = []  # [x][y] -> (type, colour, state), in world orientation
    for x in range(top_x, top_x + n):
        if 0 <= x < width:
            columns.append([
                (_EMPTY if (v := cells[y * width + x]) is None else v.encode())
                if 0 <= y < height else _WALL
                for y in range(top_y, top_y + n)
            ])
        else:
            columns.append([_WALL] * n)
    # Grid.rotate_left, applied agent_dir + 1 times, is a clockwise np.rot90 on [x, y].
    enc = np.rot90(np.array(columns, dtype=np.uint8), -(env.agent_dir + 1), axes=(0, 1))
    agent_x, agent_y = n // 2, n - 1
    if env.see_through_walls:
        image = np.ascontiguousarray(enc)
    else:
        # Only walls and closed doors hide what lies behind them (WorldObj.see_behind).
        opaque = (enc[:, :, 0] == _WALL[0]) | ((enc[:, :, 0] == _DOOR) & (enc[:, :, 2] != 0))
        mask = _visibility(opaque.tobytes(), n, agent_x, agent_y)
        image = enc * mask[:, :, None]
    image[agent_x, agent_y] = env.carrying.encode() if env.carrying else _EMPTY
    return {"image": image, "direction": env.agent_dir, "mission": env.mission}


@functools.lru_cache(maxsize=1 << 16)
def _visibility(opaque_bytes: bytes, n: int, agent_x: int, agent_y: int) -> np.ndarray:
    """Grid.process_vis on an [x, y] opacity table: which cells the agent sees (cached)."""
    opaque = np.frombuffer(opaque_bytes, dtype=bool).reshape(n, n).tolist()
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
    mask = np.array(mask, dtype=np.uint8)
    mask.flags.writeable = False
    return mask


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
