"""Reproducible installs and results: constraints.txt, and the provenance every trial records."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
from pyarrow import fs as pafs

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

from rllib_moore.algorithms.callbacks import record_provenance
from rllib_moore.provenance import PACKAGES, PROVENANCE_FILE, git_commit, package_versions

ROOT = Path(__file__).resolve().parents[1]
PROVENANCE_PY = ROOT / "rllib_moore" / "provenance.py"

def constraints() -> dict[str, str]:
    """name (normalised) -> version of every `name==version` line of constraints.txt."""
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9._-]+)==([A-Za-z0-9.!+_-]+)", line)
            assert m, f"constraints.txt: {line!r} is not an exact pin name==version"
            pins[normalise(m.group(1))] = m.group(2)
    return pins


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pip_installs() -> dict[str, list[list[str]]]:
    """Every `pip install` command of the README's first two commands, .ci/run and the Dockerfiles."""
    readme = (ROOT / "README.md").read_text()
    sources = {
        "README.md": " && ".join(re.findall(r"```bash\n(.*?)```", readme, re.S)[:2]),
        ".ci/run": (ROOT / ".ci" / "run").read_text(),
        "docker/Dockerfile.cpu": (ROOT / "docker" / "Dockerfile.cpu").read_text(),
        "docker/Dockerfile.cuda": (ROOT / "docker" / "Dockerfile.cuda").read_text(),
    }
    out = {}
    for name, text in sources.items():
        text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
        parts = [shlex.split(p) for p in re.split(r"&&|\n", text) if "pip install" in p]
        out[name] = [p[p.index("pip"):] for p in parts]
    return out


def test_constraints_pin_every_dependency_but_the_package():
    pins = constraints()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = project["dependencies"] + project["optional-dependencies"]["test"]
    names = {normalise(re.match(r"[A-Za-z0-9._-]+", req).group()) for req in wanted}
    assert names <= set(pins), f"not pinned in constraints.txt: {sorted(names - set(pins))}"
    assert "rllib-moore" not in pins  # pip cannot constrain the project it installs
    assert "+" not in pins["torch"]  # 2.13.0 matches the CPU and the CUDA wheels


def test_installed_versions_are_the_constraints():
    """This environment is the tested one (a venv installed with -c constraints.txt)."""
    pins = constraints()
    for name, version in package_versions(PACKAGES[1:]).items():
        assert version is not None, f"{name} is not installed"
        assert version.split("+")[0] == pins[normalise(name)], (name, version, pins[normalise(name)])


def test_every_install_uses_the_constraints():
    installs = pip_installs()
    for source, commands in installs.items():
        assert commands, f"{source}: no pip install"
        for words in commands:
            if "-e" in words:  # the package's install (not e.g. `pip install --upgrade pip`)
                assert "-c" in words and words[words.index("-c") + 1] == "constraints.txt", (source, words)


def load_provenance_copy(directory: Path):
    """provenance.py copied into directory/rllib_moore/ and imported from there."""
    (directory / "rllib_moore").mkdir(parents=True)
    target = directory / "rllib_moore" / "provenance.py"
    shutil.copy(PROVENANCE_PY, target)
    spec = importlib.util.spec_from_file_location(f"provenance_copy_{abs(hash(directory))}", target)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def git(*args: str, cwd: Path) -> str:
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_commit_of_a_checkout_its_dirt_and_none_outside(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    git("init", "-q", cwd=repo)
    module = load_provenance_copy(repo)
    git("add", "rllib_moore/provenance.py", cwd=repo)
    git("commit", "-q", "-m", "c", cwd=repo)
    (repo / "untracked.txt").write_text("results do not make a tree dirty")
    assert module.git_commit() == {"commit": git("rev-parse", "HEAD", cwd=repo), "dirty": False}
    (repo / "rllib_moore" / "provenance.py").write_text("# changed\n")
    assert module.git_commit()["dirty"] is True
    # A package installed into a venv inside a checkout is not that checkout's code.
    assert load_provenance_copy(repo / ".venv" / "site-packages").git_commit() is None
    assert load_provenance_copy(tmp_path / "nogit").git_commit() is None


def test_record_provenance_appends_one_record_per_start(tmp_path):
    trial = tmp_path / "trial"
    record_provenance(pafs.LocalFileSystem(), str(trial))
    record_provenance(pafs.LocalFileSystem(), str(trial))  # e.g. after --resume
    records = json.loads((trial / PROVENANCE_FILE).read_text())
    assert len(records) == 2
    assert records[0]["packages"] == package_versions() and records[0]["git"] == git_commit()
    assert records[0]["machine"]["cores"] == os.cpu_count() and records[0]["machine"]["cpu"] and records[0]["machine"]["isa"]


def test_every_benchmark_json_records_provenance():
    """Each benchmarks/*.py that writes a JSON record puts the provenance in it."""
    writers = [p for p in sorted((ROOT / "benchmarks").glob("*.py"))
               if re.search(r"json\.dump\(|write_text\(json\.dumps", p.read_text())]
    assert len(writers) >= 10, writers
    for path in writers:
        assert re.search(r"[\"']provenance[\"']", path.read_text()), f"{path.name} writes JSON without provenance"
