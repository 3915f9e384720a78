"""Multi-task envs: every observation carries its task id; sub-env i is pinned to a task.

Observation convention, shared by MiniGrid and MetaWorld:
    {"obs": <the task's own observation>, "task_id": int in [0, n_tasks)}
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym

from rllib_moore.envs.task_sets import MINIGRID_TASK_SETS, MINIGRID_TRANSFER, short_task_name
from rllib_moore.rules import STRING, Rule, SettingError, check_settings, choice, integer, list_of, unknown_name_message

OBS = "obs"
TASK_ID = "task_id"


class TaskIdObservation(gym.Wrapper):
    """Wraps one task's env: observations become {"obs": ..., "task_id": task_id}."""

    def __init__(self, env: gym.Env, task_id: int, num_tasks: int, task_name: str):
        super().__init__(env)
        self.task_id = task_id
        self.task_name = task_name
        self.observation_space = gym.spaces.Dict(
            {OBS: env.observation_space, TASK_ID: gym.spaces.Discrete(num_tasks)}
        )

    def _wrap(self, obs, info: dict):
        info["task_id"] = self.task_id
        return {OBS: obs, TASK_ID: self.task_id}, info

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._wrap(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._wrap(obs, info)
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class TaskSet:
    """A named list of tasks and the function that builds one of them."""

    name: str
    task_ids: tuple[str, ...]
    make_task: Callable[[str], gym.Env]
    obs_shape: tuple[int, ...] | None = None  # known without building an env (Meta-World: (39,))

    def observation_shape(self) -> tuple[int, ...]:
        """The shape of a task's own observation ("obs")."""
        return self.obs_shape or self.make(0).observation_space[OBS].shape

    @property
    def num_tasks(self) -> int:
        return len(self.task_ids)

    @property
    def task_names(self) -> list[str]:
        return [short_task_name(t) for t in self.task_ids]

    def make(self, task_index: int) -> TaskIdObservation:
        """The env of task `task_index`, its observations tagged with the task id."""
        if not 0 <= task_index < self.num_tasks:
            raise ValueError(
                f"task id {task_index} is outside task set {self.name} (0..{self.num_tasks - 1}); "
                f"use a task id below {self.num_tasks}"
            )
        env = self.make_task(self.task_ids[task_index])
        return TaskIdObservation(env, task_index, self.num_tasks, self.task_names[task_index])


def _minigrid_task_set(name: str, task_ids: list[str]) -> TaskSet:
    from rllib_moore.envs.minigrid import make_minigrid_task

    return TaskSet(name, tuple(task_ids), make_minigrid_task)


def _metaworld_task_set(name: str, benchmark_name: str, seed: int, reward_function_version: str) -> TaskSet:
    from rllib_moore.envs.metaworld import OBS_DIM, benchmark_env_names, make_metaworld_task

    return TaskSet(name, benchmark_env_names(benchmark_name),
                   lambda t: make_metaworld_task(benchmark_name, seed, t, reward_function_version), obs_shape=(OBS_DIM,))


# Registered task sets: env name -> builder(env settings). Meta-World reads its variations' seed
# and reward version (METAWORLD_DEFAULTS); MiniGrid reads none.
TASK_SET_BUILDERS: dict[str, Callable[..., TaskSet]] = {
    **{
        f"minigrid/{name}": (lambda name=name, ids=ids, **_: _minigrid_task_set(f"minigrid/{name}", ids))
        for name, ids in MINIGRID_TASK_SETS.items()
    },
    # The transfer setting's novel tasks: minigrid/MT5-novel (new in MT5 vs MT3), minigrid/MT7-novel.
    **{
        f"minigrid/{target}-novel": (lambda target=target, ids=ids, **_: _minigrid_task_set(f"minigrid/{target}-novel", ids))
        for target, ids in MINIGRID_TRANSFER.values()
    },
    **{
        f"metaworld/{name}-rand": (lambda name=name, seed=0, reward_function_version="v2":
                                   _metaworld_task_set(f"metaworld/{name}-rand", name, seed, reward_function_version))
        for name in ("MT10", "MT50")
    },
}

BENCHMARK_SEED = "benchmark_seed"  # env_config: fixes the 50 goal/object variations of every task
# env_config key MTSACConfig.validate() writes: the trial's seed (config.seed, 0 if None), which
# the env creator (given env_config only) needs for the variations; rewritten at every validate.
TRIAL_SEED = "trial_seed"
REWARD_FUNCTION_VERSION = "reward_function_version"  # env_config: Meta-World 3's reward, v1 or v2 (default)


def env_config_rules(env: str) -> dict[str, Rule]:
    """The `env_config` keys a task set reads, and their rules."""
    rules = {"tasks": list_of(STRING)}  # any list of gymnasium ids instead of the named set
    if env.startswith("metaworld/"):
        rules[BENCHMARK_SEED] = integer(0)  # absent: the variations follow the trial's seed
        rules[TRIAL_SEED] = integer(0)  # the trial's seed, set by the algorithm (not a setting of yours)
        rules[REWARD_FUNCTION_VERSION] = choice("v1", "v2")  # Meta-World's reward function version
    return rules


def variation_seed(env_config: dict, seed: int | None = None) -> int:
    """The seed of the Meta-World goal variations: `benchmark_seed` when given, else the trial's
    seed (`seed`, or the env_config's trial_seed; 0 if neither)."""
    if env_config.get(BENCHMARK_SEED) is not None:
        return int(env_config[BENCHMARK_SEED])
    return int(seed if seed is not None else env_config.get(TRIAL_SEED) or 0)


def with_trial_seed(env, env_config: dict, seed: int | None) -> dict:
    """env_config with the trial's seed for a Meta-World env creator (unchanged if already there)."""
    if not (isinstance(env, str) and env.startswith("metaworld/")) or env_config.get(TRIAL_SEED) == (seed or 0):
        return env_config
    return {**env_config, TRIAL_SEED: seed or 0}


def _task_set_settings(env_config: dict, seed: int | None = None) -> dict:
    """get_task_set's keyword settings from an env_config (and the trial's seed)."""
    return {"seed": variation_seed(env_config, seed),
            REWARD_FUNCTION_VERSION: env_config.get(REWARD_FUNCTION_VERSION, "v2")}


def check_env_config(env: str, env_config: dict) -> TaskSet:
    """The task set of `env` and `env_config`, both checked (SettingError with the fix)."""
    if not isinstance(env, str):
        raise SettingError(f"env: {env!r} is invalid; use a task set name ({', '.join(TASK_SET_BUILDERS)})")
    if not env_config.get("tasks") and env not in TASK_SET_BUILDERS:
        raise SettingError(f"env: {unknown_name_message('task set', env, list(TASK_SET_BUILDERS))}")
    check_settings(env_config, env_config_rules(env), "env_config")
    try:
        return get_task_set(env, env_config.get("tasks"), **_task_set_settings(env_config))
    except ValueError as e:
        raise SettingError(f"env_config.tasks: {e}") from None


def get_task_set(env: str, tasks: list[str] | None = None, *, seed: int = 0,
                 reward_function_version: str = "v2") -> TaskSet:
    """The TaskSet of a registered name, or of a user-given list of gymnasium ids (`tasks`);
    seed and reward_function_version are Meta-World's (the variations, the reward)."""
    return _cached_task_set(env, tuple(tasks) if tasks else None, seed, reward_function_version)


@functools.lru_cache(maxsize=32)
def _cached_task_set(env: str, tasks: tuple[str, ...] | None, seed: int, reward_function_version: str) -> TaskSet:
    if tasks:
        return _custom_task_set(env, list(tasks))
    if env not in TASK_SET_BUILDERS:
        raise ValueError(unknown_name_message("env", env, list(TASK_SET_BUILDERS)))
    return TASK_SET_BUILDERS[env](seed=seed, reward_function_version=reward_function_version)


def task_set_of(config) -> TaskSet:
    """The TaskSet an AlgorithmConfig (or a dict with env / env_config / seed) trains on: for
    Meta-World, the variations of its seed (or benchmark_seed) and its reward version."""
    env = config["env"] if isinstance(config, dict) else config.env
    env_config = (config.get("env_config") if isinstance(config, dict) else config.env_config) or {}
    seed = config.get("seed") if isinstance(config, dict) else config.seed
    return get_task_set(env, env_config.get("tasks"), **_task_set_settings(env_config, seed))


def _custom_task_set(name: str, tasks: list[str]) -> TaskSet:
    """A task set of any gymnasium ids; MiniGrid ids get the paper's observation."""
    import minigrid  # noqa: F401

    env_ids = [task.rpartition(":")[2] for task in tasks]  # gymnasium's "module:id": importing module registers id
    for i, task in enumerate(tasks):
        if env_ids[i] in env_ids[:i]:  # two task ids of one task: twice its samples and its weight in the loss
            raise ValueError(f"task '{task}' is listed twice (items {env_ids.index(env_ids[i])} and {i}); list each task once")
        module, _, env_id = task.rpartition(":")
        if module:
            importlib.import_module(module)
        known = set(gym.registry)
        if env_id not in known:
            raise ValueError(unknown_name_message("task", task, sorted(known)))
    if all(t.startswith("MiniGrid-") for t in tasks):
        return _minigrid_task_set(name, tasks)
    return TaskSet(name, tuple(tasks), lambda t: gym.make(t, disable_env_checker=True))


def pinned_tasks(num_envs: int, num_tasks: int) -> list[int]:
    """Task of each sub-env of one env runner: sub-env i runs task i % num_tasks.

    num_envs must be a multiple of num_tasks so that every task gets the same share of
    samples on every env runner, and so with any number of env runners.
    """
    if num_envs % num_tasks:
        raise ValueError(
            f"num_envs_per_env_runner={num_envs} cannot give {num_tasks} tasks equal samples; "
            f"use a multiple of {num_tasks}"
        )
    return [i % num_tasks for i in range(num_envs)]


def make_multitask_env(config: dict, task_set_name: str) -> gym.Env:
    """The RLlib env creator: a vector env whose sub-env i is pinned to task i mod n.

    RLlib calls it with `num_envs` in the config (gym_env_vectorize_mode=
    "vector_entry_point"); without `num_envs` it builds the single env of `task_index`.
    """
    task_set = get_task_set(task_set_name, config.get("tasks"), **_task_set_settings(config))
    if "num_envs" not in config:
        return task_set.make(int(config.get("task_index", 0)))
    return gym.vector.SyncVectorEnv(
        [lambda t=t: task_set.make(t) for t in pinned_tasks(config["num_envs"], task_set.num_tasks)],
        autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP,
    )


def register_envs() -> None:
    """tune.register_env every task set under its name (e.g. "minigrid/MT3")."""
    for name in TASK_SET_BUILDERS:
        register_task_set(name)


def register_task_set(name: str) -> None:
    """tune.register_env one task set (MTPPOConfig / MTSACConfig.validate() do it for their env)."""
    from ray import tune

    tune.register_env(name, lambda config: make_multitask_env(config, name))


def check_multitask_space(space: gym.Space) -> tuple[gym.spaces.Box, int]:
    """(the task's observation space, the number of tasks) of a task-id observation space."""
    if not (isinstance(space, gym.spaces.Dict) and OBS in space.spaces and TASK_ID in space.spaces):
        raise ValueError(
            f"observation space {space} has no task id; use an env registered by rllib_moore "
            f"(observations {{'{OBS}': ..., '{TASK_ID}': ...}}), see `rllib list`"
        )
    return space[OBS], int(space[TASK_ID].n)
