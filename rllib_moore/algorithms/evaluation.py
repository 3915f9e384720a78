"""The paper's evaluation: N episodes per task, stochastic policy, undiscounted return (and, as an
option for Meta-World, Meta-World's own protocol: eval_protocol="metaworld").

The n_tasks x N episodes run in one batch of envs (or, with eval_envs_per_task, in rounds of
that many envs per task), each env one episode a round, so no task gets more episodes because
its episodes are shorter. Results (in the
Algorithm's results under "evaluation"):
    env_runners/episode_return_mean                  mean over tasks of the per-task means
    env_runners/success_rate_mean                    mean over tasks (envs reporting "success")
    env_runners/per_task/<task>/episode_return_mean  per task
    env_runners/per_task/<task>/success_rate         per task (success at any step)
    env_runners/num_episodes, env_runners/num_env_steps_sampled
    weights_env_steps                                training env steps of the weights it evaluated
"""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, EVALUATION_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME
from ray.rllib.utils.metrics.metrics_logger import MetricsLogger

from rllib_moore.envs.multitask import OBS, TASK_ID, TaskSet, task_set_of
from rllib_moore.algorithms.callbacks import PER_TASK
from rllib_moore.algorithms.env_runner import single_threaded
from rllib_moore.modules.action_sampling import exploration_dist_inputs, sample_actions


WEIGHTS_ENV_STEPS = "weights_env_steps"  # result key evaluation/weights_env_steps


def sampled_env_steps(algorithm) -> int:
    """The env steps the algorithm has sampled for training (num_env_steps_sampled_lifetime)."""
    return int(algorithm.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0))


class EvaluatedWeightsSteps:
    """Algorithm mixin: what evaluation/weights_env_steps needs to know of a parallel evaluation.

    With evaluation_parallel_to_training, RLlib syncs the weights to the evaluation env runners
    as the iteration's training starts in a thread: the evaluation runs on the weights the
    iteration started with, trained on the env steps sampled before it (the training thread
    samples a first fragment before its first update, so the sync comes first). Otherwise the
    evaluation runs after training, on the current weights.
    """

    parallel_evaluation_weights_env_steps: int | None = None

    # Algorithm's private step for parallel evaluation: the only place that sees it start (no public hook).
    def _run_one_training_iteration_and_evaluation_in_parallel(self):
        self.parallel_evaluation_weights_env_steps = sampled_env_steps(self)
        try:
            return super()._run_one_training_iteration_and_evaluation_in_parallel()
        finally:
            self.parallel_evaluation_weights_env_steps = None


def evaluated_weights_env_steps(algorithm) -> int:
    """The training env steps of the weights an evaluation running now evaluates."""
    steps = getattr(algorithm, "parallel_evaluation_weights_env_steps", None)
    return sampled_env_steps(algorithm) if steps is None else steps


