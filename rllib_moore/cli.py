"""The `rllib` command: `rllib train file FILE.yaml`, `rllib evaluate CHECKPOINT`, `rllib list`.

Ray dropped its own `rllib` command (2.41); this one reads the same YAML schema as RLlib's old
tuned examples. The schema, its grids, the overrides and every check are rllib_moore/spec.py's;
this module parses the command line, runs Tune and prints.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shlex
import signal
import sys
from pathlib import Path

from rllib_moore.errors import UsageError

# Each command imports what it needs when it runs: `rllib report` and `rllib list` start without
# the algorithms, Ray and Tune, and a bad path, option or YAML file is refused at once (spec.py
# loads the algorithms only to check an experiment's run and config).


# ---------------------------------------------------------------------------------------
# rllib train file


def train(args: argparse.Namespace) -> int:
    """Runs the experiments of a YAML file with Ray Tune."""
    from rllib_moore import spec as spec_lib

    overrides = spec_lib.Overrides(
        config=spec_lib.parse_json_object("--config", args.config, '{"seed": 1}') if args.config is not None else None,
        stop=spec_lib.parse_json_object("--stop", args.stop, '{"training_iteration": 2}') if args.stop is not None else None,
        num_seeds=args.num_seeds,
    )
    experiments = spec_lib.load_experiments(args.file, overrides)
    storage = Path(args.storage_path or Path.cwd() / "ray_results").expanduser().resolve()
    experiments = spec_lib.select_experiments(experiments, _names(args.experiments), storage)
    if args.resume and not any((storage / name).is_dir() for name in experiments):
        names = ", ".join(f"'{name}'" for name in experiments)
        raise UsageError(f"--resume: no experiment of this file ({names}) in {storage}; run it first without --resume, or pass its --storage-path")
    with contextlib.ExitStack() as locks:
        # Each experiment's lock, held until the run ends: an existing directory's first, so that a run
        # in progress is named as such; then, once every check passed, the new directories'.
        locked = set()
        for name, spec in experiments.items():
            if (storage / name).is_dir():
                locks.enter_context(experiment_lock(storage / name, name))
                locked.add(name)
            check_experiment_dir(storage / name, name, spec, args)
        if not args.ray_address:
            for name, spec in experiments.items():
                spec_lib.check_trials_fit(name, spec, num_cpus=args.ray_num_cpus or os.cpu_count() or 1,
                                          num_gpus=args.ray_num_gpus, local_mode=args.local_mode)
        for name, spec in experiments.items():
            if name not in locked:
                locks.enter_context(experiment_lock(storage / name, name))
                check_experiment_dir(storage / name, name, spec, args)  # again: a run may have started it meanwhile
        return run_experiments(experiments, storage, args)


def check_experiment_dir(exp_dir: Path, name: str, spec: dict, args: argparse.Namespace) -> None:
    """UsageError where the experiment's directory holds results and this is not a --resume, or
    where the --resume changes what the experiment started with."""
    if args.resume and exp_dir.is_dir():
        check_resumed_as_started(exp_dir, name, started_as(spec, args))
    if not args.resume and exp_dir.exists() and any(p.name != STARTED_AS_FILE for p in exp_dir.iterdir()):
        raise UsageError(
            f"results directory {exp_dir} already exists; pass --resume to continue it, "
            f"or --storage-path DIR for a new one (nothing was overwritten)"
        )


def run_experiments(experiments: dict[str, dict], storage: Path, args: argparse.Namespace) -> int:
    """Starts Ray and runs the experiments one after the other; the exit status."""
    from rllib_moore import spec as spec_lib

    # Tune saves the experiment state that --resume reads at most every 10 s by default: a kill
    # could then lose the iterations since. Every 2 s keeps a kill's loss to the last iteration.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    import ray

    from rllib_moore.envs import register_envs

    ray.init(  # "local": a new instance, even where `ray start` left a cluster on this machine
        address=args.ray_address or "local", num_cpus=args.ray_num_cpus, num_gpus=args.ray_num_gpus,
        include_dashboard=False, log_to_driver=args.verbose > 0,
        runtime_env={"env_vars": {"RAY_DEDUP_LOGS": "0"}} if args.ray_address else None,
    )
    register_envs()
    failed, signals = False, []
    with stopping_as_ctrl_c(signals):  # after ray.init: it replaces Ray's SIGTERM handler
        for name, spec in experiments.items():
            exp_path = str(storage / name)
            # Ctrl-C: Tune stops every trial at once, keeps the checkpoints it had recorded (a checkpoint
            # is recorded only once written in full) and saves its experiment state; a second Ctrl-C
            # skips that save, which then is the one of at most TUNE_GLOBAL_CHECKPOINT_S before.
            # SIGTERM and SIGHUP do the same (stopping_as_ctrl_c).
            try:
                results = tuner_of(name, spec, storage, args).fit()
                interrupted = not experiment_finished(exp_path, spec_lib.num_trials(spec))
            except KeyboardInterrupt:
                interrupted = True
            if interrupted:
                print(f"rllib: interrupted; resume with: {resume_command(args, storage)}", flush=True)
                ray.shutdown()
                return 128 + (signals[0] if signals else signal.SIGINT)
            print(f"{name}: results in {exp_path}")
            for result in results:
                if result.error:
                    failed = True
                    print(f"{name}: trial failed: {str(result.error).strip().splitlines()[-1]}", file=sys.stderr)
        ray.shutdown()
    return 1 if failed else 0


def tuner_of(name: str, spec: dict, storage: Path, args: argparse.Namespace):
    """The experiment's tune.Tuner: restored where --resume finds its state, else new."""
    from ray import tune

    from rllib_moore import spec as spec_lib
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.checkpoints import final_evaluation_callback

    algo_cls = ALGORITHMS[spec["run"]]
    param_space = spec_lib.param_space(spec, storage, local_mode=args.local_mode, num_gpus=args.ray_num_gpus)
    exp_path = str(storage / name)
    # --resume continues the file: its finished experiments end at once, the interrupted one goes
    # on from its checkpoints, the ones it had not reached start.
    if args.resume and tune.Tuner.can_restore(exp_path):
        # Tune does not save the param_space: without it again, the trials it creates after the
        # restore keep the placeholders of their transfer references (sample_from) unresolved.
        return tune.Tuner.restore(exp_path, trainable=algo_cls, param_space=param_space, resume_errored=True)
    Path(exp_path).mkdir(parents=True, exist_ok=True)
    (Path(exp_path) / STARTED_AS_FILE).write_text(json.dumps(started_as(spec, args), indent=1, sort_keys=True))
    run_config = tune.RunConfig(
        name=name,
        storage_path=str(storage),
        stop=spec.get("stop", {}),
        checkpoint_config=checkpoint_config(spec, args),
        callbacks=[_make_progress_printer()(), final_evaluation_callback()],
        verbose=1 if args.verbose > 0 else 0,
    )
    return tune.Tuner(
        algo_cls, param_space=param_space, run_config=run_config,
        tune_config=tune.TuneConfig(num_samples=spec.get("num_samples", 1),
                                    max_concurrent_trials=args.max_concurrent_trials),
    )


