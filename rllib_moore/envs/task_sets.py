"""The task sets of the paper: one place for every task list."""

from __future__ import annotations

# MiniGrid task sets (the authors' scripts: docs/authors_settings.md, MiniGrid: MTPPO settings). Order = task id.
MINIGRID_TASK_SETS: dict[str, list[str]] = {
    "MT3": [
        "MiniGrid-LavaGapS7-v0",
        "MiniGrid-RedBlueDoors-6x6-v0",
        "MiniGrid-MemoryS11-v0",
    ],
    "MT5": [
        "MiniGrid-DoorKey-6x6-v0",
        "MiniGrid-LavaGapS7-v0",
        "MiniGrid-RedBlueDoors-6x6-v0",
        "MiniGrid-DistShift1-v0",
        "MiniGrid-MemoryS11-v0",
    ],
    "MT7": [
        "MiniGrid-DoorKey-6x6-v0",
        "MiniGrid-DistShift1-v0",
        "MiniGrid-RedBlueDoors-6x6-v0",
        "MiniGrid-LavaGapS7-v0",
        "MiniGrid-MemoryS11-v0",
        "MiniGrid-SimpleCrossingS9N2-v0",
        "MiniGrid-MultiRoom-N2-S4-v0",
    ],
}

# Novel tasks of the transfer setting: base set -> (target set, tasks new to it).
MINIGRID_TRANSFER: dict[str, tuple[str, list[str]]] = {
    "MT3": ("MT5", ["MiniGrid-DoorKey-6x6-v0", "MiniGrid-DistShift1-v0"]),
    "MT5": ("MT7", ["MiniGrid-SimpleCrossingS9N2-v0", "MiniGrid-MultiRoom-N2-S4-v0"]),
}


def short_task_name(gym_id: str) -> str:
    """'MiniGrid-LavaGapS7-v0' -> 'LavaGapS7' (the name used in result keys)."""
    name = gym_id
    for prefix in ("MiniGrid-",):
        if name.startswith(prefix):
            name = name[len(prefix):]
    if name.rsplit("-", 1)[-1].startswith("v") and name.rsplit("-", 1)[-1][1:].isdigit():
        name = name.rsplit("-", 1)[0]
    return name
