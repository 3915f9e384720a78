"""The method registry (modules/methods.py), the width and depth settings, `rllib list --params`, and per
method: a checkpoint round-trip, transfer, and one iteration of both algorithms as `rllib train file` builds them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec
from torch import nn

from rllib_moore.cli import main
from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import representation_size
from rllib_moore.modules.method import Method
from rllib_moore.modules.methods import METHODS, check_model_config, register_method
from rllib_moore.modules.network import check_num_experts
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.sac_module import MooreSACTorchRLModule
from rllib_moore.modules.transfer import shared_parameters
from rllib_moore.rules import SettingError

B, T, OBS_DIM, ACT_DIM, NUM_ACTIONS = 6, 3, 39, 4, 7
BUILT_IN = tuple(METHODS)  # before any test registers one



def vector_space(num_tasks: int = T) -> gym.spaces.Dict:
    return gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
                            "task_id": gym.spaces.Discrete(num_tasks)})


def ppo_module(space, **model_config) -> MoorePPOTorchRLModule:
    return RLModuleSpec(module_class=MoorePPOTorchRLModule, observation_space=space,
                        action_space=gym.spaces.Discrete(NUM_ACTIONS), model_config=model_config).build()


def sac_module(num_tasks: int = T, **model_config) -> MooreSACTorchRLModule:
    return RLModuleSpec(module_class=MooreSACTorchRLModule, observation_space=vector_space(num_tasks),
                        action_space=gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32), model_config=model_config).build()


def numel(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def check_both_algorithms(method: str, minigrid_space) -> None:
    """The PPO module on MiniGrid and the SAC module on vectors: every output of the right shape."""
    torch.manual_seed(0)
    ppo = ppo_module(minigrid_space, method=method, num_experts=2)
    images = {"obs": torch.randint(0, 6, (B, 3, 7, 7)).float(), "task_id": torch.arange(B) % T}
    assert ppo.forward_train({Columns.OBS: images})[Columns.ACTION_DIST_INPUTS].shape == (B, NUM_ACTIONS)
    assert ppo.compute_values({Columns.OBS: images}).shape == (B,)
    sac = sac_module(method=method, num_experts=2)
    obs, task = torch.randn(B, OBS_DIM), torch.arange(B) % T
    assert sac.actor_outputs(obs, task).shape == (B, 2 * ACT_DIM)
    q = sac.compute_q_values({Columns.OBS: obs, Columns.ACTIONS: torch.rand(B, ACT_DIM) * 2 - 1, "task_id": task})
    assert q.shape == (B,)


@pytest.mark.parametrize("method", BUILT_IN)
def test_every_registered_method_builds_for_both_algorithms(method, minigrid_space):
    check_both_algorithms(method, minigrid_space)


class TaskBiasLinear(nn.Module):
    """A tiny method for the test: one Linear on the flat input, plus a learned bias per task."""

    def __init__(self, spec: NetworkSpec, cfg: NetworkConfig):
        super().__init__()
        self.linear = nn.Linear(int(np.prod(spec.input_shape)), spec.out_dim)
        self.task_bias = nn.Embedding(spec.num_tasks, spec.out_dim)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1)) + self.task_bias(task_id)  # [B, out]


TASK_BIAS_LINEAR = Method(name="task_bias_linear", build=TaskBiasLinear, summary="one Linear plus a bias per task")


@pytest.fixture
def registered_dummy():
    register_method(TASK_BIAS_LINEAR)
    try:
        yield "task_bias_linear"
    finally:
        METHODS.pop("task_bias_linear")


def test_a_registered_method_is_accepted_and_built(registered_dummy, minigrid_space):
    with pytest.raises(SettingError, match="model_config.method: 'task_bias_linea' is invalid; did you mean 'task_bias_linear'"):
        check_model_config({"method": "task_bias_linea"})
    assert check_model_config({"method": registered_dummy}).method == registered_dummy
    check_both_algorithms(registered_dummy, minigrid_space)
    sac = sac_module(method=registered_dummy)
    assert isinstance(sac.actor, TaskBiasLinear) and isinstance(sac.critic_twin, TaskBiasLinear)
    assert numel(sac.actor) == OBS_DIM * 2 * ACT_DIM + 2 * ACT_DIM + T * 2 * ACT_DIM
    with pytest.raises(SettingError, match="already registered"):
        register_method(TASK_BIAS_LINEAR)


def test_the_registry_is_the_only_list_of_methods():
    """Each registered method's name is written in one file of modules/ (its network's), and nowhere
    else in the package but config.py's default: the rest reads the registry's Method."""
    import ast
    from pathlib import Path

    import rllib_moore

    package = Path(rllib_moore.__file__).parent
    places: dict[str, set[str]] = {name: set() for name in BUILT_IN}
    for file in package.rglob("*.py"):
        for node in ast.walk(ast.parse(file.read_text())):
            if isinstance(node, ast.Constant) and node.value in places:
                places[node.value].add(file.relative_to(package).as_posix())
    default = NetworkConfig().method
    for name, files in places.items():
        files = files - ({"modules/config.py"} if name == default else set())
        assert len(files) == 1 and next(iter(files)).startswith("modules/"), f"method '{name}' is named in {sorted(files)}"
    assert list(METHODS) == list(BUILT_IN) and all(METHODS[name].name == name for name in METHODS)


def test_the_cosine_regulariser_of_a_method_without_expert_outputs_is_refused():
    from rllib_moore.algorithms.mtppo import MTPPOConfig

    config = MTPPOConfig().environment("minigrid/MT3").rl_module(model_config={"method": "care"})
    config.cosine_loss_coeff = 1.0
    with pytest.raises(SettingError, match="config.cosine_loss_coeff: 1.0 needs the experts' outputs, which method 'care' does not have; use method moore, moe, single_expert"):
        config.validate()


def test_an_unregistered_method_is_refused():
    with pytest.raises(SettingError, match="model_config.method: 'task_bias_linear' is invalid; use one of 'moore'"):
        check_model_config({"method": "task_bias_linear"})


def mlp_params(dims: tuple[int, ...]) -> int:
    """Weights and biases of Linear layers of these widths."""
    return sum(d_in * d_out + d_out for d_in, d_out in zip(dims, dims[1:]))


def test_expert_hidden_and_head_hidden_set_the_parameter_count():
    torch.manual_seed(0)
    default = sac_module(method="single_expert", task_id_in_input=True)  # MTMHSAC at the paper's 400x3
    in_actor, in_critic = OBS_DIM + T, OBS_DIM + ACT_DIM + T
    assert numel(default.actor) == mlp_params((in_actor, 400, 400, 400)) + T * mlp_params((400, 2 * ACT_DIM))
    wide = sac_module(method="single_expert", task_id_in_input=True, expert_hidden=[64, 32], head_hidden=[16, 8])
    assert numel(wide.actor) == mlp_params((in_actor, 64, 32)) + T * mlp_params((32, 16, 8, 2 * ACT_DIM))
    assert numel(wide.critic) == mlp_params((in_critic, 64, 32)) + T * mlp_params((32, 16, 8, 1))
    moore = sac_module(method="moore", num_experts=3, expert_hidden=[20, 10], head_hidden=5)
    experts, encoder, heads = 3 * mlp_params((OBS_DIM, 20, 10)), T * 3, T * mlp_params((10, 5, 2 * ACT_DIM))
    assert numel(moore.actor) == experts + encoder + heads


def test_representation_size_follows_expert_hidden():
    cfg = check_model_config({"method": "moore", "num_experts": 4, "expert_hidden": [64, 3]})
    assert representation_size((OBS_DIM,), cfg) == 3 and representation_size((OBS_DIM,)) == 400
    with pytest.raises(SettingError, match="num_experts: 4 is larger than the representation size 3"):
        check_num_experts(cfg.method, cfg.num_experts, representation_size((OBS_DIM,), cfg))


def test_head_hidden_keeps_its_int_form_and_state_dict_keys():
    net = sac_module(method="moore", num_experts=2, head_hidden=16).actor
    assert [k for k in net.state_dict() if k.startswith("head.")] == [
        "head.weights.0", "head.weights.1", "head.biases.0", "head.biases.1"]
    single = sac_module(method="moore", num_experts=2, heads="single", head_hidden=16).actor
    assert [k for k in single.state_dict() if k.startswith("head.")] == [
        "head.head.0.weight", "head.head.0.bias", "head.head.2.weight", "head.head.2.bias"]
    with pytest.raises(SettingError, match="expert_hidden: \\[\\] is invalid"):
        check_model_config({"expert_hidden": []})


def test_list_params_prints_every_method_on_mt10_mt50_and_mt3(capsys):
    assert main(["list", "--params"]) == 0
    out = capsys.readouterr().out
    rows = {tuple(line.split()[:2]): line.split()[2:] for line in out.splitlines() if line.startswith("  ") and "/" in line}
    for env in ("metaworld/MT10-rand", "metaworld/MT50-rand", "minigrid/MT3"):
        assert all((env, m) in rows for m in BUILT_IN)
    # MOORE's MT10 actor (k = 4): 4 experts 39-400-400-400, a 10 x 4 task encoder, 10 heads 400 -> 8;
    # its twin critics read the 4-d action too and have heads 400 -> 1.
    actor = 4 * mlp_params((OBS_DIM, 400, 400, 400)) + 10 * 4 + 10 * mlp_params((400, 8))
    critics = 2 * (4 * mlp_params((OBS_DIM + ACT_DIM, 400, 400, 400)) + 10 * 4 + 10 * mlp_params((400, 1)))
    assert rows[("metaworld/MT10-rand", "moore")] == ["4", f"{actor:,}", f"{critics:,}", f"{actor + critics:,}"]
    assert rows[("metaworld/MT10-rand", "mtmhsac")][1] == f"{mlp_params((OBS_DIM + 10, 400, 400, 400)) + 10 * mlp_params((400, 8)):,}"
    # The size column names what sizes each method: PaCo's K parameter sets, Soft-Modules' layers x modules.
    assert rows[("metaworld/MT10-rand", "paco")][0] == "K=5" and rows[("metaworld/MT10-rand", "soft_modules")][0] == "2x2"


def minigrid_batch(num_tasks: int = T) -> dict:
    return {Columns.OBS: {"obs": torch.randint(0, 6, (B, 3, 7, 7)).float(), "task_id": torch.arange(B) % num_tasks}}


@pytest.mark.parametrize("method", BUILT_IN)
def test_checkpoint_round_trip_gives_the_same_outputs(method, minigrid_space, tmp_path):
    """save_to_path + RLModule.from_checkpoint: the same actor and critic outputs, both algorithms' modules."""
    torch.manual_seed(0)
    ppo = ppo_module(minigrid_space, method=method, num_experts=2)
    sac = sac_module(method=method, num_experts=2, expert_hidden=[64, 64], embedding_hidden=[64, 64])
    ppo_loaded = RLModule.from_checkpoint(ppo.save_to_path(str(tmp_path / "ppo")))
    sac_loaded = RLModule.from_checkpoint(sac.save_to_path(str(tmp_path / "sac")))
    images = minigrid_batch()
    with torch.no_grad():
        assert torch.equal(ppo_loaded.forward_train(images)[Columns.ACTION_DIST_INPUTS], ppo.forward_train(images)[Columns.ACTION_DIST_INPUTS])
        assert torch.equal(ppo_loaded.compute_values(images), ppo.compute_values(images))
        obs, task = torch.randn(B, OBS_DIM), torch.arange(B) % T
        assert torch.equal(sac_loaded.actor_outputs(obs, task), sac.actor_outputs(obs, task))
        q_batch = {Columns.OBS: obs, Columns.ACTIONS: torch.rand(B, ACT_DIM) * 2 - 1, "task_id": task}
        assert torch.equal(sac_loaded.compute_q_values(q_batch), sac.compute_q_values(q_batch))
        assert torch.equal(sac_loaded.log_alpha, sac.log_alpha)


