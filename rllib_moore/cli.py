"""The `rllib` command: `rllib train file FILE.yaml`, `rllib evaluate CHECKPOINT`, `rllib list`.

Ray dropped its own `rllib` command (2.41); this one reads the same YAML schema as
RLlib's old tuned examples:

    <experiment name>:
      run: MTPPO                 # an algorithm of `rllib list`
      env: minigrid/MT3          # a task set of `rllib list`
      stop: {training_iteration: 100}
      config: {...}              # AlgorithmConfig fields; grid_search allowed anywhere
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path
from typing import Any

import yaml


from rllib_moore.errors import UsageError


# ---------------------------------------------------------------------------------------
# Reading and checking experiment files.


def load_experiments(path: str) -> dict[str, dict]:
    """The experiments of a YAML file, checked: {name: {run, env, stop, config, ...}}."""
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"experiment file '{path}' does not exist; give the path of a YAML file such as tuned_examples/minigrid_mt3_moore.yaml")
    try:
        experiments = yaml.safe_load(file.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise UsageError(f"'{path}' is not valid YAML{where}: {getattr(e, 'problem', e)}; fix the YAML syntax there")
    if not isinstance(experiments, dict) or not experiments:
        raise UsageError(f"'{path}' must map experiment names to {{run, env, stop, config}}; see README.md 'YAML schema'")
    for name, spec in experiments.items():
        check_experiment(name, spec)
        check_transfer_reference(name, spec, earlier=list(experiments)[: list(experiments).index(name)])
    return experiments


def check_transfer_reference(name: str, spec: dict, earlier: list[str]) -> None:
    """`transfer_from: {experiment: NAME}` must name an experiment that runs earlier in the file."""
    for variant in expand_grid(spec.get("config") or {}):
        ref = (variant.get("model_config") or {}).get("transfer_from")
        if isinstance(ref, dict) and (set(ref) != {"experiment"} or ref["experiment"] not in earlier):
            raise UsageError(
                f"experiment '{name}': transfer_from {ref} must be {{experiment: NAME}} with NAME an "
                f"experiment earlier in the file ({', '.join(earlier) or 'none'}), or a checkpoint path")


def check_experiment(name: str, spec: Any) -> None:
    """Raises UsageError for anything in one experiment that cannot run."""
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.envs.multitask import TASK_SET_BUILDERS, get_task_set, unknown_name_message

    if not isinstance(spec, dict):
        raise UsageError(f"experiment '{name}' must be a mapping with run, env, stop and config keys")
    unknown = set(spec) - {"run", "env", "stop", "config", "checkpoint_config", "num_samples"}
    if unknown:
        raise UsageError(f"experiment '{name}' has unknown key(s) {sorted(unknown)}; use run, env, stop, config, checkpoint_config, num_samples")
    if "run" not in spec:
        raise UsageError(f"experiment '{name}' has no 'run'; add 'run: MTPPO' (algorithms: {', '.join(ALGORITHMS)})")
    if spec["run"] not in ALGORITHMS:
        raise UsageError(f"experiment '{name}': {unknown_name_message('run', spec['run'], list(ALGORITHMS))}")
    config = spec.get("config") or {}
    if not isinstance(config, dict):
        raise UsageError(f"experiment '{name}': 'config' must be a mapping of AlgorithmConfig fields")
    env = spec.get("env", config.get("env"))
    if env is None:
        raise UsageError(f"experiment '{name}' has no 'env'; add e.g. 'env: minigrid/MT3' (see `rllib list`)")
    for variant in expand_grid(config):
        tasks = (variant.get("env_config") or {}).get("tasks")
        try:
            if not tasks and env not in TASK_SET_BUILDERS:
                raise ValueError(unknown_name_message("env", env, list(TASK_SET_BUILDERS)))
            task_set = get_task_set(env, tasks, seed=(variant.get("env_config") or {}).get("benchmark_seed", 0))
            check_model_config(variant.get("model_config") or {}, task_set)
            default = ALGORITHMS[spec["run"]].get_default_config()
            for key in variant:
                if key not in ("model_config", "env") and not hasattr(default, key):
                    raise ValueError(unknown_name_message("config key", key, sorted(k for k in vars(default) if not k.startswith("_"))))
            default.update_from_dict(variant)
            logging.disable(logging.WARNING)  # RLlib's validate() warns about its API stack
            try:
                default.environment(env, env_config=variant.get("env_config") or {}).validate()  # e.g. task balance
            finally:
                logging.disable(logging.NOTSET)
            if isinstance((variant.get("model_config") or {}).get("transfer_from"), str):
                default.environment(env).get_rl_module_spec(env=task_set.make(0)).build()  # loads and checks the experts
        except (ValueError, TypeError, AttributeError) as e:
            raise UsageError(f"experiment '{name}': {str(e).strip().splitlines()[0]}")
    known_checkpoint = {"checkpoint_frequency", "checkpoint_freq", "checkpoint_at_end", "num_to_keep", "keep_checkpoints_num"}
    if not isinstance(spec.get("checkpoint_config") or {}, dict) or set(spec.get("checkpoint_config") or {}) - known_checkpoint:
        raise UsageError(f"experiment '{name}': checkpoint_config {spec.get('checkpoint_config')} is invalid; use a mapping of {', '.join(sorted(known_checkpoint))}")
    stop = spec.get("stop", {})
    if not isinstance(stop, dict):
        raise UsageError(f"experiment '{name}': 'stop' must be a mapping such as {{training_iteration: 100}}")


def check_model_config(model_config: dict, task_set) -> None:
    """The network settings are valid for this task set (method, heads, num_experts)."""
    import gymnasium as gym
    import numpy as np

    from rllib_moore.modules.config import NetworkConfig, check_num_experts
    from rllib_moore.modules.ppo_module import build_experts

    cfg = NetworkConfig.from_model_config(model_config)
    if cfg.method == "moore":
        obs_space = gym.spaces.Box(-np.inf, np.inf, task_set.observation_shape())
        check_num_experts(cfg, build_experts(obs_space, 1).out_dim)


def expand_grid(config: Any) -> list[dict]:
    """Every combination of the grid_search values in a (nested) config dict."""
    if isinstance(config, dict):
        if set(config) == {"grid_search"}:
            return [v for option in config["grid_search"] for v in expand_grid(option)]
        variants: list[dict] = [{}]
        for key, value in config.items():
            variants = [{**v, key: option} for v in variants for option in expand_grid(value)]
        return variants
    if isinstance(config, list):
        variants = [[]]
        for value in config:
            variants = [v + [option] for v in variants for option in expand_grid(value)]
        return variants
    return [config]


# ---------------------------------------------------------------------------------------
# rllib train file


def apply_command_line_overrides(experiments: dict[str, dict], args: argparse.Namespace) -> None:
    """--num-seeds (seeds 0..N-1) and --config (keys merged into every config), then checked again."""
    if args.num_seeds is not None and args.num_seeds < 1:
        raise UsageError(f"--num-seeds {args.num_seeds} is invalid; use --num-seeds 1 or more")
    override = parse_json_object("--config", args.config, '{"seed": 1}') if args.config is not None else {}
    if args.num_seeds is not None:
        override["seed"] = {"grid_search": list(range(args.num_seeds))}
    if override:
        for name, spec in experiments.items():
            spec["config"] = merge_config(spec.get("config") or {}, override)
            check_experiment(name, spec)


def train(args: argparse.Namespace) -> int:
    """Runs the experiments of a YAML file with Ray Tune."""
    experiments = load_experiments(args.file)
    apply_command_line_overrides(experiments, args)
    stop_override = None
    if args.stop is not None:
        stop_override = parse_json_object("--stop", args.stop, '{"training_iteration": 2}')
    storage = Path(args.storage_path or Path.cwd() / "ray_results").expanduser().resolve()
    for name in experiments:
        exp_dir = storage / name
        if args.resume and not exp_dir.is_dir():
            raise UsageError(f"--resume: no experiment '{name}' in {storage}; run it first without --resume, or pass its --storage-path")
        if not args.resume and exp_dir.exists() and any(exp_dir.iterdir()):
            raise UsageError(
                f"results directory {exp_dir} already exists; pass --resume to continue it, "
                f"or --storage-path DIR for a new one (nothing was overwritten)"
            )

    if not args.ray_address:
        for name, spec in experiments.items():
            check_trials_fit(name, spec, args)

    # Tune saves the experiment state that --resume reads at most every 10 s by default: a kill
    # could then lose the iterations since. Every 2 s keeps a kill's loss to the last iteration.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    import ray
    from ray import tune

    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.envs import register_envs

    ray.init(  # "local": a new instance, even where `ray start` left a cluster on this machine
        address=args.ray_address or "local", num_cpus=args.ray_num_cpus, num_gpus=args.ray_num_gpus,
        include_dashboard=False, log_to_driver=args.verbose > 0,
        runtime_env={"env_vars": {"RAY_DEDUP_LOGS": "0"}} if args.ray_address else None,
    )
    register_envs()
    failed = False
    for name, spec in experiments.items():
        algo_cls = ALGORITHMS[spec["run"]]
        param_space = trial_param_space(algo_cls, spec, args, storage)
        run_config = tune.RunConfig(
            name=name,
            storage_path=str(storage),
            stop=stop_override if stop_override is not None else spec.get("stop", {}),
            checkpoint_config=checkpoint_config(spec, args),
            callbacks=[_make_progress_printer()()],
            verbose=1 if args.verbose > 0 else 0,
        )
        exp_path = str(storage / name)
        if args.resume:
            tuner = tune.Tuner.restore(exp_path, trainable=algo_cls, resume_errored=True)
        else:
            tuner = tune.Tuner(
                algo_cls, param_space=param_space, run_config=run_config,
                tune_config=tune.TuneConfig(num_samples=spec.get("num_samples", 1),
                                            max_concurrent_trials=args.max_concurrent_trials),
            )
        results = tuner.fit()
        print(f"{name}: results in {exp_path}")
        for result in results:
            if result.error:
                failed = True
                print(f"{name}: trial failed: {str(result.error).strip().splitlines()[-1]}", file=sys.stderr)
    ray.shutdown()
    return 1 if failed else 0


def checkpoint_config(spec: dict, args: argparse.Namespace):
    """The experiment's checkpoint_config (RLlib's old names accepted), the command line's flags on top."""
    from ray import tune

    names = {"checkpoint_freq": "checkpoint_frequency", "keep_checkpoints_num": "num_to_keep"}
    given = {names.get(k, k): v for k, v in (spec.get("checkpoint_config") or {}).items()}
    if args.checkpoint_freq:
        given["checkpoint_frequency"] = args.checkpoint_freq
    if args.checkpoint_at_end:
        given["checkpoint_at_end"] = True
    if args.keep_checkpoints_num is not None:
        given["num_to_keep"] = args.keep_checkpoints_num
    return tune.CheckpointConfig(**given)


