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


def cli_env() -> dict[str, str]:
    """The environment the tests run `rllib` in: uv's runtime env off (Ray would start workers through uv)."""
    return {**os.environ, "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}


def rllib(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """`rllib ARGS` in cwd, its output captured, in cli_env()."""
    return subprocess.run([RLLIB, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=cli_env())


def rllib_main(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`rllib ARGS` through the console script's own function, rllib_moore.cli.main, in this process:
    the same code without the ~6 s of a new Python importing Ray and torch. For bad input that is
    refused before Ray starts; each test of such input also runs one case through `rllib` itself,
    where a stray log line on stderr would show (logging's handlers here write past the capture)."""
    import contextlib
    import io

    from rllib_moore import cli

    stdout, stderr, before = io.StringIO(), io.StringIO(), Path.cwd()
    environ = dict(os.environ)  # main() sets Ray's output variables
    try:
        os.chdir(cwd)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                code = cli.main(list(args))
            except SystemExit as exit_:  # argparse's own usage errors
                code = exit_.code
    finally:
        os.chdir(before)
        os.environ.clear()
        os.environ.update(environ)
    return subprocess.CompletedProcess(["rllib", *args], code, stdout.getvalue(), stderr.getvalue())


def session_states(sid: int) -> dict[int, str]:
    """{pid: state letter} of every process in session `sid`: a run started with start_new_session,
    the CLI and every Ray process it started (Ray's workers leave the process group, not the session)."""
    states = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp, session, ...
        except (OSError, IndexError):
            continue  # the process ended
        if int(fields[3]) == sid:
            states[int(stat.parent.name)] = fields[0]
    return states


def signal_session(sid: int, sig: int) -> None:
    """Sends `sig` to every process of session `sid`."""
    for pid in session_states(sid):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass
