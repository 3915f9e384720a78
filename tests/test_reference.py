"""docs/yaml-reference.md is generated from the checks' own rules (rllib_moore/reference.py) and is not stale."""

from __future__ import annotations

from pathlib import Path

import pytest

from rllib_moore import reference
from rllib_moore.algorithms.mtppo import MTPPOConfig
from rllib_moore.algorithms.checks import MTPPO_RULES, MTSAC_RULES
from rllib_moore.modules.methods import model_config_rules

PAGE = Path(__file__).resolve().parents[1] / "docs" / "yaml-reference.md"


def test_the_yaml_reference_page_is_the_generated_one():
    assert PAGE.read_text() == reference.yaml_reference(), (
        "docs/yaml-reference.md is stale; remake it: python -m rllib_moore.reference > docs/yaml-reference.md")


def test_every_checked_key_has_its_row_with_its_rule_and_default():
    page = PAGE.read_text()
    for key in {*MTPPO_RULES, *MTSAC_RULES, *model_config_rules()} - {"env", "env_config"}:
        assert f"| `{key}` |" in page, key
    row = next(line for line in page.splitlines() if line.startswith("| `minibatch_size_per_task` |"))
    assert f"`{MTPPOConfig().minibatch_size_per_task}`" in row and MTPPO_RULES["minibatch_size_per_task"].expect in row


def test_a_setting_without_a_meaning_is_refused(monkeypatch):
    monkeypatch.setitem(MTPPO_RULES, "a_new_setting", MTPPO_RULES["pcgrad"])
    monkeypatch.setattr(MTPPOConfig, "a_new_setting", False, raising=False)
    with pytest.raises(ValueError, match="setting 'a_new_setting' has no meaning to show; add a comment where its default is set"):
        reference.yaml_reference()
