"""A lean SingleAgentEnvRunner for multi-task sampling: sub-env i pinned to task i % n.

RLlib's SingleAgentEnvRunner runs its env-to-module and module-to-env connector pipelines
on every vector step, about 4 ms a step for 3 MiniGrid tasks on this machine; the env
steps themselves take 0.3 ms. This runner keeps RLlib's episodes, callbacks (episode
created / start / end; not on_episode_step), metrics, weight syncing and checkpointing,
and replaces the per-step connectors with the few tensor ops they amount to for these
modules: batch the Dict observations, forward_exploration, sample from the action
distribution (rllib_moore/modules/action_sampling.py). Episodes are returned exactly as SingleAgentEnvRunner returns them.

Checkpoints carry what sampling continues from (run_state.py): the process's generators (a
remote runner's; the driver's are the algorithm's), the sub-envs, their ongoing episodes and the
evaluation's envs, so a restored runner samples what the uninterrupted one would have.

A sub-env whose step raises is handled as RLlib does with `restart_failed_sub_environments`:
the vector env is recreated, the call's episodes are dropped and sampling starts over, so the
batch stays balanced over tasks; without the setting the error propagates (and
`restart_failed_env_runners` restarts the whole runner).
"""

from __future__ import annotations

import contextlib
import logging
import pickle

import cloudpickle
import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.env.env_runner import NUM_ENV_STEP_FAILURES_LIFETIME
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO
from threadpoolctl import threadpool_limits

from rllib_moore.algorithms.run_state import (
    SAMPLING_STATE, BetweenEpisodesPickler, env_state, iteration_env_seed, process_rng_state, restore_env, set_process_rng_state,
)
from rllib_moore.modules.action_sampling import exploration_dist_inputs, sample_actions

logger = logging.getLogger(__name__)
RECREATED_ENVS_SEED_STRIDE = 1_000_003  # seed offset of the n-th recreation of a runner's envs


def evaluator_state(evaluator) -> bytes:
    """A PerTaskEvaluator (evaluation.py) pickled with its envs and generator. Its envs are saved
    between evaluations, where every episode has ended, so their next reset rebuilds the whole
    simulation: a Meta-World env is pickled without its MjModel and MjData (44 MB each), which its
    own __setstate__ rebuilds from the model file (run_state.BetweenEpisodesPickler)."""
    return BetweenEpisodesPickler.dumps((evaluator, [id(env) for env in evaluator.slot_envs]))


def restore_evaluator(blob: bytes):
    """The PerTaskEvaluator evaluator_state() pickled (its first-reset seeds, keyed by id(env),
    re-keyed by the unpickled envs)."""
    evaluator, env_ids = cloudpickle.loads(blob)
    seeds = evaluator._first_seeds
    evaluator._first_seeds = {id(env): seeds[old] for old, env in zip(env_ids, evaluator.slot_envs) if old in seeds}
    return evaluator


