"""Meta-World 3 task sets in the paper's form: MT10-rand and MT50-rand.

Every reset draws a new goal/object variation of the task (one of its 50), from the env's own
seeded generator; the horizon is cut at 150 steps as a truncation; `info["success"]` is
Meta-World's per-step success flag. The 50 variations themselves come from
`metaworld.MT10(seed)` (or MT50): the trial's seed unless `env_config.benchmark_seed` fixes them
(envs/multitask.py, variation_seed), so each seed trains on its own variations as each of the
authors' unseeded runs did.

Not the paper's envs: the paper ran Meta-World's v2 envs (an old Meta-World commit on
mujoco-py); these are Meta-World 3's v3 envs on the MuJoCo bindings, with the reward of
`reward_function_version` (v2 by default, the paper's era; v1 the older one). Success rates are
not directly comparable with the paper's tables (docs/algorithms.md, Settings of MTSAC).
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

HORIZON = 150  # the paper's episode length (Meta-World's own is 500)
OBS_DIM = 39  # Meta-World 3: hand and object now (18), the same a step before (18), the goal (3)
BENCHMARKS = ("MT10", "MT50")
REWARD_FUNCTION_VERSIONS = ("v1", "v2")  # Meta-World 3's rewards of its v3 envs; v2 is its default


class RandomVariation(gym.Wrapper):
    """On every reset, set a variation drawn uniformly from `variations` (seeded by reset(seed))."""

    def __init__(self, env: gym.Env, variations: list):
        super().__init__(env)
        self.variations = variations
        self._rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.env.unwrapped.seed(seed)  # MuJoCo-side noise and the action space
        self.env.unwrapped.set_task(self.variations[self._rng.integers(len(self.variations))])
        return self.env.reset(options=options)


class Float32Obs(gym.ObservationWrapper):
    """Meta-World observations as float32 (they come as float64) in one unbounded Box shared by
    all tasks: their own bounds differ (goal spaces), and sub-envs of a vector env must agree."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        return obs.astype(np.float32)


def benchmark_env_names(name: str) -> tuple[str, ...]:
    """The env names of MT10 / MT50, in Meta-World's order (= task ids), without building it."""
    from metaworld import env_dict

    if name not in BENCHMARKS:
        raise ValueError(f"unknown Meta-World benchmark '{name}'; use one of {', '.join(BENCHMARKS)}")
    return tuple(getattr(env_dict, f"{name}_V3"))


@functools.lru_cache(maxsize=4)
def metaworld_benchmark(name: str, seed: int = 0):
    """metaworld.MT10 / MT50 with its train tasks (50 variations per env), fixed by seed.

    Built once per process: MT50 takes about a minute here."""
    import metaworld

    benchmark_env_names(name)  # checks the name
    return getattr(metaworld, name)(seed=seed)


def make_metaworld_task(benchmark_name: str, seed: int, env_name: str, reward_function_version: str = "v2") -> gym.Env:
    """One task of a benchmark: random variation per reset, 150-step horizon, float32 obs."""
    if reward_function_version not in REWARD_FUNCTION_VERSIONS:
        raise ValueError(f"reward_function_version {reward_function_version!r} is unknown; use one of {', '.join(REWARD_FUNCTION_VERSIONS)}")
    benchmark = metaworld_benchmark(benchmark_name, seed)
    env = benchmark.train_classes[env_name](reward_function_version=reward_function_version)
    variations = [t for t in benchmark.train_tasks if t.env_name == env_name]
    env.set_task(variations[0])  # MT tasks make the goal observable: fixes the observation space
    env = RandomVariation(env, variations)
    return Float32Obs(gym.wrappers.TimeLimit(env, max_episode_steps=HORIZON))
