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
    ks = {v["model_config"]["num_experts"] for v in variants("tuned_examples/sweeps/minigrid_mt7_num_experts.yaml", "mt7-num-experts")}
    assert ks == set(range(1, 11))
    single = variants("tuned_examples/sweeps/minigrid_single_task.yaml", "single-task")
    assert all(len(v["env_config"]["tasks"]) == 1 for v in single) and len(single) == 7 * 30


def test_transfer_sweep_references_its_base_experiment():
    experiments = load_experiments(str(ROOT / "tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml"))
    assert list(experiments) == ["mt3-base", "mt5-transfer", "mt5-scratch"]
    transfer = experiments["mt5-transfer"]
    assert transfer["env"] == "minigrid/MT5-novel"
    assert transfer["config"]["model_config"]["transfer_from"] == {"experiment": "mt3-base"}
    assert experiments["mt3-base"]["checkpoint_config"]["checkpoint_at_end"] is True


def test_num_seeds_and_config_override_every_experiment():
    overrides = Overrides(num_seeds=2, config={"steps_per_task": 500, "model_config": {"num_experts": 3}})
    experiments = load_experiments(str(ROOT / "tuned_examples/sweeps/minigrid_mt3_methods.yaml"), overrides)
    for spec in experiments.values():
        config = spec["config"]
        assert config["seed"] == {"grid_search": [0, 1]} and config["steps_per_task"] == 500
        assert config["model_config"]["num_experts"] == 3 and "heads" in config["model_config"]  # merged, not replaced
