"""`WideObs-v0` and its copy `WideObs2-v0`, a continuous-control task with a 20,000-d observation,
for tests/test_resume.py: the two tasks fill an MTSAC replay with 160 kB a transition, so writing a
checkpoint's replay takes long enough for a test to kill the run in the middle of it.

Trial processes import it by name (`wide_env:WideObs-v0`, gymnasium's module:id form; the test
puts tests/ on PYTHONPATH), which registers the ids there.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

ENV_IDS = ("WideObs-v0", "WideObs2-v0")  # two tasks of the same env: a task set lists each id once
OBS_DIM = 20_000
EPISODE_STEPS = 50


class WideObsEnv(gym.Env):
    """Observation: noise from the env's seeded generator; reward: -action^2; 50-step episodes."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _obs(self) -> np.ndarray:
        return self.np_random.uniform(-1.0, 1.0, OBS_DIM).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), -float(np.square(action).sum()), False, self.t >= EPISODE_STEPS, {}


for env_id in ENV_IDS:
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=WideObsEnv)