@contextlib.contextmanager
def stopping_as_ctrl_c(signals: list[int]):
    """In the block, SIGTERM (what `kill`, Kubernetes and batch schedulers send before a kill) and SIGHUP
    (the terminal went away) do what Ctrl-C does: the first goes to the SIGINT handler (Tune's, which
    stops the run), a second raises KeyboardInterrupt at once. `signals` gets their numbers. A SIGHUP
    ignored when the command started (nohup) stays ignored."""

    def stop(signum, frame):
        first = not signals
        signals.append(signum)
        on_sigint = signal.getsignal(signal.SIGINT)
        if first and callable(on_sigint):
            on_sigint(signal.SIGINT, frame)
        else:
            raise KeyboardInterrupt

    caught = [sig for sig in (signal.SIGTERM, signal.SIGHUP) if signal.getsignal(sig) is not signal.SIG_IGN]
    before = {sig: signal.signal(sig, stop) for sig in caught}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def resume_command(args: argparse.Namespace, storage: Path) -> str:
    """The `rllib train file` command line of args with --resume, runnable from any directory."""
    options = [
        ("--experiments", args.experiments), ("--stop", args.stop), ("--config", args.config), ("--num-seeds", args.num_seeds),
        ("--ray-address", args.ray_address), ("--ray-num-cpus", args.ray_num_cpus), ("--ray-num-gpus", args.ray_num_gpus),
        ("--checkpoint-freq", args.checkpoint_freq or None), ("--keep-checkpoints-num", args.keep_checkpoints_num),
        ("--max-concurrent-trials", args.max_concurrent_trials), ("--storage-path", str(storage)),
    ]
    words = ["rllib", "train", "file", str(Path(args.file).expanduser().resolve())]
    words += [word for option, value in options if value is not None for word in (option, str(value))]
    words += [flag for flag, on in (("--local-mode", args.local_mode), ("--checkpoint-at-end", args.checkpoint_at_end)) if on]
    return shlex.join(words + ["-v"] * args.verbose + ["--resume"])