@pytest.mark.parametrize("method", BUILT_IN)
def test_transfer_freezes_each_methods_shared_part_and_trains_its_task_part(method, minigrid_space, tmp_path):
    """A 3-task base module's shared part (its Method's `shared`) in a 2-task module: copied and
    frozen; the task-specific rest is the new module's own and gets the gradient."""
    torch.manual_seed(0)
    base = ppo_module(minigrid_space, method=method, num_experts=2)
    novel = gym.spaces.Dict({"obs": minigrid_space["obs"], "task_id": gym.spaces.Discrete(2)})
    new = ppo_module(novel, method=method, num_experts=2, transfer_from=base.save_to_path(str(tmp_path / "base")))
    new.forward_train(minigrid_batch(2))[Columns.ACTION_DIST_INPUTS].square().sum().backward()
    for name in ("actor", "critic"):
        shared = shared_parameters(getattr(new, name), method)
        saved = shared_parameters(getattr(base, name), method)
        assert shared and all(torch.equal(p, saved[k]) and not p.requires_grad for k, p in shared.items()), name
        rest = {k: p for k, p in getattr(new, name).named_parameters() if k not in shared}
        assert rest and all(p.requires_grad for p in rest.values()), name
    assert all(p.grad is None for p in shared_parameters(new.actor, method).values())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for k, p in new.actor.named_parameters())


