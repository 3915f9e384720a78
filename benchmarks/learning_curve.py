"""The evaluation curve of one `rllib train file` trial as JSON: env steps, wall-clock, the
evaluation metric (mean and per task) at every iteration, the learner's losses, and where each
iteration's wall-clock went (sampling, updates, evaluation).

    python benchmarks/learning_curve.py ray_results/mt10-moore/<trial> --out benchmarks/results/mt10_moore_learning_45min.json

(benchmarks/results/mt10_moore_learning_45min.json is one such curve: a 45-minute MT10 run.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ray.rllib.utils.metrics import ENV_RUNNER_SAMPLING_TIMER, LEARNER_UPDATE_TIMER

from rllib_moore.algorithms.common import ITERATION_TOTAL


def time_split(result: dict) -> dict:
    """An iteration's wall-clock split, in seconds: sampling and updates are the exact sums over the
    iteration where the run logs them (`<timer>_iteration_s`: MTSAC's, and MTPPO's since it has its own
    training_step), else estimated as RLlib's per-call EMA x training_step calls (one sample call and
    one learner update each), which misjudges an iteration whose speed changes. Evaluation (RLlib's
    EMA over iterations) runs in parallel to training and overlaps the rest."""
    timers = result.get("timers") or {}
    calls = result.get("num_training_step_calls_per_iteration") or 0
    exact = f"{ENV_RUNNER_SAMPLING_TIMER}{ITERATION_TOTAL}" in timers

    def seconds(timer: str) -> float:
        return timers[timer + ITERATION_TOTAL] if exact else timers.get(timer, 0.0) * calls

    return {
        "iteration_s": result.get("time_this_iter_s"),
        "sampling_s": seconds(ENV_RUNNER_SAMPLING_TIMER),
        "updates_s": seconds(LEARNER_UPDATE_TIMER),
        "split": "exact" if exact else "estimate",
        "evaluation_s": timers.get("evaluation_iteration"),
        "training_step_calls": calls,
    }


def curve(trial_dir: Path) -> dict:
    """One row per iteration of the trial's result.json."""
    rows = []
    for line in (trial_dir / "result.json").read_text().splitlines():
        result = json.loads(line)
        ev = (result.get("evaluation") or {}).get("env_runners") or {}
        metric = "success_rate" if "success_rate_mean" in ev else "episode_return_mean"
        learner = (result.get("learners") or {}).get("default_policy") or {}
        rows.append({
            "iteration": result["training_iteration"],
            "env_steps": result["num_env_steps_sampled_lifetime"],
            "time_total_s": result["time_total_s"],
            f"eval_{metric}_mean": ev.get(f"{metric}_mean" if metric == "success_rate" else metric),
            "eval_per_task": {task: v.get(metric) for task, v in (ev.get("per_task") or {}).items()},
            "learner": {k: v for k, v in learner.items() if k.endswith(("loss", "_mean", "entropy"))},
            "time": time_split(result),
        })
    params = json.loads((trial_dir / "params.json").read_text())
    provenance = trial_dir / "provenance.json"  # the trial's package versions and git commit, per start
    return {"trial": trial_dir.name, "env": params.get("env"), "seed": params.get("seed"),
            "model_config": params.get("model_config"),
            "provenance": json.loads(provenance.read_text()) if provenance.is_file() else None, "iterations": rows}


def time_table(record: dict) -> str:
    """A markdown table of where each iteration's wall-clock went (time_split), one row an iteration."""
    lines = ["| iteration | env steps | wall s | sampling s | updates s | split | evaluation s (in parallel) | training_step calls |",
             "|---|---|---|---|---|---|---|---|"]
    for row in record["iterations"]:
        t = row["time"]
        lines.append(f"| {row['iteration']} | {int(row['env_steps']):,} | {t['iteration_s']:.0f} | {t['sampling_s']:.0f} "
                     f"| {t['updates_s']:.0f} | {t['split']} | {t['evaluation_s'] or 0:.0f} | {t['training_step_calls']:,} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trial_dir")
    parser.add_argument("--out", required=True)
    parser.add_argument("--table", help="also write time_table's markdown here")
    args = parser.parse_args()
    record = curve(Path(args.trial_dir))
    Path(args.out).write_text(json.dumps(record, indent=1))
    if args.table:
        Path(args.table).write_text(time_table(record) + "\n")
    for row in record["iterations"]:
        value = next(v for k, v in row.items() if k.startswith("eval_") and k.endswith("_mean"))
        print(f"it {row['iteration']:>3} {row['env_steps']:>9} steps {row['time_total_s']:>7.0f} s  eval {value}")


if __name__ == "__main__":
    main()