def _names(option: str | None) -> list[str] | None:
    return None if option is None else [name.strip() for name in option.split(",") if name.strip()]


def experiment_finished(exp_path: str, num_trials: int) -> bool:
    """Whether the experiment's saved state holds all its trials, each finished or failed: a Ctrl-C
    between two trials leaves every trial it made finished and the rest not made."""
    from ray.tune import ExperimentAnalysis

    trials = ExperimentAnalysis(exp_path).trials
    return len(trials) >= num_trials and all(t.status in ("TERMINATED", "ERROR") for t in trials)


def checkpoint_config(spec: dict, args: argparse.Namespace):
    """The experiment's tune.CheckpointConfig (checkpoint_kwargs)."""
    from ray import tune

    return tune.CheckpointConfig(**checkpoint_kwargs(spec, args))


def checkpoint_kwargs(spec: dict, args: argparse.Namespace) -> dict:
    """The experiment's checkpoint_config (RLlib's old names accepted), the command line's flags on top."""
    from rllib_moore import spec as spec_lib

    given = spec_lib.checkpoint_config_kwargs(spec)
    if args.checkpoint_freq:
        given["checkpoint_frequency"] = args.checkpoint_freq
    if args.checkpoint_at_end:
        given["checkpoint_at_end"] = True
    if args.keep_checkpoints_num is not None:
        given["num_to_keep"] = args.keep_checkpoints_num
    return given


# <experiment dir>/started_as.json: what the experiment's first start gave Tune (started_as).
STARTED_AS_FILE = "started_as.json"
# <storage>/<experiment>.rllib.lock: locked (flock) by the `rllib train file` that runs the experiment;
# holds its PID. Beside the experiment's directory, not in it: an experiment not reached yet has none.
LOCK_SUFFIX = ".rllib.lock"


def lock_file(exp_dir: Path) -> Path:
    """The lock file of the experiment whose directory is exp_dir."""
    return exp_dir.parent / f"{exp_dir.name}{LOCK_SUFFIX}"