def parse_json_object(option: str, text: str, example: str) -> dict:
    """The JSON object given to a command-line option, or a UsageError."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, dict):
        raise UsageError(f"{option} {text!r} is not a JSON object; use e.g. {option} '{example}'")
    return value


def merge_config(config: dict, override: dict) -> dict:
    """config with override's keys set; nested mappings (model_config, env_config) are merged."""
    merged = dict(config)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and "grid_search" not in value:
            merged[key] = merge_config(merged[key], value)
        else:
            merged[key] = value
    return merged


def resolve_transfer_references(config: Any, storage: Path) -> Any:
    """Turns every `transfer_from: {experiment: NAME}` into a Tune sample_from that finds, for each
    trial, the checkpoint of NAME's trial with the same seed and network."""
    from ray import tune

    from rllib_moore.transfer import find_base_checkpoint

    if isinstance(config, dict):
        if set(config) == {"experiment"}:
            base_dir = str(storage / config["experiment"])
            return tune.sample_from(lambda spec: find_base_checkpoint(base_dir, spec.config))
        return {k: resolve_transfer_references(v, storage) for k, v in config.items()}
    if isinstance(config, list):
        return [resolve_transfer_references(v, storage) for v in config]
    return config


def trial_param_space(algo_cls, spec: dict, args: argparse.Namespace, storage: Path) -> dict:
    """The Tune param_space of one experiment: the file's config plus the CLI's settings."""
    return resolve_transfer_references(config_with_cli_settings(spec, args), storage)


