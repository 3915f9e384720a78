"""The task-balanced replay reserves its capacity without touching it, under RLlib's seeding too."""

import numpy as np
import torch

from rllib_moore.algorithms.replay import TaskBalancedReplay


def resident_bytes() -> int:
    """This process's resident memory (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def test_replay_capacity_is_not_resident_under_deterministic_algorithms():
    # RLlib's seeding turns deterministic algorithms on (CPU torch), which makes torch.empty fill
    # its memory; the replay must still only reserve it: 10 tasks x 200k x 84 floats = 672 MB.
    was = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        before = resident_bytes()
        replay = TaskBalancedReplay(num_tasks=10, capacity_per_task=200_000, obs_dim=39, act_dim=4)
        grown = resident_bytes() - before
    finally:
        torch.use_deterministic_algorithms(was)
    assert grown < 64 * 2**20, f"the empty replay made {grown / 2**20:.0f} MiB resident"
    n = 10 * 3
    replay.add(
        np.repeat(np.arange(10), 3), obs=np.ones((n, 39)), actions=np.ones((n, 4)), rewards=np.arange(n, dtype=float),
        new_obs=np.ones((n, 39)), terminateds=np.zeros(n),
    )
    batch = replay.sample(per_task=2)
    assert torch.isfinite(batch["rewards"]).all() and batch["rewards"].shape == (20,)
