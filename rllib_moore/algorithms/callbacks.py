"""Training-time metrics per task (episode return and success), and each trial's provenance."""

from __future__ import annotations

import json

from pyarrow import fs as pafs
from ray.rllib.callbacks.callbacks import RLlibCallback

from rllib_moore.envs.multitask import TASK_ID, task_set_of
from rllib_moore.provenance import PROVENANCE_FILE, provenance

PER_TASK = "per_task"


def record_provenance(filesystem: pafs.FileSystem, trial_dir: str, **run: object) -> None:
    """Appends this process's provenance, plus `run`'s facts of this start, to
    <trial_dir>/provenance.json (one record per start)."""
    path = f"{trial_dir}/{PROVENANCE_FILE}"
    records = []
    if filesystem.get_file_info(path).type != pafs.FileType.NotFound:
        with filesystem.open_input_stream(path) as f:
            records = json.loads(f.read().decode())
    filesystem.create_dir(trial_dir, recursive=True)
    with filesystem.open_output_stream(path) as f:
        f.write(json.dumps(records + [{**provenance(), **run}], indent=1).encode())


class PerTaskMetricsCallback(RLlibCallback):
    """Logs env_runners/per_task/<task>/episode_return_mean (and success_rate if reported)."""

    def __init__(self):
        super().__init__()
        self._task_names: list[str] | None = None

    def on_algorithm_init(self, *, algorithm, metrics_logger=None, **kwargs) -> None:
        """In a Tune trial, records the package versions, the git commit and the precision the
        learners resolved (learner_precision auto: bf16 or fp32 by their hardware) in the trial directory."""
        # Tune's private StorageContext of the trial (no public accessor on a Trainable); None outside Tune.
        storage = getattr(algorithm, "_storage", None)
        if storage is not None:
            ran = {r.get() for r in algorithm.learner_group.foreach_learner(lambda learner: learner.precision)}
            record_provenance(storage.storage_filesystem, storage.trial_fs_path,
                              learner_precision=ran.pop() if len(ran) == 1 else sorted(ran))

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
