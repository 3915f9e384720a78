"""Where the Meta-World path follows the authors' code: the actor's warm-up, Xavier heads,
initial_alpha, per-seed goal variations, the reward version, the evaluated weights' env steps;
each with the old behaviour still reachable. The facts' sources:
docs/authors_settings.md, Details found in the authors' code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from ray.rllib.core import DEFAULT_MODULE_ID

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.algorithms.mtsac import update_segments
from rllib_moore.envs import get_task_set, make_multitask_env
from rllib_moore.envs.metaworld import make_metaworld_task
from rllib_moore.envs.multitask import task_set_of

pytestmark = pytest.mark.usefixtures("ray_local")
MT10 = "metaworld/MT10-rand"
TINY = {"steps_per_iteration": 10, "batch_size_per_task": 8, "replay_capacity_per_task": 100,
        "evaluation_interval": None, "seed": 0}


def sac_config(model_config: dict | None = None, **overrides) -> MTSACConfig:
    cfg = MTSACConfig().environment(MT10).rl_module(model_config={"method": "moore", "num_experts": 2, **(model_config or {})})
    return cfg.update_from_dict({**TINY, **overrides})


def sac_module(cfg: MTSACConfig):
    cfg.validate()
    return cfg.get_rl_module_spec(env=task_set_of(cfg).make(0)).build()


def snapshot(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def changed(before: list[torch.Tensor], module: torch.nn.Module) -> bool:
    return any(not torch.equal(b, p) for b, p in zip(before, module.parameters()))


# -- 1. the actor's and the temperatures' warm-up ------------------------------------------------


def test_update_segments_split_at_the_warmup():
    assert update_segments(11, 20, actor_warmup=15) == [(11, 5), (16, 5)]  # 11..15 critics only, 16..20 all
    assert update_segments(11, 20, actor_warmup=30) == [(11, 10)]
    assert update_segments(11, 20, actor_warmup=5) == [(11, 10)]
    assert update_segments(11, 10, actor_warmup=5) == []


def test_actor_and_alphas_wait_for_the_warmup_while_the_critics_learn():
    # Learning starts after 5 transitions per task, the actor and alphas after 15; 10 per iteration.
    algo = sac_config(learning_starts_per_task=5, actor_warmup_per_task=15).build_algo()
    try:
        module = algo.learner_group._learner.module[DEFAULT_MODULE_ID].unwrapped()
        actor, critic, alpha = snapshot(module.actor), snapshot(module.critic), module.log_alpha.detach().clone()
        algo.train()  # updates at 6..10 transitions per task: critics only
        assert changed(critic, module.critic)
        assert not changed(actor, module.actor) and torch.equal(alpha, module.log_alpha.detach())
        algo.train()  # 11..15 critics only, 16..20 all three
        assert changed(actor, module.actor) and not torch.equal(alpha, module.log_alpha.detach())
        learner = algo.learner_group._learner
        steps = {name: learner.get_optimizer(DEFAULT_MODULE_ID, name).state[param]["step"].item()
                 for name, param in (("actor", next(module.actor.parameters())), ("alpha", module.log_alpha),
                                     ("critic", next(module.critic.parameters())))}
        assert steps == {"actor": 5, "alpha": 5, "critic": 15}  # Adam's count starts at the warm-up
    finally:
        algo.stop()


def test_warmup_default_is_the_authors():
    cfg = MTSACConfig()
    assert (cfg.learning_starts_per_task, cfg.actor_warmup_per_task) == (1500, 3000)


# -- 2. Xavier output heads ---------------------------------------------------------------------


def _max_abs(weights) -> float:
    return max(float(w.abs().max()) for w in weights)


def test_sac_heads_are_xavier_uniform():
    module = sac_module(sac_config())
    for net, (fan_in, fan_out) in ((module.actor, (400, 8)), (module.critic, (400, 1)), (module.critic_twin, (400, 1))):
        bound = math.sqrt(6 / (fan_in + fan_out))  # Xavier-uniform, gain 1
        w = net.head.weights[0]  # [T, in, out]
        assert w.shape == (10, fan_in, fan_out)
        assert 0.9 * bound < _max_abs([w]) <= bound
        assert _max_abs([w]) > 1 / math.sqrt(fan_in)  # above PyTorch's default bound
    default = sac_module(sac_config({"head_init": "default"}))
    assert _max_abs(default.actor.head.weights) <= 1 / math.sqrt(400)
    single = sac_module(sac_config({"method": "single_expert", "heads": "single", "task_id_in_input": True}))
    linear = single.actor.head.head  # Linear(400 + 10 -> 8)
    assert 0.9 * math.sqrt(6 / (410 + 8)) < _max_abs([linear.weight]) <= math.sqrt(6 / (410 + 8))


def test_ppo_heads_keep_pytorch_default_init():
    cfg = MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "moore", "num_experts": 2})
    cfg.validate()
    module = cfg.get_rl_module_spec(env=task_set_of(cfg).make(0)).build()
    for w in module.actor.head.weights:  # [T, in, out]: Linear(1024 -> 128), Linear(128 -> 7)
        assert _max_abs([w]) <= 1 / math.sqrt(w.shape[1])


# -- 3. initial_alpha ---------------------------------------------------------------------------


def test_initial_alpha_sets_every_tasks_temperature():
    assert torch.allclose(sac_module(sac_config()).log_alpha, torch.zeros(10))  # default 1: the authors'
    cfg = sac_config(initial_alpha=0.2)
    module = sac_module(cfg)
    torch.testing.assert_close(module.log_alpha.exp(), torch.full((10,), 0.2))
    learner = cfg.build_learner(env=task_set_of(cfg).make(0))
    from test_mtsac import as_batch, fake_transitions  # the replay's batch layout

    results = learner.update(batch=as_batch(fake_transitions(10, 8)), minibatch_size=80, num_epochs=1)
    alpha_mean = results[DEFAULT_MODULE_ID]["alpha_mean"].peek()  # a learner's own results are Stats
    assert alpha_mean == pytest.approx(0.2, rel=1e-5)  # the first update's loss used alpha = 0.2


# -- 4. goal variations per seed ------------------------------------------------------------------


def _variation_goals(task_set) -> np.ndarray:
    """The goals of task 0's 50 variations (Meta-World's train tasks of that env)."""
    env = task_set.make(0)
    goals = []
    for _ in range(3):
        obs, _ = env.reset(seed=123)  # the same draw index every time: only the variation set differs
        goals.append(obs["obs"][-3:])
    return np.stack(goals)


def test_goal_variations_follow_the_seed_unless_benchmark_seed_fixes_them():
    def goals(**config):
        cfg = {"env": MT10, "env_config": {}, **config}
        return _variation_goals(task_set_of(cfg))

    seed0, seed1 = goals(seed=0), goals(seed=1)
    assert not np.allclose(seed0, seed1)  # two seeds, two sets of variations
    assert np.array_equal(goals(seed=1), seed1)
    assert np.array_equal(goals(seed=None), seed0)
    fixed = goals(seed=1, env_config={"benchmark_seed": 0})
    assert np.array_equal(fixed, seed0)  # benchmark_seed fixes them whatever the seed


def test_env_creator_gets_the_trial_seed_from_validate():
    cfg = sac_config(seed=3)
    cfg.validate()
    assert cfg.env_config == {"trial_seed": 3}
    creator_env = make_multitask_env(dict(cfg.env_config), MT10)  # what the env runners build
    obs, _ = creator_env.reset(seed=123)
    assert np.array_equal(obs["obs"][-3:], _variation_goals(task_set_of(cfg))[0])  # == evaluation's and checkpoints'
    cfg.debugging(seed=4)
    cfg.validate()
    assert cfg.env_config == {"trial_seed": 4}  # rewritten, never stale


# -- 6. the reward version ----------------------------------------------------------------------


def test_reward_function_versions_differ():
    rewards = {}
    for version in ("v1", "v2"):
        env = make_metaworld_task("MT10", 0, "reach-v3", version)
        env.reset(seed=5)
        rewards[version] = [env.step(np.array([0.5, -0.2, 0.1, 0.0], dtype=np.float32))[1] for _ in range(3)]
    assert not np.allclose(rewards["v1"], rewards["v2"])
    task_set = task_set_of({"env": MT10, "env_config": {"reward_function_version": "v1"}, "seed": 0})
    assert task_set.make(0).unwrapped.reward_function_version == "v1"
    assert get_task_set(MT10).make(0).unwrapped.reward_function_version == "v2"  # the default


# -- 5. each evaluation at the env steps of the weights it evaluated ---------------------------------

EVAL_TINY = {"eval_episodes_per_task": 1, "eval_envs_per_task": 1, "evaluation_interval": 1,
             "learning_starts_per_task": 5, "actor_warmup_per_task": 5}


def test_evaluation_after_training_says_it_ran_on_the_weights_produced():
    algo = sac_config(**EVAL_TINY).build_algo()  # sampling and evaluation in the driver
    try:
        results = [algo.train() for _ in range(2)]  # 100 env steps an iteration
    finally:
        algo.stop()
    assert [r["num_env_steps_sampled_lifetime"] for r in results] == [100, 200]
    assert [r["evaluation"]["weights_env_steps"] for r in results] == [100, 200]
    assert all(0 <= r["evaluation"]["env_runners"]["success_rate_mean"] <= 1 for r in results)


def test_report_places_evaluations_at_their_weights(tmp_path):
    from rllib_moore.analysis.results import Trial

    rows = [{"num_env_steps_sampled_lifetime": 100, "evaluation/weights_env_steps": 0,
             "evaluation/env_runners/success_rate_mean": 0.1, "env_runners/episode_return_mean": 1.0},
            {"num_env_steps_sampled_lifetime": 200, "evaluation/weights_env_steps": 100,
             "evaluation/env_runners/success_rate_mean": 0.3, "env_runners/episode_return_mean": 2.0},
            {"num_env_steps_sampled_lifetime": 300, "evaluation/env_runners/success_rate_mean": 0.5}]  # an older run's row
    trial = Trial(tmp_path, {"env": MT10}, rows)
    x, y = trial.series("evaluation/env_runners/success_rate_mean")
    assert x.tolist() == [0, 100, 300] and y.tolist() == [0.1, 0.3, 0.5]
    assert trial.series("env_runners/episode_return_mean")[0].tolist() == [100, 200]  # training keys: their own steps
