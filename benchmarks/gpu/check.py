"""The GPU check: what the package does with the learner on the GPU, in at most 8 minutes. Writes JSON.

    python benchmarks/gpu/check.py --out $OUT/gpu_check.json     # run_check.sh runs it (README.md here)

Parts, each under its own time budget (a part that fails records its one-line error; the rest go on),
the JSON rewritten after each one so a cut run keeps what it measured:
- environment: device, torch / CUDA versions, package versions, the bundle's manifest;
- mt10_update: the whole MT10 MOORE-SAC learner update (k=4, multi-head, batch 1280: replay sampling +
  Learner.update, as benchmarks/metaworld_sac.py times it) in fp32 and bf16, interleaved rounds;
- host_syncs: host-device synchronisations per update (torch.cuda.set_sync_debug_mode("warn"),
  the warnings counted, with the lines that raise them); CUDA only;
- mt10_train: a short MT10 MOORE-SAC run (sampling in the driver, the learner on the GPU): env steps/s;
- mt3_iteration: MT3 MOORE-MTPPO (tuned_examples/minigrid_mt3_moore.yaml) iterations, learner on the GPU.
Without CUDA every part runs on the CPU (bf16 by CPU autocast) and host_syncs is skipped.

bf16: where MTSACConfig has a `learner_precision` setting it is used; otherwise the learner update
runs under torch.autocast(bfloat16) (forward, losses and backward; weights and optimizer in fp32).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import platform
import signal
import statistics
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Callable, Iterator

import torch

REPO = Path(__file__).resolve().parents[2]
BUNDLE_MANIFEST = REPO / "benchmarks" / "gpu" / "bundle" / "manifest.json"
EXTRA_PACKAGES = ("pygame-ce", "pydantic", "dm-tree", "tensorboardX", "pandas", "pyarrow", "scipy")

# Seconds each part may take (x --budget-scale), and the whole run (a part starts only with what is
# left of it, and none with under MIN_PART_S): the check stays under 8 minutes with start-up.
PART_BUDGET_S = {"mt10_update": 150, "host_syncs": 40, "mt10_train": 110, "mt3_iteration": 110}
TOTAL_BUDGET_S = 450
MIN_PART_S = 20
MT10 = "metaworld/MT10-rand"
MT3_FILE = REPO / "tuned_examples" / "minigrid_mt3_moore.yaml"
PRECISIONS = ("fp32", "bf16")


class PartTimeout(Exception):
    """A part ran past its hard time limit."""


@contextlib.contextmanager
def hard_limit(seconds: float) -> Iterator[None]:
    """Raise PartTimeout in the main thread after `seconds` (SIGALRM)."""
    def on_alarm(signum, frame):
        raise PartTimeout(f"ran past its hard limit of {seconds:.0f} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def device() -> torch.device:
    """The GPU where there is one, else the CPU."""
    return torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu")


def synchronize() -> None:
    """Wait for the GPU's queued work (nothing on the CPU)."""
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def precision_of(cfg) -> str:
    """The learner precision a config trains with (fp32 where the setting does not exist yet)."""
    return getattr(cfg, "learner_precision", "fp32")


def precision_is_a_setting() -> bool:
    """Whether MTSACConfig has a `learner_precision` setting (else bf16 is autocast around the update)."""
    from rllib_moore.algorithms import MTSACConfig

    return hasattr(MTSACConfig(), "learner_precision")