class PerTaskEvaluator:
    """Runs one episode in each of its episode slots with a module's stochastic policy.

    Slot s is episode e = s % N of task s // N (N episodes per task). It runs on env e % E of
    its task, in round e // E (E = envs_per_task, default N: every episode at once). Each
    round steps its episodes in one batch until all are done, so no task gets more episodes
    because its episodes are shorter; fewer envs per task keep memory down (a Meta-World env
    holds about 21 MB). An env is seeded once, at its first episode, with seed + that slot,
    and continues its own random stream afterwards.
    """

    def __init__(self, task_set: TaskSet, episodes_per_task: int, slots: list[int], seed: int | None,
                 envs_per_task: int | None = None):
        base = 10_000_019 + (seed or 0)
        per_task = min(envs_per_task or episodes_per_task, episodes_per_task)
        self.tasks = np.array([s // episodes_per_task for s in slots])
        envs: dict[tuple[int, int], object] = {}  # (task, env index) -> env
        self._first_seeds: dict[int, int] = {}  # id(env) -> seed of its first reset
        self.slot_envs = []
        for s, task in zip(slots, self.tasks):
            key = (int(task), (s % episodes_per_task) % per_task)
            if key not in envs:
                envs[key] = task_set.make(key[0])
                self._first_seeds[id(envs[key])] = base + s
            self.slot_envs.append(envs[key])
        episode_round = [(s % episodes_per_task) // per_task for s in slots]
        self.rounds = [[k for k, r in enumerate(episode_round) if r == i] for i in sorted(set(episode_round))]
        self._generator = torch.Generator().manual_seed(base + (slots[0] if slots else 0))

    def run(self, module) -> dict:
        """One evaluation: {"task": [n], "return": [n], "success": [n], "steps": int, ...}."""
        n = len(self.slot_envs)
        returns = np.zeros(n)
        success = np.zeros(n, dtype=bool)
        steps, reports_success = 0, False
        device = next(module.parameters()).device
        with single_threaded():
            for episode_slots in self.rounds:
                round_steps, reports = self._run_episodes(module, episode_slots, returns, success, device)
                steps, reports_success = steps + round_steps, reports_success or reports
        return {"task": self.tasks, "return": returns, "success": success, "steps": steps,
                "reports_success": reports_success}

    def _run_episodes(self, module, episode_slots: list[int], returns, success, device) -> tuple[int, bool]:
        """One episode in each of these slots (distinct envs), one batched forward per step."""
        envs = [self.slot_envs[k] for k in episode_slots]
        obs = [env.reset(seed=self._first_seeds.pop(id(env), None))[0] for env in envs]
        active = np.ones(len(envs), dtype=bool)
        steps, reports_success = 0, False
        while active.any():
            idx = np.flatnonzero(active)
            actions = self._actions(module, [obs[i] for i in idx], device)
            for i, action in zip(idx, actions):
                obs[i], reward, terminated, truncated, info = envs[i].step(action)
                returns[episode_slots[i]] += reward
                if "success" in info:
                    reports_success = True
                    success[episode_slots[i]] |= bool(info["success"])
                active[i] = not (terminated or truncated)
            steps += len(idx)
        return steps, reports_success

    @torch.no_grad()
    def _actions(self, module, obs: list[dict], device) -> np.ndarray:
        dist_inputs = exploration_dist_inputs(module, obs, device).cpu()  # the generator's device
        return sample_actions(module.get_exploration_action_dist_cls(), dist_inputs, self._generator)[0].numpy()


def summarise(parts: list[dict], task_names: list[str]) -> dict:
    """Per-task means of the episodes of all evaluators, and their mean over tasks."""
    task = np.concatenate([p["task"] for p in parts])
    returns = np.concatenate([p["return"] for p in parts])
    success = np.concatenate([p["success"] for p in parts])
    reports_success = any(p["reports_success"] for p in parts)
    per_task = {}
    for t, name in enumerate(task_names):
        per_task[name] = {"episode_return_mean": float(returns[task == t].mean())}
        if reports_success:
            per_task[name]["success_rate"] = float(success[task == t].mean())
    results = {
        "episode_return_mean": float(np.mean([r["episode_return_mean"] for r in per_task.values()])),
        "num_episodes": int(len(returns)),
        "num_env_steps_sampled": int(sum(p["steps"] for p in parts)),
        PER_TASK: per_task,
    }
    if reports_success:
        results["success_rate_mean"] = float(np.mean([r["success_rate"] for r in per_task.values()]))
    return results


def _run_on_env_runner(env_runner, num_runners: int) -> dict:
    """Evaluates env_runner's module on its share of the episode slots."""
    evaluator = getattr(env_runner, "_per_task_evaluator", None)
    if evaluator is None:
        cfg = env_runner.config
        task_set = task_set_of(cfg)
        n_slots = task_set.num_tasks * cfg.eval_episodes_per_task
        index = max(0, env_runner.worker_index - 1) if num_runners > 1 else 0
        slots = list(range(index, n_slots, num_runners))
        evaluator = PerTaskEvaluator(task_set, cfg.eval_episodes_per_task, slots, cfg.seed,
                                     getattr(cfg, "eval_envs_per_task", None))
        env_runner._per_task_evaluator = evaluator
    return evaluator.run(env_runner.module)


class MetaWorldProtocolAgent:
    """metaworld.evaluation's Agent: the module's mean action (deterministic), task ids by env name."""

    def __init__(self, module, task_ids: list[int]):
        self.module, self.task_ids, self.steps = module, torch.as_tensor(task_ids), 0
        self.device = next(module.parameters()).device

    def eval_action(self, observations: np.ndarray) -> np.ndarray:
        batch = {Columns.OBS: {OBS: torch.as_tensor(observations, dtype=torch.float32, device=self.device),
                               TASK_ID: self.task_ids.to(self.device)}}
        with torch.no_grad():
            dist_inputs = self.module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS]
        self.steps += len(observations)
        return torch.tanh(dist_inputs.chunk(2, dim=-1)[0]).cpu().numpy()

    def reset(self, env_mask: np.ndarray) -> None:
        pass


def evaluate_metaworld_protocol(module, task_set: TaskSet, episodes_per_task: int = 50, seed: int = 0) -> dict:
    """Meta-World's own protocol (metaworld.evaluation.evaluation): its MT10/MT50 vector env with
    its own variations for `seed`, 500-step episodes that end on success, the mean action."""
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World/ envs)
    from metaworld.evaluation import _get_task_names, evaluation

    benchmark = task_set.name.removeprefix("metaworld/").removesuffix("-rand")
    if task_set.name == benchmark:
        raise ValueError(f"eval_protocol 'metaworld' needs a Meta-World task set, not {task_set.name}; use 'paper'")
    envs = gym.make_vec(f"Meta-World/{benchmark}", vector_strategy="sync", seed=seed)
    with single_threaded():
        agent = MetaWorldProtocolAgent(module, [task_set.task_ids.index(n) for n in _get_task_names(envs)])
        _, _, success, returns = evaluation(agent, envs, num_episodes=episodes_per_task)
    envs.close()
    per_task = {
        name: {"episode_return_mean": float(np.mean(returns[env_name])), "success_rate": float(success[env_name])}
        for env_name, name in zip(task_set.task_ids, task_set.task_names)
    }
    return {
        "episode_return_mean": float(np.mean([r["episode_return_mean"] for r in per_task.values()])),
        "success_rate_mean": float(np.mean([r["success_rate"] for r in per_task.values()])),
        "num_episodes": episodes_per_task * task_set.num_tasks,
        "num_env_steps_sampled": agent.steps,
        PER_TASK: per_task,
    }


def evaluate_per_task(algorithm, eval_env_runner_group=None):
    """RLlib custom_evaluation_function: the paper's evaluation on the eval env runners.

    With remote eval env runners (the default of the tuned examples, run in parallel to
    training) the episodes are split among them; otherwise they run in the driver.
    """
    group = eval_env_runner_group
    num_remote = group.num_remote_env_runners() if group is not None else 0
    if getattr(algorithm.config, "eval_protocol", "paper") == "metaworld":
        def run(runner):
            cfg = runner.config
            return evaluate_metaworld_protocol(runner.module, task_set_of(cfg), seed=cfg.seed or 0)

        if num_remote:
            results = group.foreach_env_runner(run, local_env_runner=False, remote_worker_ids=[1])[0]
        else:
            results = run(getattr(algorithm, "eval_env_runner", None) or algorithm.env_runner)
        return _log_results(algorithm, results)
    if num_remote:
        parts = group.foreach_env_runner(
            lambda runner: _run_on_env_runner(runner, num_remote), local_env_runner=False
        )
    else:
        runner = getattr(algorithm, "eval_env_runner", None) or algorithm.env_runner
        parts = [_run_on_env_runner(runner, 1)]
    return _log_results(algorithm, summarise(parts, task_set_of(algorithm.config).task_names))


def _log_results(algorithm, results: dict):
    """Puts evaluation results where RLlib reports them; returns what custom evaluation returns."""
    logger = MetricsLogger()
    log_nested(logger, (), results)
    algorithm.metrics.aggregate([logger.reduce()], key=(EVALUATION_RESULTS, ENV_RUNNER_RESULTS))
    weights = MetricsLogger()
    weights.log_value(WEIGHTS_ENV_STEPS, evaluated_weights_env_steps(algorithm), window=1)
    algorithm.metrics.aggregate([weights.reduce()], key=EVALUATION_RESULTS)
    steps = results["num_env_steps_sampled"]
    return results, steps, steps


def log_nested(metrics, prefix: tuple, values: dict) -> None:
    """Logs a nested dict of floats into a MetricsLogger under `prefix` (window 1)."""
    for key, value in values.items():
        if isinstance(value, dict):
            log_nested(metrics, prefix + (key,), value)
        else:
            metrics.log_value(prefix + (key,), value, window=1)