def config_with_cli_settings(spec: dict, args: argparse.Namespace) -> dict:
    """The file's config with its env and the command line's settings (--local-mode, --ray-num-gpus)."""
    config = dict(spec.get("config") or {})
    config["env"] = spec.get("env", config.get("env"))
    if args.local_mode:
        config.update(num_env_runners=0, evaluation_num_env_runners=0, evaluation_parallel_to_training=False)
    if args.ray_num_gpus and "num_gpus_per_learner" not in config:
        config["num_gpus_per_learner"] = 1
    return config


def check_trials_fit(name: str, spec: dict, args: argparse.Namespace) -> None:
    """Raises UsageError if a trial needs more CPUs (or GPUs) than the local Ray instance will
    have: Tune would otherwise leave it pending forever. Checks CPUs against --ray-num-cpus or
    this machine's count (Ray's own count is never higher), GPUs only against --ray-num-gpus."""
    from rllib_moore.algorithms import ALGORITHMS

    available = {"CPU": args.ray_num_cpus or os.cpu_count() or 1}
    if args.ray_num_gpus is not None:
        available["GPU"] = args.ray_num_gpus
    option = {"CPU": "--ray-num-cpus", "GPU": "--ray-num-gpus"}
    logging.disable(logging.WARNING)  # RLlib's validate() warns about its API stack
    try:
        needs = [ALGORITHMS[spec["run"]].default_resource_request(variant).required_resources
                 for variant in expand_grid(config_with_cli_settings(spec, args))]
    finally:
        logging.disable(logging.NOTSET)
    for need in needs:
        for kind, have in available.items():
            if need.get(kind, 0) > have:
                raise UsageError(
                    f"experiment '{name}': a trial needs {need[kind]:g} {kind}s (main process, env runners, "
                    f"learners) but the local Ray instance has {have:g}; pass {option[kind]} "
                    f"{math.ceil(need[kind])}, or lower num_env_runners, evaluation_num_env_runners or num_learners"
                )


