"""Tasks whose env raises once, inside a Ray env runner: for tests/test_reliability.py.

`MiniGrid-CrashOnce-v0` is MiniGrid-Empty-5x5-v0 (and `CrashOncePendulum-v0` Pendulum-v1, for
MTSAC) whose `step` raises RuntimeError at its
`CRASH_AT_STEP`-th step, once across all processes: the first env to reach that step creates
the marker file (O_EXCL) named by the environment variable RLLIB_MOORE_CRASH_MARKER and raises;
every later env (the restarted env runner's included) sees the file and steps normally. The
variable is given to Ray's workers only (runtime_env), so the driver's envs never crash.

Env runners are separate processes: they import this module by name (`crashing_env`, on
PYTHONPATH), which registers the gymnasium id there too.
"""

from __future__ import annotations

import os

import gymnasium as gym
from gymnasium.envs.classic_control.pendulum import PendulumEnv
from minigrid.envs import EmptyEnv

from rllib_moore.envs.multitask import make_multitask_env

CRASH_ID = "MiniGrid-CrashOnce-v0"
CONTINUOUS_CRASH_ID = "CrashOncePendulum-v0"
MARKER_VAR = "RLLIB_MOORE_CRASH_MARKER"
CRASH_AT_STEP = 100  # the env's own step count (over its episodes)
ENV_NAME = "crash-once-test"


def crash_once(steps_taken: int) -> None:
    """Raises at the env's CRASH_AT_STEP-th step, in the first process to get there (marker file)."""
    marker = os.environ.get(MARKER_VAR)
    if not marker or steps_taken != CRASH_AT_STEP:
        return
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return  # crashed once already
    os.write(fd, f"{os.getpid()}\n".encode())
    os.close(fd)
    raise RuntimeError(f"injected crash at step {CRASH_AT_STEP} (pid {os.getpid()})")


class CrashOnceEnv(EmptyEnv):
    """Empty-5x5 that raises RuntimeError at its CRASH_AT_STEP-th step, once (marker file)."""

    def __init__(self, **kwargs):
        super().__init__(size=5, **kwargs)
        self.steps_taken = 0

    def step(self, action):
        self.steps_taken += 1
        crash_once(self.steps_taken)
        return super().step(action)


class CrashOncePendulumEnv(PendulumEnv):
    """Pendulum (continuous actions, for MTSAC) that raises like CrashOnceEnv."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.steps_taken = 0

    def step(self, action):
        self.steps_taken += 1
        crash_once(self.steps_taken)
        return super().step(action)


def make_env(config: dict):
    """The RLlib env creator (tune.register_env(ENV_NAME, make_env)); importable by name."""
    return make_multitask_env(config, ENV_NAME)


if CRASH_ID not in gym.registry:
    gym.register(CRASH_ID, entry_point="crashing_env:CrashOnceEnv")
if CONTINUOUS_CRASH_ID not in gym.registry:
    gym.register(CONTINUOUS_CRASH_ID, entry_point="crashing_env:CrashOncePendulumEnv", max_episode_steps=200)
