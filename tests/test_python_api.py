"""docs/python-api.md's ```python snippets and README's example run as written (so they cannot drift)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from console import cli_env

ROOT = Path(__file__).resolve().parents[1]


def python_api_snippets() -> list[str]:
    """The ```python blocks of docs/python-api.md, in order."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "python-api.md").read_text(), re.S)
    assert len(blocks) == 3, f"expected 3 python blocks (MTPPO, Tune, MTSAC), found {len(blocks)}"
    return blocks


def readme_example() -> str:
    """The one ```python block of README.md (its "In Python" example)."""
    (block,) = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return block


def run_snippets(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """Runs code in a fresh Python process (its own Ray instance) in cwd."""
    env = cli_env()
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300, env=env)


def test_mtppo_snippet_and_tune_sweep_run(tmp_path):
    mtppo, sweep, _ = python_api_snippets()
    assert "MTPPOConfig" in mtppo and "tune.Tuner" in sweep
    checks = """
assert logits.shape == (1, 7) and 0 <= action < 7, (logits.shape, action)
assert result["num_env_steps_sampled_lifetime"] == 64 * 3, result["num_env_steps_sampled_lifetime"]
assert results.num_errors == 0 and len(results) == 2, (results.num_errors, len(results))
print("SEEDS", sorted(r.config["seed"] for r in results))
"""
    readme = readme_example() + '\nprint("README", algo.iteration)\n'
    out = run_snippets(readme + mtppo + sweep + checks, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SEEDS [0, 1]" in out.stdout and "README 1" in out.stdout, out.stdout[-2000:]
    assert (tmp_path / "mt3_moore_checkpoint" / "learner_group" / "learner" / "rl_module" / "default_policy").is_dir()
    trials = [p.parent for p in (tmp_path / "ray_results").glob("*/*/result.json")]
    assert len(trials) == 2, trials
    for trial in trials:  # every Tune trial records what produced it
        (record,) = json.loads((trial / "provenance.json").read_text())
        assert record["packages"]["ray"] and record["packages"]["torch"], record


def test_mtsac_snippet_runs(tmp_path):
    *_, mtsac = python_api_snippets()
    assert "MTSACConfig" in mtsac and "metaworld/MT10-rand" in mtsac
    out = run_snippets(mtsac + '\nprint("ITERATION", algo.iteration)\n', tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert 0.0 <= float(lines[-2]) <= 1.0, lines[-3:]  # the printed success rate
    assert lines[-1] == "ITERATION 1", lines[-3:]