def _make_progress_printer():
    from ray.tune import Callback

    class ProgressPrinter(Callback):
        """One line per iteration: env steps, evaluation mean and per-task returns."""

        def on_trial_result(self, iteration, trials, trial, result, **info):
            print(format_progress(str(trial), result), flush=True)

    return ProgressPrinter


def format_progress(trial: str, result: dict) -> str:
    """'trial | it 3 | 18000 steps | eval 0.31 (LavaGapS7 0.52, ...) | train 0.20 | 12.1 s'."""
    ev = (result.get("evaluation") or {}).get("env_runners") or {}
    tr = result.get("env_runners") or {}
    parts = [trial, f"it {result.get('training_iteration')}",
             f"{int(result.get('num_env_steps_sampled_lifetime', 0))} steps"]
    per_task = ordered_by_task(ev.get("per_task") or {}, result.get("config") or {})
    if "episode_return_mean" in ev:
        key = "success_rate" if "success_rate_mean" in ev else "episode_return_mean"
        tasks = ", ".join(f"{k} {v.get(key, float('nan')):.2f}" for k, v in per_task.items())
        head = f"eval success {ev['success_rate_mean']:.2f}" if key == "success_rate" else f"eval return {ev['episode_return_mean']:.3f}"
        parts.append(f"{head} ({tasks})")
    if "episode_return_mean" in tr:
        parts.append(f"train return {tr['episode_return_mean']:.3f}")
    parts.append(f"{result.get('time_this_iter_s', 0.0):.1f} s")
    return " | ".join(parts)