@contextlib.contextmanager
def single_threaded():
    """Torch and numpy's BLAS on one thread while stepping envs: a forward of a few rows gains
    nothing from more threads (OpenBLAS's would spin on the learner's core), and the learner's
    threads stay as they were."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(threads)


class MultiTaskEnvRunner(SingleAgentEnvRunner):
    """Samples `num_timesteps` from the pinned sub-envs with one batched forward per step."""

    # SingleAgentEnvRunner's private sampling hook and state (_ongoing_episodes, _needs_initial_reset, _new_episode,
    # _make_on_episode_callback, the metrics lists, _seed, _device, _weights_seq_no): the lean loop replaces _sample
    # and keeps RLlib's own episode bookkeeping, which no public API exposes (tests/test_rllib_private_api.py).
    @override(SingleAgentEnvRunner)
    def _sample(self, *, num_timesteps=None, num_episodes=None, explore: bool, random_actions=False, force_reset=False):
        if num_timesteps is None or random_actions or not explore or self.module is None:
            return super()._sample(
                num_timesteps=num_timesteps, num_episodes=num_episodes, explore=explore,
                random_actions=random_actions, force_reset=force_reset,
            )
        with single_threaded():
            return self._sample_pinned(num_timesteps, force_reset)

    def begin_iteration(self, iteration: int, reset: bool) -> None:
        """Called as iteration `iteration` (0-based) starts: with `reset` (reset_envs_each_iteration),
        or after a restore that could not bring the envs back, every sub-env starts a new episode
        from the iteration's seed (run_state.iteration_env_seed)."""
        if not (reset or getattr(self, "_reset_pending", False)) or self.env is None:
            return
        self._reset_pending = False
        envs = self.env.unwrapped.envs
        self._reset_sub_envs(envs, iteration_env_seed(self._first_sub_env_seed(len(envs)), iteration))

    @override(SingleAgentEnvRunner)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        """RLlib's env runner state plus what sampling continues from (SAMPLING_STATE)."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._check_component(SAMPLING_STATE, components, not_components):  # Checkpointable's private filter
            state[SAMPLING_STATE] = self._sampling_state()
        return state

    @override(SingleAgentEnvRunner)
    def set_state(self, state: dict) -> None:
        super().set_state(state)
        if SAMPLING_STATE in state:
            self._set_sampling_state(state[SAMPLING_STATE])

    def _sampling_state(self) -> dict:
        """The sub-envs (None for one that cannot be saved exactly), their ongoing episodes and
        observations, the evaluation's envs and generator, and a remote runner's generators."""
        envs = self.env.unwrapped.envs if self.env is not None else []
        started = not self._needs_initial_reset and getattr(self, "_obs", None) is not None
        evaluator = getattr(self, "_per_task_evaluator", None)
        return {
            "worker_index": self.worker_index,
            "process_rng": process_rng_state() if self.worker_index else None,  # the driver's: the algorithm's
            "envs": [env_state(env) for env in envs] if started else None,
            "episodes": pickle.dumps((self._ongoing_episodes, self._obs)) if started else None,
            "env_recreations": getattr(self, "_env_recreations", 0),
            "evaluator": None if evaluator is None else evaluator_state(evaluator),
        }

    def _set_sampling_state(self, state: dict) -> None:
        """Restores _sampling_state() (only a checkpoint of this same runner: RLlib also sends the
        local runner's state to restarted remote runners)."""
        if state["worker_index"] != self.worker_index:
            return
        if state["process_rng"] is not None:
            set_process_rng_state(state["process_rng"])
        self._env_recreations = state["env_recreations"]
        if state["evaluator"] is not None:
            self._per_task_evaluator = restore_evaluator(state["evaluator"])
        if state["envs"] is None or self.env is None:
            return  # not yet sampled: the first call resets as a new runner's does
        vector_env = self.env.unwrapped
        if all(blob is not None for blob in state["envs"]):
            for env in vector_env.envs:
                env.close()
            vector_env.envs = [restore_env(blob) for blob in state["envs"]]
            self._ongoing_episodes, self._obs = pickle.loads(state["episodes"])
            self._ongoing_episodes_for_metrics.clear()
            self._needs_initial_reset = False
        else:  # an env that cannot be saved: new episodes from the next iteration's seed
            self._needs_initial_reset = False
            self._obs = None
            self._reset_pending = True

    def _sample_pinned(self, num_timesteps: int, force_reset: bool) -> list:
        """Steps every pinned sub-env until num_timesteps env steps are taken."""
        envs = self.env.unwrapped.envs  # the pinned sub-envs of our SyncVectorEnv
        if force_reset or self._needs_initial_reset or getattr(self, "_obs", None) is None:
            self._reset_sub_envs(envs, self._first_sub_env_seed(len(envs)) if self._needs_initial_reset else None)
        episodes = self._ongoing_episodes
        done_episodes = []
        ts = 0
        while ts < num_timesteps:
            actions, extra = self._explore_actions(self._obs)
            failed = False
            for i, env in enumerate(envs):
                try:
                    obs, reward, terminated, truncated, info = env.step(actions[i])
                except Exception as error:
                    self._recreate_after_failed_step(error, task=i)
                    failed = True
                    break
                episodes[i].add_env_step(
                    observation=obs, action=actions[i], reward=reward, infos=info,
                    terminated=terminated, truncated=truncated,
                    extra_model_outputs={k: v[i] for k, v in extra.items()},
                )
                if terminated or truncated:
                    self._make_on_episode_callback("on_episode_end", i, episodes)
                    done_episodes.append(episodes[i].to_numpy())
                    self._new_episode(i, episodes)
                    obs, info = env.reset()
                    episodes[i].add_env_reset(observation=obs, infos=info)
                    self._make_on_episode_callback("on_episode_start", i, episodes)
                self._obs[i] = obs
            if failed:  # new envs, new episodes: this call's batch starts over
                envs, episodes, done_episodes, ts = self.env.unwrapped.envs, self._ongoing_episodes, [], 0
            else:
                ts += len(envs)

        # Return the ongoing chunks and continue them in the next call (as RLlib does).
        self._done_episodes_for_metrics.extend(done_episodes)
        ongoing = []
        continuations = []
        for eps in episodes:
            continuations.append(eps.cut(len_lookback_buffer=self.config.episode_lookback_horizon))
            if eps.t > 0:
                self._ongoing_episodes_for_metrics[eps.id_].append(eps)
                ongoing.append(eps.to_numpy())
        self._ongoing_episodes = continuations
        self._increase_sampled_metrics(ts, len(done_episodes))
        return done_episodes + ongoing

    def _recreate_after_failed_step(self, error: Exception, task: int) -> None:
        """Recreates and resets the vector env after sub-env `task` raised, if the config allows."""
        self.metrics.log_value(NUM_ENV_STEP_FAILURES_LIFETIME, 1, reduce="lifetime_sum")
        if not self.config.restart_failed_sub_environments:
            raise RuntimeError(
                f"sub-env {task} failed its step ({error!r}); set "
                "config.fault_tolerance(restart_failed_sub_environments=True) to recreate failed envs"
            ) from error
        logger.exception("sub-env %d failed its step; recreating the env runner's envs: %r", task, error)
        self.make_env()
        # The new envs get seeds of their own (a seeded run stays reproducible through a crash).
        self._env_recreations = getattr(self, "_env_recreations", 0) + 1
        envs = self.env.unwrapped.envs
        seed = self._first_sub_env_seed(len(envs))
        self._reset_sub_envs(envs, None if seed is None else seed + RECREATED_ENVS_SEED_STRIDE * self._env_recreations)

    def _first_sub_env_seed(self, num_envs: int) -> int | None:
        """The seed of sub-env 0 (sub-env i gets it + i): distinct for every env runner's sub-envs.

        RLlib's runner seed is config.seed + worker_index; seeding sub-env i with it + i would give
        sub-env i + m of runner r the seed of sub-env i of runner r + m, the same task (the same
        env stream twice) where m is a multiple of the task count. Runner r starts at
        config.seed + r * num_envs instead (the local runner, r = 0, at config.seed).
        """
        return None if self._seed is None else self._seed + (self.worker_index or 0) * (num_envs - 1)

    def _reset_sub_envs(self, envs, seed: int | None) -> None:
        """Resets every sub-env (sub-env i with seed + i, if a seed is given) and starts its episode."""
        self._ongoing_episodes_for_metrics.clear()
        self._needs_initial_reset = False
        self._obs = [None] * len(envs)
        for i, env in enumerate(envs):
            self._new_episode(i, self._ongoing_episodes)
            obs, info = env.reset(seed=None if seed is None else seed + i)
            self._ongoing_episodes[i].add_env_reset(observation=obs, infos=info)
            self._obs[i] = obs
            self._make_on_episode_callback("on_episode_start", i, self._ongoing_episodes)

    @torch.no_grad()
    def _explore_actions(self, obs: list[dict]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Sampled actions and the model outputs the PPO loss needs, one row per sub-env."""
        dist_inputs = exploration_dist_inputs(self.module, obs, self._device)
        actions, logp = sample_actions(self.module.get_exploration_action_dist_cls(), dist_inputs)
        extra = {
            Columns.ACTION_DIST_INPUTS: dist_inputs.cpu().numpy(),
            Columns.ACTION_LOGP: logp.cpu().numpy(),
            WEIGHTS_SEQ_NO: np.full(len(obs), self._weights_seq_no),
        }
        return actions.cpu().numpy(), extra
