"""What MTPPO and MTSAC share: multi-task sampling, evaluation and fault-tolerance defaults, and the
per-iteration timers of their training steps."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.utils.metrics import TIMERS
from ray.rllib.utils.metrics.metrics_logger import MetricsLogger

from rllib_moore.algorithms.callbacks import PerTaskMetricsCallback
from rllib_moore.algorithms.checks import check_config, check_config_dict
from rllib_moore.algorithms.env_runner import MultiTaskEnvRunner
from rllib_moore.algorithms.evaluation import evaluate_per_task
from rllib_moore.envs.multitask import TASK_SET_BUILDERS, register_task_set, task_set_of


# results["timers"][<RLlib timer> + ITERATION_TOTAL]: the timer's exact sum over the iteration, in
# seconds. RLlib's own timer is an EMA of one call's duration, and EMA x calls misjudges an iteration
# whose speed changes (shared cores: an MT10 iteration's updates by about 20%).
ITERATION_TOTAL = "_iteration_s"


@contextmanager
def timed(metrics: MetricsLogger, timer: str) -> Iterator[None]:
    """RLlib's timer `timer` (EMA of a call) and its sum over the iteration (`timer` + ITERATION_TOTAL)."""
    with (
        metrics.log_time((TIMERS, timer)),
        metrics.log_time((TIMERS, timer + ITERATION_TOTAL), reduce="sum", clear_on_reduce=True),
    ):
        yield


class MultiTaskConfigMixin:
    """What MTPPOConfig and MTSACConfig share: `model_config` in config dicts (as the YAML files
    write it), their multitask() setter's body and the start of their validate()."""

    def set_given(self, settings: dict):
        """Sets each setting of a multitask() call's locals() that is not None; returns the config."""
        for name, value in settings.items():
            if name != "self" and value is not None:
                setattr(self, name, value)
        return self

    def check_and_register(self) -> None:
        """validate()'s start: every setting's type and range (model_config and env_config too), and
        the task set registered with Tune (no register_envs() call needed)."""
        check_config(self)
        register_env_of(self)

    def update_from_dict(self, config_dict: dict):
        """Also accepts `model_config` (the RLModule's); the rest as AlgorithmConfig does, each
        key and value checked first (an unknown key or a bad value raises SettingError)."""
        check_config_dict(self, config_dict)
        config_dict = dict(config_dict)
        if "model_config" in config_dict:
            self.rl_module(model_config=config_dict.pop("model_config"))
        return super().update_from_dict(config_dict)


def set_multitask_defaults(config: AlgorithmConfig) -> None:
    """One sub-env per task in the driver unless env runners are asked for; the paper's evaluation."""
    config.num_env_runners = 0
    config.gym_env_vectorize_mode = "vector_entry_point"  # sub-env i pinned to task i % n
    config.env_runner_cls = MultiTaskEnvRunner
    config.callbacks_class = PerTaskMetricsCallback
    config.evaluation_interval = 1
    config.custom_evaluation_function = evaluate_per_task
    # Envs per task of the evaluation (None: one per episode, all episodes at once); fewer run
    # the episodes in rounds and hold less memory.
    config.eval_envs_per_task = None
    config.min_time_s_per_iteration = None
    # A crashed env runner is back within seconds (RLlib waits 60 s by default).
    config.delay_between_env_runner_restarts_s = 5.0
    # Torch threads of the learner's process (None: leave torch's setting). Tune gives a
    # trial's process OMP_NUM_THREADS=1; the tuned examples ask for the machine's cores.
    config.learner_num_threads = None
    # The learner's network forward passes: "fp32", or "bf16" (autocast: the experts' matmuls and
    # convolutions in bfloat16; weights, optimiser, losses, heads, Gram-Schmidt in float32;
    # rllib_moore/modules/precision.py). fp32 here; the Meta-World tuned examples set bf16 (docs/speed.md).
    config.learner_precision = "fp32"
    # Updates with a non-finite loss or gradient are skipped and counted (learners/
    # __all_modules__/num_nonfinite_updates); this many in a row stop the run (0: never).
    config.max_consecutive_nonfinite_updates = 20
    # True turns RLlib's own check off: it tests every parameter's gradient with a host sync
    # before each optimiser step. Our guard (algorithms/guards.py) skips such steps without one.
    config.torch_skip_nan_gradients = True
    # True: every sub-env starts a new episode at the start of each iteration, seeded from the run's
    # seed and the iteration (the authors' protocol; a resume is then exact for every env, also
    # the MuJoCo ones a checkpoint cannot save: rllib_moore/algorithms/run_state.py).
    config.reset_envs_each_iteration = False


def register_env_of(config: AlgorithmConfig) -> None:
    """Registers the config's task set with Tune, so no user has to call register_envs() first."""
    if config.env in TASK_SET_BUILDERS:
        register_task_set(config.env)


def balance_envs(config: AlgorithmConfig) -> int:
    """Sets one sub-env per task (RLlib's default of 1 sub-env) or checks the count; returns n_tasks."""
    n = task_set_of(config).num_tasks
    if config.num_envs_per_env_runner == 1:
        config.num_envs_per_env_runner = n
    elif config.num_envs_per_env_runner % n:
        raise ValueError(
            f"num_envs_per_env_runner={config.num_envs_per_env_runner} cannot give {n} tasks "
            f"equal samples; use a multiple of {n}"
        )
    return n
