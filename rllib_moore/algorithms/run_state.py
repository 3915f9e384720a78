"""What a checkpoint holds beyond RLlib's own state, so that a resumed run is the same run: the
process's random generators, the sub-envs, their ongoing episodes and the evaluation's envs.

RLlib's checkpoints hold the weights, optimiser states and counters. A run also draws from
torch's, numpy's and Python's global generators (action sampling in the env runners, SAC's
reparameterisation noise, RLlib's minibatch shuffling with numpy), and its envs carry state
(the ongoing episodes, each env's own generator). These are saved with the component that owns
them: the driver's generators in the algorithm's state, an env runner's sub-envs, episodes and
evaluator in its own (a remote runner's, training's or evaluation's, with its process's
generators, in the algorithm's too: RLlib saves the local runners only).

An env is saved by pickling it, which restores MiniGrid envs exactly. A MuJoCo env (Meta-World)
is not: its pickle (Meta-World's __getstate__) keeps qpos/qvel only, not the mocap targets, the
solver's warm start or the model fields its reset rewrote, so the continuation would differ. Such
an env is not saved; the restored env runner starts new episodes instead, every sub-env reset
with its iteration seed (iteration_env_seed). With `reset_envs_each_iteration: true` an
uninterrupted run does the same at the start of every iteration, so a resumed run is the same run
for every env (tests/test_resume.py). That is the authors' protocol, MushroomRL's Core resetting
every env at the start of each epoch (docs/authors_settings.md, Details found in the authors' code).
"""

from __future__ import annotations

import io
import random

import cloudpickle
import numpy as np
import torch

SAMPLING_STATE = "sampling_state"  # env runner state key: what its sampling continues from
PROCESS_RNG = "process_rng"  # state key: the process's torch / numpy / Python generators
REMOTE_SAMPLING = "remote_env_runner_sampling"  # state key: {worker index: its sampling state}
REMOTE_EVAL_SAMPLING = "remote_eval_env_runner_sampling"  # the same, of the evaluation's env runners
ITERATION_SEED_STRIDE = 100_003  # seed offset of iteration i's resets (reset_envs_each_iteration)


def process_rng_state() -> dict:
    """The global generators of this process: torch (CPU and every initialised CUDA device), numpy, Python."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_process_rng_state(state: dict) -> None:
    """Restores process_rng_state()'s generators."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def is_mujoco_env(env) -> bool:
    """Whether env simulates with MuJoCo (gymnasium's MujocoEnv, Meta-World): no exact pickle."""
    data = getattr(env.unwrapped, "data", None)
    return type(data).__module__.startswith("mujoco") and type(data).__name__ == "MjData"


def env_state(env) -> bytes | None:
    """The pickled env (cloudpickle: MiniGrid's sped-up gen_obs is a bound method in the instance),
    or None for an env a pickle does not restore exactly (is_mujoco_env)."""
    return None if is_mujoco_env(env) else cloudpickle.dumps(env)


def restore_env(blob: bytes):
    """The env env_state() pickled."""
    return cloudpickle.loads(blob)


def _rebuilt_metaworld_env(cls: type, state: dict):
    """A Meta-World env from BetweenEpisodesPickler's state: its own __setstate__, then the mocap
    welds its __init__ sets and its __setstate__ forgets (the hand would not follow the mocap)."""
    env = object.__new__(cls)
    env.__setstate__(state)
    env.reset_mocap_welds()
    return env


class BetweenEpisodesPickler(cloudpickle.CloudPickler):
    """cloudpickle for envs whose episodes have all ended. A Meta-World env is pickled as its own
    __getstate__ does, but without its MjModel, MjData and renderer (44 MB): _rebuilt_metaworld_env
    rebuilds them from its model file, and its next reset sets the simulation state."""

    def reducer_override(self, obj):
        if any(c.__name__ == "SawyerXYZEnv" and c.__module__.startswith("metaworld") for c in type(obj).__mro__):
            attributes = {k: v for k, v in obj.__dict__.items() if k not in ("model", "data", "mujoco_renderer")}
            return _rebuilt_metaworld_env, (type(obj), {"state": attributes, "mjb": obj.model_name, "mocap": obj.get_env_state()})
        return super().reducer_override(obj)

    @classmethod
    def dumps(cls, obj) -> bytes:
        """obj pickled."""
        buffer = io.BytesIO()
        cls(buffer).dump(obj)
        return buffer.getvalue()