def test_transfer_of_a_method_without_a_known_shared_part_is_refused(registered_dummy, minigrid_space, tmp_path):
    base = ppo_module(minigrid_space, method=registered_dummy)
    with pytest.raises(ValueError, match="method 'task_bias_linear' has no known shared part to transfer; use one of moore, moe"):
        ppo_module(minigrid_space, method=registered_dummy, transfer_from=base.save_to_path(str(tmp_path / "base")))


def test_transfer_from_moore_experts_of_another_gram_schmidt_order_is_refused(minigrid_space, tmp_path):
    """The frozen experts' features depend on which expert Gram-Schmidt starts from: first_expert must match."""
    base = ppo_module(minigrid_space, method="moore", num_experts=2, first_expert=1).save_to_path(str(tmp_path / "base"))
    with pytest.raises(ValueError, match="was trained with first_expert 1, this run uses 0; set first_expert: 1"):
        ppo_module(minigrid_space, method="moore", num_experts=2, transfer_from=base)
    ppo_module(minigrid_space, method="moore", num_experts=2, first_expert=1, transfer_from=base)


def test_every_method_of_a_file_trains_one_iteration_as_rllib_train_file_builds_it(ray_local, tmp_path):
    """MTPPO on MiniGrid MT3 with every built-in method and MTSAC on MT10 with PaCo (its maskout in the
    learner): each grid variant of a file, built as `rllib train file --local-mode` builds its trials
    (spec.py), one tiny iteration in this process. (Every method's SAC module: the tests above; the
    CLI's Tune path: tests/test_cli.py.)"""
    import json

    from rllib_moore.spec import build_config, config_with_run_options, expand_grid, load_experiments

    quiet = {"evaluation_interval": 2, "evaluation_num_env_runners": 0, "evaluation_parallel_to_training": False,
             "eval_episodes_per_task": 1}  # interval 2: the one iteration runs no evaluation
    spec = {
        "ppo": {"run": "MTPPO", "env": "minigrid/MT3", "stop": {"training_iteration": 1},
                "config": {**quiet, "steps_per_task": 16, "minibatch_size_per_task": 8, "num_epochs": 1,
                           "model_config": {"method": {"grid_search": list(BUILT_IN)}, "num_experts": 2}}},
        "sac": {"run": "MTSAC", "env": "metaworld/MT10-rand", "stop": {"training_iteration": 1},
                "config": {**quiet, "eval_envs_per_task": 1, "steps_per_iteration": 20, "batch_size_per_task": 4,
                           "replay_capacity_per_task": 100, "learning_starts_per_task": 10, "actor_warmup_per_task": 15,
                           "model_config": {"method": "paco", "expert_hidden": [32, 32], "num_parameter_sets": 2}}},
    }
    (tmp_path / "methods.yaml").write_text(json.dumps(spec))  # JSON is YAML
    trained = {}
    for name, experiment in load_experiments(tmp_path / "methods.yaml").items():
        for variant in expand_grid(config_with_run_options(experiment, local_mode=True)):
            algo = build_config(experiment["run"], experiment["env"], variant).build_algo()
            try:
                trained[name, variant["model_config"]["method"]] = algo.train()
            finally:
                algo.stop()
    assert set(trained) == {*(("ppo", m) for m in BUILT_IN), ("sac", "paco")}
    for (name, method), result in trained.items():
        learner = result["learners"]["default_policy"]
        assert result["training_iteration"] == 1 and np.isfinite(learner["policy_loss" if name == "ppo" else "critic_loss"]), method
    assert trained["sac", "paco"]["learners"]["default_policy"]["paco_masked_tasks"] == 0  # the maskout ran, masked nothing


@pytest.mark.parametrize("task_set", ["mt10", "mt50"])
def test_the_methods_sweeps_run_every_method_with_10_seeds(task_set):
    """tuned_examples/sweeps/mt{10,50}_methods.yaml, read and checked as `rllib train file` does."""
    from pathlib import Path

    from rllib_moore.spec import expand_grid, load_experiments

    path = Path(__file__).resolve().parents[1] / "tuned_examples" / "sweeps" / f"{task_set}_methods.yaml"
    seeds: dict[str, set] = {}
    for spec in load_experiments(str(path)).values():
        assert spec["env"] == f"metaworld/{task_set.upper()}-rand"
        for variant in expand_grid(spec["config"]):
            seeds.setdefault(variant["model_config"]["method"], set()).add(variant["seed"])
    assert seeds == {m: set(range(10)) for m in BUILT_IN}
