"""Lays out benchmarks/minigrid_ppo.py records as Tune trial directories, so that `rllib report`
reads them with the trials of `rllib train file` runs (same tuned examples, same result keys).

    python benchmarks/results_to_tune.py benchmarks/results/mt3_*_seed*.json --out docs/results/mt3/runs
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

import yaml

from rllib_moore.modules.config import NetworkConfig


def trial_dir(record: dict, out: Path) -> Path:
    """<out>/<experiment>/<method>_seed<N>/{params.json, result.json} from one benchmark record."""
    spec = next(iter(yaml.safe_load(Path(record["file"]).read_text()).values()))
    params = {**spec["config"], "env": spec["env"], "seed": record["seed"], "model_config": network_settings(record)}
    path = out / record["experiment"] / f"{record['model_config']['method']}_seed{record['seed']}"
    path.mkdir(parents=True, exist_ok=False)
    (path / "params.json").write_text(json.dumps(params, indent=1))
    lines = []
    for it in record["iterations"]:
        per_task = {task: {"episode_return_mean": r} for task, r in it["eval_return_per_task"].items()}
        lines.append(json.dumps({
            "training_iteration": it["iteration"], "num_env_steps_sampled_lifetime": it["env_steps"],
            "time_total_s": it["wall_s"], "config": params,
            "evaluation": {"env_runners": {"episode_return_mean": it["eval_return_mean"], "per_task": per_task,
                                           "num_env_steps_sampled": it["eval_env_steps"]}},
        }))
    (path / "result.json").write_text("\n".join(lines) + "\n")
    if record.get("provenance"):  # as a trial of `rllib train file` records it
        (path / "provenance.json").write_text(json.dumps([record["provenance"]], indent=1))
    return path


def network_settings(record: dict) -> dict:
    """The record's model_config without the keys RLlib's algorithm config adds to it (e.g. PPO's
    vf_share_layers): a trial's params.json holds only the settings given, so the report would
    otherwise label the records' methods apart from the same methods run by `rllib train file`."""
    ours = {f.name for f in fields(NetworkConfig)}
    return {key: value for key, value in record["model_config"].items() if key in ours}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", nargs="+", help="JSON files written by benchmarks/minigrid_ppo.py")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    for record in args.records:
        print(trial_dir(json.loads(Path(record).read_text()), Path(args.out)))


if __name__ == "__main__":
    main()