def iteration_env_seed(first_sub_env_seed: int | None, iteration: int) -> int | None:
    """The seed of sub-env 0's reset at the start of `iteration` (0-based; sub-env i: + i).

    Iteration 0's is the run's first seed, so the rule's first resets are the run's own."""
    return None if first_sub_env_seed is None else first_sub_env_seed + ITERATION_SEED_STRIDE * iteration


def _remote_sampling_states(group) -> dict:
    """{worker index: sampling state} of a group's remote env runners."""
    return dict(group.foreach_env_runner(
        lambda runner: (runner.worker_index, runner.get_state(components=SAMPLING_STATE)[SAMPLING_STATE]),
        local_env_runner=False))


def _set_remote_sampling_states(group, states: dict) -> None:
    """Gives each of a group's remote env runners its _remote_sampling_states() entry."""
    group.foreach_env_runner(
        lambda runner: runner.worker_index in states and runner.set_state({SAMPLING_STATE: states[runner.worker_index]}),
        local_env_runner=False)


class LearnerProcessRNG:
    """Learner mixin: a remote learner's (num_learners > 0) process generators in its state; the
    driver's learner draws from the driver's, which the algorithm's state holds. RLlib seeds every
    learner alike and gives all of them the first one's state on restore."""

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        """RLlib's learner state plus, in a learner process of its own, that process's generators."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        # Checkpointable's private component filter, as RLlib's own get_state uses it (no public one).
        if self.config.num_learners > 0 and self._check_component(PROCESS_RNG, components, not_components):
            state[PROCESS_RNG] = process_rng_state()
        return state

    def set_state(self, state: dict) -> None:
        """Restores RLlib's learner state, then the generators."""
        super().set_state(state)
        if PROCESS_RNG in state:
            set_process_rng_state(state[PROCESS_RNG])


class ResumableRun:
    """Algorithm mixin: the driver's generators and the remote (training and evaluation) env
    runners' sampling states in the checkpoint, and every env runner told when an iteration starts (reset_envs_each_iteration,
    and the resets a restore left pending)."""

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        """RLlib's algorithm state plus this process's generators and the remote env runners'
        sampling states, training's and evaluation's (RLlib saves the local env runner's only)."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._check_component(PROCESS_RNG, components, not_components):  # Checkpointable's private filter
            state[PROCESS_RNG] = process_rng_state()
        for key, group in self._remote_groups().items():
            if self._check_component(key, components, not_components):
                state[key] = _remote_sampling_states(group)
        return state

    def set_state(self, state: dict) -> None:
        """Restores RLlib's state, the remote env runners' sampling, then this process's
        generators (last: restoring the rest draws from them)."""
        super().set_state(state)
        for key, group in self._remote_groups().items():
            if state.get(key):
                _set_remote_sampling_states(group, state[key])
        if PROCESS_RNG in state:
            set_process_rng_state(state[PROCESS_RNG])

    def _remote_groups(self) -> dict:
        """{state key: env runner group} of the groups that exist (evaluation's only when it has one)."""
        groups = {REMOTE_SAMPLING: self.env_runner_group, REMOTE_EVAL_SAMPLING: self.eval_env_runner_group}
        return {key: group for key, group in groups.items() if group is not None}

    def step(self):
        """One iteration; first every env runner learns that iteration `self.iteration` starts."""
        iteration, reset = self.iteration, bool(self.config.reset_envs_each_iteration)
        self.env_runner_group.foreach_env_runner(lambda runner: runner.begin_iteration(iteration, reset))
        return super().step()