def ordered_by_task(per_task: dict, config: dict) -> dict:
    """per_task in the task set's order (the metrics arrive in any order); unknown names last."""
    from rllib_moore.envs.multitask import task_set_of

    try:
        order = {name: i for i, name in enumerate(task_set_of(config).task_names)}
    except (KeyError, ValueError, TypeError):
        order = {}
    return dict(sorted(per_task.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


# ---------------------------------------------------------------------------------------
# rllib evaluate / rllib list


def evaluate(args: argparse.Namespace) -> int:
    """Rolls out a checkpoint's policy with the paper's evaluation; prints per-task results."""
    from rllib_moore.checkpoints import load_policy

    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes} is invalid; use --episodes 1 or more")
    policy = load_policy(args.checkpoint)
    try:
        results = policy.evaluate(episodes_per_task=args.episodes, seed=args.seed, protocol=args.protocol)
    except ValueError as e:
        raise UsageError(str(e))
    print(json.dumps(results, indent=2) if args.json else format_evaluation(results))
    return 0


def format_evaluation(results: dict) -> str:
    """A table: task, mean return (and success rate), then the mean over tasks."""
    lines = [f"{'task':<28} {'return':>8}" + (f" {'success':>8}" if "success_rate_mean" in results else "")]
    for task, r in results["per_task"].items():
        line = f"{task:<28} {r['episode_return_mean']:>8.3f}"
        if "success_rate" in r:
            line += f" {r['success_rate']:>8.2f}"
        lines.append(line)
    mean = f"{'mean over tasks':<28} {results['episode_return_mean']:>8.3f}"
    if "success_rate_mean" in results:
        mean += f" {results['success_rate_mean']:>8.2f}"
    lines.append(mean)
    lines.append(f"({results['num_episodes']} episodes, {results['num_env_steps_sampled']} env steps)")
    return "\n".join(lines)


def list_things(args: argparse.Namespace) -> int:
    """Prints the task sets, methods, head kinds and algorithms."""
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.envs.multitask import TASK_SET_BUILDERS, get_task_set
    from rllib_moore.modules.config import HEAD_KINDS, METHODS

    print("task sets (env):")
    for name in TASK_SET_BUILDERS:
        names = get_task_set(name).task_names
        shown = ", ".join(names[:10]) + (f", ... ({len(names)} tasks)" if len(names) > 10 else "")
        print(f"  {name:<20} {shown}")
    print("  or any list of gymnasium ids: config.env_config.tasks: [MiniGrid-Empty-5x5-v0, ...]")
    print(f"methods (model_config.method): {', '.join(METHODS)}")
    print(f"heads (model_config.heads): {', '.join(HEAD_KINDS)}")
    print(f"algorithms (run): {', '.join(ALGORITHMS)}")
    return 0


def report(args: argparse.Namespace) -> int:
    """Writes a sweep's figures and summary.md (rllib_moore.analysis); prints the summary."""
    from rllib_moore.analysis.report import make_report

    result = make_report(args.results_dir, out=args.out, metric=args.metric, marks=args.marks, checkpoint=args.checkpoint)
    print(result.summary)
    print("wrote " + ", ".join(str(path) for path in result.files))
    return 0


# ---------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rllib", description="rllib-moore: multi-task RL with MOORE on Ray RLlib")
    sub = parser.add_subparsers(dest="command", required=True)

    tr = sub.add_parser("train", help="train from a YAML experiment file: rllib train file FILE.yaml")
    tr_sub = tr.add_subparsers(dest="source", required=True)
    f = tr_sub.add_parser("file", help="run the experiments of a YAML file")
    f.add_argument("file", help="YAML file: {name: {run, env, stop, config}}")
    f.add_argument("--stop", help="JSON stop criteria that replace the file's, e.g. '{\"training_iteration\": 2}'")
    f.add_argument("--config", help="JSON config keys that override the file's in every experiment, e.g. '{\"seed\": 1}'")
    f.add_argument("--num-seeds", type=int, help="run seeds 0..N-1 in every experiment (replaces the file's seeds)")
    f.add_argument("--local-mode", action="store_true", help="sample in the driver (no env runner actors)")
    f.add_argument("--ray-address", help="address of an existing Ray cluster")
    f.add_argument("--ray-num-cpus", type=int, help="CPUs for a local Ray instance")
    f.add_argument("--ray-num-gpus", type=int, help="GPUs for a local Ray instance (also puts the learner on a GPU)")
    f.add_argument("--checkpoint-freq", type=int, default=0, help="checkpoint every N iterations (0: never)")
    f.add_argument("--checkpoint-at-end", action="store_true", help="checkpoint when a trial ends")
    f.add_argument("--keep-checkpoints-num", type=int, default=None, help="keep only the N latest checkpoints")
    f.add_argument("--storage-path", help="results directory (default ./ray_results)")
    f.add_argument("--max-concurrent-trials", type=int, default=None, help="trials running at once")
    f.add_argument("--resume", action="store_true", help="continue the experiment in --storage-path")
    f.add_argument("-v", "--verbose", action="count", default=0, help="more output (Ray and Tune logs)")
    f.set_defaults(func=train)

    ev = sub.add_parser("evaluate", help="evaluate a checkpoint: per-task returns and success")
    ev.add_argument("checkpoint", help="a checkpoint directory written by `rllib train file`")
    ev.add_argument("--episodes", type=int, default=None,
                    help="episodes per task (default: the run's, 16 MiniGrid / 10 MetaWorld; 50 for --protocol metaworld)")
    ev.add_argument("--protocol", choices=("paper", "metaworld"), default="paper",
                    help="paper: the paper's evaluation; metaworld: metaworld.evaluation (Meta-World task sets)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the evaluation envs and actions")
    ev.add_argument("--json", action="store_true", help="print the results as JSON")
    ev.set_defaults(func=evaluate)

    ls = sub.add_parser("list", help="list task sets, methods and algorithms")
    ls.set_defaults(func=list_things)

    rp = sub.add_parser("report", help="figures and a Markdown summary of a sweep's results")
    rp.add_argument("results_dir", help="an experiment directory written by `rllib train file`, or a storage directory of several")
    rp.add_argument("--out", help="output directory (default RESULTS_DIR/report)")
    rp.add_argument("--metric", help="result key (default evaluation/env_runners/success_rate_mean if present, else .../episode_return_mean)")
    rp.add_argument("--marks", help="env steps of the table's columns, e.g. 100000,300000,600000 (default: 5 up to the shortest run's end)")
    rp.add_argument("--checkpoint", help="a trial checkpoint: also the task-weight PCA and the experts' mean |cosine|")
    rp.set_defaults(func=report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "verbose", 0) == 0:
        logging.getLogger("ray").setLevel(logging.ERROR)
        os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    try:
        return args.func(args)
    except UsageError as e:
        print(f"rllib: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
