"""Every tuned example and sweep file is valid, with the paper's settings where the file states them."""

from __future__ import annotations

from pathlib import Path

import pytest

from rllib_moore.spec import Overrides, expand_grid, load_experiments

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "tuned_examples").rglob("*.yaml"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT / "tuned_examples")))
def test_file_is_valid(path):
    experiments = load_experiments(str(path))  # every variant checked as `rllib train file` does
    assert experiments


def variants(path: str, name: str) -> list[dict]:
    return expand_grid(load_experiments(str(ROOT / path))[name]["config"])


def test_sweeps_have_the_papers_seeds_and_methods():
    mt3 = variants("tuned_examples/sweeps/minigrid_mt3_methods.yaml", "mt3-methods")
    assert len(mt3) == 3 * 2 * 30
    assert {(v["model_config"]["method"], v["model_config"]["heads"]) for v in mt3} == {
        (m, h) for m in ("moore", "moe", "single_expert") for h in ("multi", "single")}
    mt10 = variants("tuned_examples/sweeps/mt10_methods.yaml", "mt10-methods")
    assert {v["seed"] for v in mt10} == set(range(10)) and {v["model_config"]["num_experts"] for v in mt10} == {4}
    num_experts = variants("tuned_examples/sweeps/minigrid_mt7_num_experts.yaml", "mt7-num-experts")
    assert {v["model_config"]["num_experts"] for v in num_experts} == set(range(1, 11))
    assert {v["model_config"]["heads"] for v in num_experts} == {"single"}  # the paper's figure: single-head
    single = variants("tuned_examples/sweeps/minigrid_single_task.yaml", "single-task")
    assert all(len(v["env_config"]["tasks"]) == 1 for v in single) and len(single) == 7 * 30


def test_transfer_sweep_references_its_base_experiment():
    experiments = load_experiments(str(ROOT / "tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml"))
    assert list(experiments) == ["mt3-comparison", "mt5-transfer", "mt5-scratch"]
    transfer = experiments["mt5-transfer"]
    assert transfer["env"] == "minigrid/MT5-novel"
    assert transfer["config"]["model_config"]["transfer_from"] == {"experiment": "mt3-comparison"}
    assert experiments["mt3-comparison"]["checkpoint_config"]["checkpoint_at_end"] is True


def test_num_seeds_and_config_override_every_experiment():
    overrides = Overrides(num_seeds=2, config={"steps_per_task": 500, "model_config": {"num_experts": 3}})
    experiments = load_experiments(str(ROOT / "tuned_examples/sweeps/minigrid_mt3_methods.yaml"), overrides)
    for spec in experiments.values():
        config = spec["config"]
        assert config["seed"] == {"grid_search": [0, 1]} and config["steps_per_task"] == 500
        assert config["model_config"]["num_experts"] == 3 and "heads" in config["model_config"]  # merged, not replaced


@pytest.mark.parametrize("scenario, k", [("mt3", 2), ("mt5", 3), ("mt7", 4)])
def test_issue_21_comparisons_are_moore_moe_mtppo_multi_head_seeds_0_to_4(scenario, k):
    experiments = load_experiments(str(ROOT / f"tuned_examples/sweeps/minigrid_{scenario}_comparison.yaml"))
    assert list(experiments) == [f"{scenario}-comparison"]
    spec = experiments[f"{scenario}-comparison"]
    assert spec["env"] == f"minigrid/{scenario.upper()}" and spec["stop"] == {"training_iteration": 100}
    grid = expand_grid(spec["config"])
    assert {(v["seed"], v["model_config"]["method"]) for v in grid} == {
        (s, m) for s in range(5) for m in ("moore", "moe", "single_expert")}
    assert {(v["model_config"]["num_experts"], v["model_config"]["heads"]) for v in grid} == {(k, "multi")}
    assert all(v.get("learner_precision", "fp32") == "fp32" for v in grid)


@pytest.mark.parametrize("base, novel, k, base_experiment, base_methods", [
    ("mt3", "mt5", 2, "mt3-comparison", ("moore", "moe", "single_expert")),
    ("mt5", "mt7", 3, "mt5-comparison", ("moore", "moe", "single_expert"))])
def test_issue_21_transfer_sweeps_with_five_seeds(base, novel, k, base_experiment, base_methods):
    path = str(ROOT / f"tuned_examples/sweeps/minigrid_transfer_{base}_{novel}.yaml")
    experiments = load_experiments(path, Overrides(num_seeds=5))  # the issue's command: --num-seeds 5
    assert list(experiments) == [base_experiment, f"{novel}-transfer", f"{novel}-scratch"]
    envs = [experiments[name]["env"] for name in experiments]
    assert envs == [f"minigrid/{base.upper()}", f"minigrid/{novel.upper()}-novel", f"minigrid/{novel.upper()}-novel"]
    for name, spec in experiments.items():
        grid = expand_grid(spec["config"])
        methods = base_methods if name == base_experiment else ("moore", "moe")
        assert {(v["seed"], v["model_config"]["method"]) for v in grid} == {(s, m) for s in range(5) for m in methods}
        assert {(v["model_config"]["num_experts"], v["model_config"]["heads"]) for v in grid} == {(k, "multi")}
        transfer = {str(v["model_config"].get("transfer_from")) for v in grid}
        assert transfer == ({str({"experiment": base_experiment})} if name.endswith("transfer") else {"None"})
        assert spec["checkpoint_config"]["checkpoint_at_end"] is True and spec["stop"] == {"training_iteration": 100}


@pytest.mark.parametrize("base, novel", [("mt3", "mt5"), ("mt5", "mt7")])
def test_each_transfer_sweep_starts_with_its_base_tasks_comparison_itself(base, novel):
    """Its base experiment is minigrid_<base>_comparison.yaml's, so one run gives both (at 5 seeds: the same trials)."""
    comparison = load_experiments(str(ROOT / f"tuned_examples/sweeps/minigrid_{base}_comparison.yaml"))
    transfer = load_experiments(str(ROOT / f"tuned_examples/sweeps/minigrid_transfer_{base}_{novel}.yaml"), Overrides(num_seeds=5))
    assert transfer[f"{base}-comparison"] == comparison[f"{base}-comparison"]


def test_issue_20_new_methods_on_mt3_three_seeds_each_build():
    """minigrid_mt3_new_methods.yaml: CARE, FiLM, Soft-Modules, PaCo x seeds 0-2, multi-head, and every
    variant builds into a validated config, as `rllib train file` does."""
    from rllib_moore.spec import build_config

    spec = load_experiments(str(ROOT / "tuned_examples/sweeps/minigrid_mt3_new_methods.yaml"))["mt3-new-methods"]
    grid = expand_grid(spec["config"])
    assert {(v["seed"], v["model_config"]["method"]) for v in grid} == {
        (s, m) for s in range(3) for m in ("care", "film", "soft_modules", "paco")}
    assert spec["stop"] == {"training_iteration": 100} and all(v["model_config"]["heads"] == "multi" for v in grid)
    for variant in grid:
        build_config(spec["run"], spec["env"], variant)
