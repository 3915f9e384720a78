"""The transfer setting, above the algorithms: which base run's checkpoint a transfer run starts from.

A transfer run trains on novel tasks with a finished run's experts, frozen (the loading, freezing and
checking is rllib_moore/modules/transfer.py). `model_config.transfer_from` is a checkpoint directory,
or in a YAML file `{experiment: NAME}`: the checkpoint of the trial of experiment NAME (earlier in the
same file) with the same seed and network, so each seed transfers from its own base run.
"""

from __future__ import annotations

import json
from pathlib import Path

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.methods import current_name, default_settings


def find_base_checkpoint(experiment_dir: str, config: dict) -> str:
    """The last checkpoint of the trial in experiment_dir with the config's seed and network."""
    wanted = _identity(config)
    matches = []
    for params in sorted(Path(experiment_dir).glob("*/params.json")):
        if _identity(json.loads(params.read_text())) == wanted:
            matches += sorted(params.parent.glob("checkpoint_*"))
    if not matches:
        raise ValueError(
            f"transfer_from: no checkpoint in {experiment_dir} of a trial with seed {wanted[0]} and "
            f"network {wanted[1:]}; run the base experiment with checkpoint_at_end first")
    return str(matches[-1])


def _identity(config: dict) -> tuple:
    """What a transfer run shares with its base run: seed, method, num_experts, heads."""
    model = config.get("model_config") or {}
    default = default_settings(model.get("method", NetworkConfig.method))
    return (config.get("seed"), current_name(model.get("method", default["method"])), model.get("num_experts", default["num_experts"]),
            model.get("heads", default["heads"]))
