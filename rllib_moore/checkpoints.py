"""Reading rllib-moore checkpoints: the trained module and the config it was trained with."""

from __future__ import annotations

import json
import logging
import pickle
from dataclasses import dataclass
from pathlib import Path

from rllib_moore.errors import UsageError
from rllib_moore.modules.transfer import MODULE_PATH
from rllib_moore.trial_files import FINAL_EVALUATION_FILE, damaged_checkpoint_message

logger = logging.getLogger(__name__)


@dataclass
class CheckpointPolicy:
    """A checkpoint's RLModule with the AlgorithmConfig of its run."""

    module: object
    config: object
    path: Path

    @property
    def task_set(self):
        from rllib_moore.envs.multitask import task_set_of

        return task_set_of(self.config)

    def evaluate(self, episodes_per_task: int | None = None, seed: int = 0, protocol: str = "paper") -> dict:
        """The paper's evaluation of this policy (or Meta-World's): per-task results and their mean.

        episodes_per_task defaults to the run's own (16 MiniGrid, 10 MetaWorld; Meta-World's: 50)."""
        from rllib_moore.algorithms.evaluation import PerTaskEvaluator, evaluate_metaworld_protocol, summarise

        task_set = self.task_set
        if protocol == "metaworld":
            return evaluate_metaworld_protocol(self.module, task_set, episodes_per_task or 50, seed)
        episodes_per_task = episodes_per_task or self.config.eval_episodes_per_task
        slots = list(range(task_set.num_tasks * episodes_per_task))
        evaluator = PerTaskEvaluator(task_set, episodes_per_task, slots, seed,
                                     getattr(self.config, "eval_envs_per_task", None))
        return summarise([evaluator.run(self.module)], task_set.task_names)


def checkpoint_algorithm_config(path: str | Path):
    """(algorithm class, AlgorithmConfig) stored in an RLlib algorithm checkpoint."""
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    from rllib_moore.algorithms import ALGORITHMS

    p = Path(path).expanduser()
    if not p.is_dir():
        raise UsageError(f"checkpoint '{path}' does not exist; pass a checkpoint_NNNNNN directory written by `rllib train file --checkpoint-at-end`")
    if not (p / "rllib_checkpoint.json").is_file() or not (p / "class_and_ctor_args.pkl").is_file():
        raise UsageError(f"'{path}' is not an RLlib algorithm checkpoint (no rllib_checkpoint.json); pass a checkpoint_NNNNNN directory of a trial")
    try:
        with open(p / "class_and_ctor_args.pkl", "rb") as f:
            ctor = pickle.load(f)
    except Exception as error:  # noqa: BLE001 - a damaged file, named in one line
        raise UsageError(damaged_checkpoint_message(p) or f"'{path}' cannot be read ({error})") from None
    algo_cls = ctor["class"]
    if not isinstance(algo_cls, type) or not issubclass(algo_cls, tuple(ALGORITHMS.values())):
        raise UsageError(f"'{path}' holds a {getattr(algo_cls, '__name__', algo_cls)} checkpoint, not one of {', '.join(ALGORITHMS)}; pass a checkpoint written by rllib-moore")
    args, kwargs = ctor["ctor_args_and_kwargs"]
    state = kwargs.get("config") if "config" in kwargs else args[0]
    config = state if isinstance(state, AlgorithmConfig) else AlgorithmConfig.from_state(state)
    return algo_cls, config


def load_policy(path: str | Path) -> CheckpointPolicy:
    """The trained RLModule (actor and critic) and config of an algorithm checkpoint."""
    from ray.rllib.core.rl_module.rl_module import RLModule

    _, config = checkpoint_algorithm_config(path)
    module_dir = Path(path).expanduser().resolve().joinpath(*MODULE_PATH)  # RLlib needs an absolute path
    if not module_dir.is_dir():
        raise UsageError(f"'{path}' has no module at {'/'.join(MODULE_PATH)}; pass a checkpoint written by rllib-moore")
    try:
        module = RLModule.from_checkpoint(str(module_dir))
    except Exception:
        message = damaged_checkpoint_message(module_dir)
        if message is None:
            raise
        raise UsageError(message) from None
    return CheckpointPolicy(module=module, config=config, path=Path(path))


def final_evaluation_row(checkpoint_dir: str | Path, training_iteration: int, env_steps: int) -> dict:
    """The evaluation of a checkpoint's weights as a result row: the run's own protocol, episodes
    and evaluation seed, placed at `env_steps` (the checkpoint's num_env_steps_sampled_lifetime)."""
    policy = load_policy(checkpoint_dir)
    cfg = policy.config
    results = policy.evaluate(seed=cfg.seed or 0, protocol=getattr(cfg, "eval_protocol", "paper"))
    return {"training_iteration": training_iteration, "num_env_steps_sampled_lifetime": env_steps,
            "evaluation": {"env_runners": results, "weights_env_steps": env_steps}}


def write_final_evaluation(trial) -> None:
    """Evaluates an ended Tune trial's final weights (from its checkpoint at end) into
    <trial>/final_evaluation.json, if its last evaluation ran on older ones (parallel evaluation
    evaluates each iteration's starting weights, so nothing else evaluates the last ones)."""
    last = trial.last_result or {}
    # Read from the result, not trial.config: that holds the file's keys only, not the
    # algorithm's defaults (evaluation_interval 1 there shows as None).
    evaluated = (last.get("evaluation") or {}).get("weights_env_steps")
    if evaluated is None or evaluated == last.get("num_env_steps_sampled_lifetime"):
        return  # no evaluation in the last row, or it already ran on the final weights
    saved = trial.latest_checkpoint_result
    if saved is None or saved.metrics.get("training_iteration") != last.get("training_iteration"):
        logger.warning("trial %s: no checkpoint of its final weights, so they are not evaluated; "
                       "train with --checkpoint-at-end", trial.trial_id)
        return
    with saved.checkpoint.as_directory() as checkpoint_dir:
        row = final_evaluation_row(checkpoint_dir, last["training_iteration"], last["num_env_steps_sampled_lifetime"])
    path = f"{trial.storage.trial_fs_path}/{FINAL_EVALUATION_FILE}"
    with trial.storage.storage_filesystem.open_output_stream(path) as f:
        f.write(json.dumps(row).encode())


def final_evaluation_callback():
    """A Tune callback that runs write_final_evaluation as each trial ends (ray.tune imported here:
    it takes seconds, and reading checkpoints or results needs none of it)."""
    from ray.tune import Callback

    class FinalEvaluation(Callback):
        def on_trial_complete(self, iteration: int, trials: list, trial, **info) -> None:
            write_final_evaluation(trial)

    return FinalEvaluation()
