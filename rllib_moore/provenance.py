"""What produced a result: the versions of the packages that decide it and the git commit.

Imports nothing from the package, so every layer (trials, benchmarks, reports) can record it.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

# The distributions whose versions change what a run computes.
PACKAGES = ("rllib-moore", "torch", "ray", "gymnasium", "minigrid", "metaworld", "mujoco", "numpy")
PROVENANCE_FILE = "provenance.json"

_PACKAGE_DIR = Path(__file__).resolve().parent


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """The installed version of each distribution (None where it is not installed)."""
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _git(*args: str) -> str | None:
    """stdout of `git -C <package dir> ARGS`, or None where git or a checkout is missing."""
    try:
        out = subprocess.run(["git", "-C", str(_PACKAGE_DIR), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_commit() -> dict | None:
    """{"commit": sha, "dirty": bool} of the checkout this package runs from; None outside one.

    Dirty means a tracked file differs from the commit (untracked files, e.g. results, do not
    count). A package installed into a venv that lies inside some checkout is not that checkout's
    code, so the package directory must be the checkout's own `rllib_moore/`.
    """
    top = _git("rev-parse", "--show-toplevel")
    if top is None or (Path(top).resolve() / _PACKAGE_DIR.name) != _PACKAGE_DIR:
        return None
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no")
    if commit is None or status is None:
        return None
    return {"commit": commit, "dirty": bool(status)}


def cpu_model() -> str:
    """The CPU's model name ('AMD EPYC', 'Intel(R) Xeon(R) ...'): /proc/cpuinfo's on Linux,
    platform.processor() elsewhere, else the architecture."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_isa() -> str:
    """The vector instruction set torch's CPU kernels run with ('AVX2', 'AVX512', ...): a run repeats
    itself to the bit on one ISA, not across two (the kernels sum in another order)."""
    import torch

    return torch.backends.cpu.get_cpu_capability()


def machine() -> dict:
    """The CPU, its ISA and core count: the speed of a run, whether bf16 had hardware (docs/speed.md) and whether another run can repeat it bit for bit."""
    return {"cpu": cpu_model(), "isa": cpu_isa(), "cores": os.cpu_count()}


def provenance() -> dict:
    """Package versions, git commit, Python, the machine and the time: one record to store beside a result."""
    return {
        "packages": package_versions(),
        "git": git_commit(),
        "python": platform.python_version(),
        "machine": machine(),
        "recorded_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