def update_context(precision: str) -> contextlib.AbstractContextManager:
    """What a learner update of `precision` runs inside: autocast for bf16 unless the config does it."""
    if precision == "bf16" and not precision_is_a_setting():
        return torch.autocast(device_type=device().type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def known_settings(cfg, settings: dict) -> dict:
    """The entries of `settings` that `cfg` has (settings other helpers add may not exist yet)."""
    return {k: v for k, v in settings.items() if hasattr(cfg, k)}


def mt10_config(precision: str | None, threads: int, **settings):
    """MT10-rand MOORE-SAC (k=4, multi-head), sampling in the driver, no evaluation, learner on the GPU;
    precision None keeps the config's default."""
    from rllib_moore.algorithms import MTSACConfig

    cfg = MTSACConfig().environment(MT10).rl_module(
        model_config={"method": "moore", "num_experts": 4, "heads": "multi"})
    precision_setting = {} if precision is None else {"learner_precision": precision}
    cfg.update_from_dict(known_settings(cfg, {
        "learner_num_threads": threads, "num_gpus_per_learner": 1 if torch.cuda.is_available() else 0,
        "seed": 0, **precision_setting, **settings}))
    cfg.env_runners(num_env_runners=0).evaluation(evaluation_interval=None)
    cfg.validate()
    return cfg


class MT10Updates:
    """MT10 learners of both precisions over one replay filled by the driver's env runner."""

    def __init__(self, threads: int, fill_vector_steps: int):
        from rllib_moore.algorithms.replay import TaskBalancedReplay
        from rllib_moore.envs.multitask import task_set_of

        self.algos = {"fp32": mt10_config("fp32", threads).build_algo()}
        # One algorithm serves both precisions where bf16 is autocast around its update.
        self.algos["bf16"] = (mt10_config("bf16", threads).build_algo() if precision_is_a_setting()
                              else self.algos["fp32"])
        cfg = self.algos["fp32"].config
        n = task_set_of(cfg).num_tasks
        env = self.algos["fp32"].env_runner.env.unwrapped.envs[0]
        self.replay = TaskBalancedReplay(n, 100_000, env.observation_space["obs"].shape[0], env.action_space.shape[0])
        self.replay.add_episodes(self.algos["fp32"].env_runner.sample(num_timesteps=fill_vector_steps * n, explore=True))
        self.per_task = cfg.batch_size_per_task
        self.rows = self.per_task * n

    def learner(self, precision: str):
        """The local learner of `precision`."""
        return self.algos[precision].learner_group._learner

    def update(self, precision: str, num_batches: int) -> None:
        """Replay sampling + one Learner.update over `num_batches` batches of 1280, as MTSAC does."""
        from ray.rllib.core import DEFAULT_MODULE_ID
        from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

        batch = self.replay.sample(self.per_task, num_batches=num_batches)
        with update_context(precision):
            self.learner(precision).update(
                batch=MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(batch)}, env_steps=self.rows * num_batches),
                minibatch_size=self.rows, num_epochs=1, shuffle_batch_per_epoch=False)

    def stop(self) -> None:
        """Stop the algorithms."""
        for algo in {id(a): a for a in self.algos.values()}.values():
            algo.stop()


def part_environment() -> dict:
    """Device, torch / CUDA, package versions and the bundle this run was installed from."""
    record = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
              "torch": torch.__version__, "cuda": torch.version.cuda, "cudnn": torch.backends.cudnn.version(),
              "cuda_available": torch.cuda.is_available(), "device": str(device()),
              "device_name": torch.cuda.get_device_name(0) if torch.cuda.is_available() else platform.processor()
              or platform.machine(), "learner_precision_setting": precision_is_a_setting()}
    try:
        from rllib_moore.provenance import package_versions, provenance

        record["provenance"] = provenance()
        record["extra_packages"] = package_versions(EXTRA_PACKAGES)
    except ImportError as error:  # provenance.py not there: versions by hand
        import importlib.metadata

        record["provenance_error"] = str(error)
        record["packages"] = {n: importlib.metadata.version(n) for n in ("ray", "gymnasium", "minigrid",
                                                                          "metaworld", "mujoco", "numpy")}
    if BUNDLE_MANIFEST.exists():
        manifest = json.loads(BUNDLE_MANIFEST.read_text())
        record["bundle"] = {k: manifest[k] for k in ("python_version", "total_mib")}
    return record


def part_mt10_update(kit: Callable[[], MT10Updates], budget_s: float, rounds: int, updates_per_call: int) -> dict:
    """Median seconds per MT10 update in fp32 and bf16, interleaved rounds until `budget_s` is spent."""
    start = time.perf_counter()
    updates = kit()
    built_s = time.perf_counter() - start
    warmup_s = {}
    for precision in PRECISIONS:  # warm-up: compilation, kernels, allocator, autotuning
        t0 = time.perf_counter()
        updates.update(precision, 2)
        synchronize()
        warmup_s[precision] = time.perf_counter() - t0
    times = {p: [] for p in PRECISIONS}
    for _ in range(rounds):
        for precision in PRECISIONS:
            t0 = time.perf_counter()
            updates.update(precision, updates_per_call)
            synchronize()
            times[precision].append((time.perf_counter() - t0) / updates_per_call)
        if time.perf_counter() - start > budget_s * 0.8:
            break
    median = {p: statistics.median(v) for p, v in times.items()}
    return {"learner_device": str(updates.learner("fp32")._device), "batch": updates.rows, "num_experts": 4,
            "updates_per_call": updates_per_call, "rounds_done": len(times["fp32"]), "build_and_fill_s": built_s,
            "warmup_2_updates_s": warmup_s, "bf16_by": "learner_precision" if precision_is_a_setting() else "autocast around Learner.update",
            "median_s": median, "updates_per_s": {p: 1 / t for p, t in median.items()},
            "bf16_speedup": median["fp32"] / median["bf16"], "all_s": times}