@contextlib.contextmanager
def experiment_lock(exp_dir: Path, name: str):
    """Holds the experiment's lock in the block (the OS lets go when the process ends, however it
    ends: a killed run's lock file never blocks a resume); UsageError naming the PID of another holder."""
    import fcntl

    try:
        exp_dir.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock_file(exp_dir), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise UsageError(f"cannot write in {exp_dir.parent} ({e.strerror}); pass a --storage-path you can write to") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "not yet written"
            raise UsageError(
                f"experiment '{name}' in {exp_dir.parent} is being run by another rllib train file (PID {holder}); "
                f"wait for it to end (or stop it and --resume), or pass another --storage-path (nothing was changed)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def started_as(spec: dict, args: argparse.Namespace) -> dict:
    """What Tune keeps of an experiment from its first start and a resume cannot change: its
    trials' configs, stop criteria, checkpointing, concurrency (as JSON holds them)."""
    from rllib_moore import spec as spec_lib

    return json.loads(json.dumps({
        "run": spec["run"],
        "config": spec_lib.config_with_run_options(spec, local_mode=args.local_mode, num_gpus=args.ray_num_gpus),
        "num_samples": spec.get("num_samples", 1),
        "stop": spec.get("stop", {}),
        "checkpoint_config": checkpoint_kwargs(spec, args),
        "max_concurrent_trials": args.max_concurrent_trials,
    }))


def check_resumed_as_started(exp_dir: Path, name: str, now: dict) -> None:
    """UsageError where --resume would change what the experiment started with: Tune would go on
    as it started and silently ignore the change. An experiment started without the record passes."""
    record = exp_dir / STARTED_AS_FILE
    if not record.is_file():
        return
    then = json.loads(record.read_text())
    shared = [key for key in now if key in then]  # a record of an older version may lack a key
    difference = _first_difference({k: then[k] for k in shared}, {k: now[k] for k in shared})
    if difference:
        where, was, given = difference
        raise UsageError(
            f"--resume: experiment '{name}' started with {where} = {_short_json(was)}, this command gives "
            f"{_short_json(given)}; a resumed experiment keeps what it started with, so resume with the first "
            f"run's file and options (the command rllib printed when it stopped), or start a new --storage-path "
            f"(nothing was changed)")


def _first_difference(then, now, where: str = "") -> tuple[str, object, object] | None:
    """(dotted key, old value, new value) of the first leaf where two JSON values differ, else None."""
    if isinstance(then, dict) and isinstance(now, dict):
        for key in sorted(set(then) | set(now)):
            found = _first_difference(then.get(key, _UNSET), now.get(key, _UNSET), f"{where}.{key}" if where else key)
            if found:
                return found
        return None
    return None if then == now else (where, then, now)


_UNSET = "(not set)"


def _short_json(value) -> str:
    text = value if value is _UNSET else json.dumps(value, sort_keys=True, separators=(",", ":"))
    return text if len(text) <= 160 else text[:157] + "..."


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
    from rllib_moore.modules.config import HEAD_KINDS
    from rllib_moore.modules.methods import METHODS

    print("task sets (env):")
    for name in TASK_SET_BUILDERS:
        names = get_task_set(name).task_names
        shown = ", ".join(names[:10]) + (f", ... ({len(names)} tasks)" if len(names) > 10 else "")
        print(f"  {name:<20} {shown}")
    print("  or any list of gymnasium ids: config.env_config.tasks: [MiniGrid-Empty-5x5-v0, ...]")
    print("methods (model_config.method):")
    for m in METHODS.values():
        print(f"  {m.name:<20} {m.summary}")
    print(f"heads (model_config.heads): {', '.join(HEAD_KINDS)}")
    print(f"algorithms (run): {', '.join(ALGORITHMS)}")
    if args.params:
        print()
        print(format_parameter_counts())
    return 0


# The rows of `rllib list --params`: per task set, its algorithm, the experts of its tuned examples
# (tuned_examples/), and the task set whose first task gives the spaces (MT50 has MT10's Sawyer
# arm and 39-d states: building MT50 takes a minute); then the baselines that differ from a
# method's default network by more than k.
PARAMS_TASK_SETS = {
    "metaworld/MT10-rand": ("MTSAC", 4, "metaworld/MT10-rand"),
    "metaworld/MT50-rand": ("MTSAC", 6, "metaworld/MT10-rand"),
    "minigrid/MT3": ("MTPPO", 2, "minigrid/MT3"),
}
PARAMS_BASELINES = {  # the one-expert network (modules/moore.py's SINGLE_EXPERT) with these settings
    "MTSAC": {"mtsac": {"heads": "single", "task_id_in_input": True},
              "mtmhsac": {"heads": "multi", "task_id_in_input": True}},
    "MTPPO": {},  # MTPPO is the one-expert method's default network
}


def parameter_counts(algorithm: str, env: str, model_config: dict, spaces: dict | None = None) -> tuple[int, int]:
    """(the actor's, the critics' together) parameter counts of the RLModule the config builds
    (MTSAC: its twin Q critics, no target copies or temperatures; MTPPO: its value critic);
    spaces: _spaces(env), where the caller has them."""
    from rllib_moore.algorithms import ALGORITHMS

    config = ALGORITHMS[algorithm].get_default_config().environment(env).rl_module(model_config=model_config)
    module = config.get_rl_module_spec(spaces=spaces or _spaces(env)).build()
    critics = [module.critic] + ([module.critic_twin] if hasattr(module, "critic_twin") else [])
    return _numel(module.actor), sum(_numel(c) for c in critics)


def _spaces(env: str, like: str | None = None) -> dict:
    """{module id: (observation space, action space)} of the task set `env`, read from the first
    task of `like` (a task set of the same observations and actions; default: env itself)."""
    import gymnasium as gym
    from ray.rllib.core import DEFAULT_MODULE_ID

    from rllib_moore.envs.multitask import OBS, TASK_ID, get_task_set

    task = get_task_set(like or env).make(0)
    try:
        obs = gym.spaces.Dict({OBS: task.observation_space[OBS], TASK_ID: gym.spaces.Discrete(get_task_set(env).num_tasks)})
        return {DEFAULT_MODULE_ID: (obs, task.action_space)}
    finally:
        task.close()


def _numel(net) -> int:
    return sum(p.numel() for p in net.parameters())


def format_parameter_counts() -> str:
    """The table of `rllib list --params`: every method's and baseline's actor and critic parameters."""
    from rllib_moore.modules.methods import METHODS, network_config
    from rllib_moore.modules.moore import SINGLE_EXPERT

    lines = ["parameters (default settings, num_experts as the tuned examples; critics: MTSAC's twin Q "
             "networks together, MTPPO's value network; size: experts k, PaCo's parameter sets K, "
             "Soft-Modules' layers x modules):",
             f"  {'task set':<20} {'method':<14} {'size':>5} {'actor':>11} {'critics':>11} {'total':>11}"]
    for env, (algorithm, k, like) in PARAMS_TASK_SETS.items():
        baselines = {name: {"method": SINGLE_EXPERT.name, **settings} for name, settings in PARAMS_BASELINES[algorithm].items()}
        rows = {m: {"method": m, "num_experts": k} for m in METHODS} | baselines
        spaces = _spaces(env, like)
        for name, model_config in rows.items():
            actor, critics = parameter_counts(algorithm, env, model_config, spaces)
            cfg = network_config(model_config)
            size = METHODS[cfg.method].size(cfg)
            lines.append(f"  {env:<20} {name:<14} {size:>5} {actor:>11,} {critics:>11,} {actor + critics:>11,}")
    return "\n".join(lines)


def report(args: argparse.Namespace) -> int:
    """Writes a sweep's figures and summary.md (rllib_moore.analysis); prints the summary."""
    try:
        import rliable  # noqa: F401
    except ImportError:
        raise UsageError("rllib report needs rliable, the package's `report` extra: "
                         "pip install -c constraints.txt -e \".[report]\" (or rllib-moore[report])") from None
    from rllib_moore.analysis.report import make_report
    from rllib_moore.analysis.statistics import Bootstrap

    given = {"reps": args.bootstrap_reps, "seed": args.bootstrap_seed}
    bootstrap = Bootstrap(**{name: value for name, value in given.items() if value is not None})  # the rest: its defaults
    result = make_report(args.results_dirs, out=args.out, metric=args.metric, marks=args.marks, checkpoint=args.checkpoint,
                         bootstrap=bootstrap, title=args.title)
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
    f.add_argument("--experiments", help="run only these experiments of the file, e.g. 'mt7-scratch' or 'a,b' (default: all, in order)")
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
    ls.add_argument("--params", action="store_true",
                    help="also the actor's and critics' parameter counts of every method on MT10, MT50 and MiniGrid MT3")
    ls.set_defaults(func=list_things)

    rp = sub.add_parser("report", help="figures and a Markdown summary of a sweep's results")
    rp.add_argument("results_dirs", nargs="+", metavar="RESULTS_DIR",
                    help="experiment directories written by `rllib train file` (or storage directories of several, "
                         "or trial directories), reported together")
    rp.add_argument("--out", help="output directory (default RESULTS_DIR/report; required with several)")
    rp.add_argument("--metric", help="result key (default evaluation/env_runners/success_rate_mean if present, else .../episode_return_mean)")
    rp.add_argument("--marks", help="env steps of the table's columns, e.g. 100000,300000,600000 (default: 5 up to the shortest run's end)")
    rp.add_argument("--checkpoint", help="a trial checkpoint: also the task-weight PCA and the experts' mean |cosine|")
    rp.add_argument("--title", help="the summary's heading (default 'Report: RESULTS_DIR, ...')")
    rp.add_argument("--bootstrap-reps", type=int,
                    help="replications of rliable's stratified bootstrap behind every CI (default: BOOTSTRAP_REPS of rllib_moore/analysis/statistics.py)")
    rp.add_argument("--bootstrap-seed", type=int, help="seed of the bootstrap's random draws (default 0)")
    rp.set_defaults(func=report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "verbose", 0) == 0:
        logging.getLogger("ray").setLevel(logging.ERROR)
        os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    try:
        code = args.func(args)
        sys.stdout.flush()  # a reader that stopped (`rllib list | head`) shows here, inside the try
        return code
    except UsageError as e:
        print(f"rllib: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # End quietly, as a Unix tool does; stdout to /dev/null, or Python's flush at exit fails again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
