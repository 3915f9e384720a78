"""The files of a Tune trial directory: the names of those this package adds, and the check that a
checkpoint's files read back (a damaged one is named with the checkpoint to use instead)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

# <trial>/final_evaluation.json: the evaluation of a trial's final weights, one result row (written
# by rllib_moore.checkpoints.write_final_evaluation when a trial ends; read by rllib_moore.analysis).
FINAL_EVALUATION_FILE = "final_evaluation.json"

CHECKPOINT_PREFIX = "checkpoint_"  # Tune's checkpoint directories: <trial>/checkpoint_000010


def checkpoint_dir_of(path: Path) -> Path | None:
    """The checkpoint_N directory that path is or lies in, else None."""
    return next((p for p in (path, *path.parents) if p.name.startswith(CHECKPOINT_PREFIX)), None)


def previous_checkpoint(path: Path) -> Path | None:
    """The newest other checkpoint_N of the trial that path's checkpoint belongs to, older than it, else None."""
    checkpoint = checkpoint_dir_of(path)
    if checkpoint is None:
        return None
    older = sorted(p for p in checkpoint.parent.glob(CHECKPOINT_PREFIX + "*") if p.is_dir() and p.name < checkpoint.name)
    return older[-1] if older else None


def damaged_file(directory: Path) -> tuple[Path, str] | None:
    """(the first pickle or JSON file under directory that does not read back in full, its reader's
    error), or None where every one does."""
    for file in sorted(directory.rglob("*")):
        try:
            if file.suffix == ".pkl":
                with open(file, "rb") as f:
                    pickle.load(f)
            elif file.suffix == ".json":
                json.loads(file.read_text())
        except Exception as error:  # noqa: BLE001 - whatever the reader raises is the damage to report
            return file, f"{type(error).__name__}: {error}"
    return None


def damaged_checkpoint_message(directory: Path) -> str | None:
    """One line naming the damaged file of a checkpoint and the checkpoint to use instead, or None
    where every file reads back."""
    found = damaged_file(directory)
    if found is None:
        return None
    file, error = found
    previous = previous_checkpoint(file)
    fix = (f"use the trial's previous checkpoint, {previous}" if previous is not None
           else "no earlier checkpoint of this trial is left: train it again (or copy the file from a backup)")
    return f"checkpoint file {file} is damaged ({error}); {fix}"