def part_host_syncs(kit: Callable[[], MT10Updates], updates: int) -> dict:
    """Synchronising CUDA calls per update (set_sync_debug_mode("warn")), and the lines raising them."""
    if not torch.cuda.is_available():
        return {"skipped": "no CUDA device: host syncs are counted on the GPU only"}
    mt10 = kit()
    result = {}
    for precision in PRECISIONS:
        mt10.update(precision, 1)
        synchronize()
        where = collections.Counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            torch.cuda.set_sync_debug_mode("warn")
            try:
                for _ in range(updates):
                    mt10.update(precision, 1)
            finally:
                torch.cuda.set_sync_debug_mode(0)
        syncs = [w for w in caught if "synchroniz" in str(w.message)]
        where.update(f"{Path(w.filename).name}:{w.lineno}" for w in syncs)
        result[precision] = {"updates": updates, "syncs": len(syncs), "syncs_per_update": len(syncs) / updates,
                             "top_lines": dict(where.most_common(10)),
                             "other_warnings": len(caught) - len(syncs)}
    return result


def part_mt10_train(budget_s: float, threads: int, steps_per_iteration: int, iterations: int) -> dict:
    """A short MT10 MOORE-SAC run in the config's default precision: env steps/s and updates/s per
    iteration (updates from iteration 2)."""
    start = time.perf_counter()
    cfg = mt10_config(None, threads, steps_per_iteration=steps_per_iteration,
                      learning_starts_per_task=steps_per_iteration, actor_warmup_per_task=steps_per_iteration)
    algo = cfg.build_algo()
    built_s = time.perf_counter() - start
    its = []
    try:
        for _ in range(iterations):
            t0 = time.perf_counter()
            result = algo.train()
            synchronize()
            its.append({"iteration": result["training_iteration"], "wall_s": time.perf_counter() - t0,
                        "env_steps_lifetime": int(result["num_env_steps_sampled_lifetime"])})
            if time.perf_counter() - start + its[-1]["wall_s"] > budget_s * 0.9:
                break
    finally:
        learner_device = str(algo.learner_group._learner._device)
        algo.stop()
    env_steps = steps_per_iteration * 10
    trained = its[1:]  # iteration 1 fills the buffers to learning_starts (no updates)
    record = {"learner_device": learner_device, "learner_precision": precision_of(cfg), "steps_per_iteration": steps_per_iteration,
              "env_steps_per_iteration": env_steps, "build_s": built_s, "iterations": its}
    if trained:
        wall = sum(i["wall_s"] for i in trained)
        record.update(env_steps_per_s=env_steps * len(trained) / wall,
                      updates_per_s=steps_per_iteration * len(trained) / wall,
                      sampling_only_env_steps_per_s=env_steps / its[0]["wall_s"])
    return record


def part_mt3_iteration(iterations: int, num_cpus: int) -> dict:
    """MT3 MOORE-MTPPO iterations (the tuned example, no evaluation), the learner on the GPU."""
    from rllib_moore.algorithms import ALGORITHMS
    from rllib_moore.spec import load_experiments, param_space

    (name, spec), = load_experiments(str(MT3_FILE)).items()
    space = param_space(spec, Path.cwd() / "ray_results", num_gpus=1 if torch.cuda.is_available() else None)
    config = ALGORITHMS[spec["run"]].get_default_config().update_from_dict(space)
    config.evaluation(evaluation_interval=None, evaluation_num_env_runners=0, evaluation_parallel_to_training=False)
    config.env_runners(num_env_runners=min(config.num_env_runners, max(1, num_cpus - 2)))
    start = time.perf_counter()
    algo = config.build_algo()
    built_s = time.perf_counter() - start
    its = []
    try:
        for _ in range(iterations):
            result = algo.train()
            its.append({"iteration": result["training_iteration"], "time_this_iter_s": result["time_this_iter_s"],
                        "env_steps_lifetime": int(result["num_env_steps_sampled_lifetime"]),
                        "timers_s": {k: v for k, v in result["timers"].items() if isinstance(v, float)}})
    finally:
        learner_device = str(algo.learner_group._learner._device) if algo.learner_group.is_local else "remote"
        algo.stop()
    return {"experiment": name, "learner_device": learner_device, "learner_precision": precision_of(config),
            "num_env_runners": config.num_env_runners,
            "build_s": built_s, "iterations": its}


class Check:
    """Runs the parts in order, each guarded, and rewrites the JSON after each one."""

    def __init__(self, out: Path, budget_scale: float, total_s: float = TOTAL_BUDGET_S):
        self.out = out
        self.budget_scale = budget_scale
        self.started = time.perf_counter()
        self.deadline = self.started + total_s
        self.record: dict = {"check": "benchmarks/gpu/check.py", "parts": {}}

    def budget(self, part: str) -> float:
        """Seconds `part` may take: its own budget, or what is left of the whole run's."""
        return min(PART_BUDGET_S[part] * self.budget_scale, self.deadline - time.perf_counter())

    def write(self) -> None:
        """Rewrite the JSON with what is measured so far."""
        self.record["total_wall_s"] = time.perf_counter() - self.started
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.out.write_text(json.dumps(self.record, indent=1, default=str) + "\n")

    def run(self, name: str, fn: Callable[[], dict], hard_s: float) -> None:
        """Run one part under a hard limit; its result or its one-line error goes into the JSON."""
        t0 = time.perf_counter()
        left = self.deadline - t0
        try:
            if left < MIN_PART_S:
                raise PartTimeout(f"not started: {left:.0f} s left of the run's {TOTAL_BUDGET_S} s")
            with hard_limit(min(hard_s, left)):
                result = fn()
        except Exception as error:  # noqa: BLE001 - a part's failure is recorded, the rest go on
            last = traceback.extract_tb(error.__traceback__)[-1]
            result = {"error": f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''} "
                               f"({Path(last.filename).name}:{last.lineno})"}
            traceback.print_exc()
        result["part_wall_s"] = time.perf_counter() - t0
        self.record["parts"][name] = result
        self.write()
        print(f"[check] {name}: {'error ' + result['error'] if 'error' in result else 'ok'} "
              f"({result['part_wall_s']:.1f} s)", flush=True)


def main() -> None:
    """Command line: run every part (or --parts) and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("OUT", ".")) / "gpu_check.json")
    parser.add_argument("--parts", default="mt10_update,host_syncs,mt10_train,mt3_iteration")
    parser.add_argument("--budget-scale", type=float, default=1.0, help="multiplies every part's time budget")
    parser.add_argument("--total-s", type=float, default=TOTAL_BUDGET_S, help="the whole run's time budget")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: min(8, cpus))")
    parser.add_argument("--rounds", type=int, default=7, help="mt10_update: interleaved fp32/bf16 rounds")
    parser.add_argument("--updates-per-call", type=int, default=10)
    parser.add_argument("--sync-updates", type=int, default=5, help="host_syncs: updates counted")
    parser.add_argument("--train-steps-per-iteration", type=int, default=200, help="mt10_train: vector steps")
    parser.add_argument("--train-iterations", type=int, default=4)
    parser.add_argument("--mt3-iterations", type=int, default=1)
    parser.add_argument("--fill-vector-steps", type=int, default=150, help="mt10_update: replay fill per task")
    args = parser.parse_args()

    cpus = os.cpu_count() or 1
    threads = args.threads or min(8, cpus)
    torch.set_num_threads(threads)
    check = Check(args.out, args.budget_scale, args.total_s)
    check.run("environment", part_environment, 60)

    import ray

    from rllib_moore.envs import register_envs

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=cpus, num_gpus=1 if torch.cuda.is_available() else 0,
             include_dashboard=False, log_to_driver=False)
    register_envs()
    check.record["ray_init_s"] = time.perf_counter() - t0
    check.write()

    kit_cache: list[MT10Updates] = []

    def kit() -> MT10Updates:
        if not kit_cache:
            kit_cache.append(MT10Updates(threads, args.fill_vector_steps))
        return kit_cache[0]

    parts = {
        "mt10_update": lambda: part_mt10_update(kit, check.budget("mt10_update"), args.rounds, args.updates_per_call),
        "host_syncs": lambda: part_host_syncs(kit, args.sync_updates),
        "mt10_train": lambda: part_mt10_train(check.budget("mt10_train"), threads, args.train_steps_per_iteration,
                                              args.train_iterations),
        "mt3_iteration": lambda: part_mt3_iteration(args.mt3_iterations, cpus),
    }
    wanted = [p for p in args.parts.split(",") if p]
    unknown = set(wanted) - set(parts)
    if unknown:
        raise SystemExit(f"unknown parts {sorted(unknown)}: choose from {sorted(parts)}")
    for name in wanted:
        if name == "mt10_train" and kit_cache:  # free the update kit's algorithms first
            kit_cache.pop().stop()
        check.run(name, parts[name], hard_s=PART_BUDGET_S[name] * args.budget_scale * 1.5)
    if kit_cache:
        kit_cache.pop().stop()
    ray.shutdown()
    check.write()
    print(json.dumps(check.record, indent=1, default=str))
    sys.exit(0)


if __name__ == "__main__":
    main()
