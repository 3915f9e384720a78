"""How the tests run the `rllib` console script: as a user would, in a subprocess."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MT3 = ROOT / "tuned_examples" / "minigrid_mt3_moore.yaml"
RLLIB = shutil.which("rllib") or str(Path(sys.executable).with_name("rllib"))


def rllib(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """`rllib ARGS` in cwd, its output captured (uv's runtime env off: Ray would start workers through uv)."""
    env = {**os.environ, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}
    return subprocess.run([RLLIB, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
