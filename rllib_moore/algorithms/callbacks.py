"""Training-time metrics per task: episode return (and success) of each task's episodes."""

from __future__ import annotations

from ray.rllib.callbacks.callbacks import RLlibCallback

from rllib_moore.envs.multitask import TASK_ID, task_set_of

PER_TASK = "per_task"


class PerTaskMetricsCallback(RLlibCallback):
    """Logs env_runners/per_task/<task>/episode_return_mean (and success_rate if reported)."""

    def __init__(self):
        super().__init__()
        self._task_names: list[str] | None = None

    def on_episode_end(self, *, episode, env_runner=None, metrics_logger=None, **kwargs) -> None:
        if metrics_logger is None or env_runner is None:
            return
        if self._task_names is None:
            cfg = env_runner.config
            self._task_names = task_set_of(cfg).task_names
        name = self._task_names[int(episode.get_observations(0)[TASK_ID])]
        metrics_logger.log_value((PER_TASK, name, "episode_return_mean"), episode.get_return(), window=20)
        infos = episode.get_infos()
        if infos and "success" in infos[-1]:
            success = float(any(info.get("success", 0.0) > 0 for info in infos))
            metrics_logger.log_value((PER_TASK, name, "success_rate"), success, window=20)
