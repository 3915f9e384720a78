"""Task-balanced replay: one ring buffer per task; every batch holds the same count from each task.

Transitions are stored as torch tensors [n_tasks, capacity, ...] and batches are gathered with
one index per column, rows grouped by task: batch row (t * n + j) is the j-th sample of task t.
"""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.core.columns import Columns

from rllib_moore.envs.multitask import OBS, TASK_ID

# The flat batch columns MooreSACTorchRLModule._forward_train reads.
COLUMNS = (Columns.OBS, Columns.ACTIONS, Columns.REWARDS, Columns.NEXT_OBS, Columns.TERMINATEDS)


class TaskBalancedReplay:
    """Per-task FIFO buffers of (s, a, r, s', terminated); sample(n) draws n per task, uniformly."""

    def __init__(self, num_tasks: int, capacity_per_task: int, obs_dim: int, act_dim: int, seed: int = 0):
        self.num_tasks, self.capacity = num_tasks, capacity_per_task
        shape = {Columns.OBS: (obs_dim,), Columns.ACTIONS: (act_dim,), Columns.REWARDS: (),
                 Columns.NEXT_OBS: (obs_dim,), Columns.TERMINATEDS: ()}
        # np.empty only reserves memory: pages are touched as the buffers fill (torch.empty would
        # fill all of it with NaN under torch.use_deterministic_algorithms, which RLlib turns on
        # when it seeds a CPU build of torch: 3.4 GB for MT10 at 1M transitions per task).
        self.storage = {
            c: torch.from_numpy(np.empty((num_tasks, capacity_per_task, *s), dtype=np.float32))
            for c, s in shape.items()
        }
        self.size = np.zeros(num_tasks, dtype=np.int64)
        self.next_index = np.zeros(num_tasks, dtype=np.int64)
        self.generator = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return int(self.size.sum())

    def min_task_size(self) -> int:
        """Transitions held by the emptiest task's buffer."""
        return int(self.size.min())

    def add(self, task_id: np.ndarray, **columns: np.ndarray) -> None:
        """Appends transitions: task_id [N] and one [N, ...] array per column of COLUMNS."""
        for t in np.unique(task_id):
            rows = np.flatnonzero(task_id == t)
            slots = (self.next_index[t] + np.arange(len(rows))) % self.capacity
            keep = slice(-min(len(rows), self.capacity), None)  # more rows than capacity: the newest
            for c in COLUMNS:
                self.storage[c][t, torch.from_numpy(slots[keep])] = torch.as_tensor(
                    columns[c][rows[keep]], dtype=torch.float32)
            self.next_index[t] = (self.next_index[t] + len(rows)) % self.capacity
            self.size[t] = min(self.capacity, self.size[t] + len(rows))

    def add_episodes(self, episodes: list) -> int:
        """Adds every transition of RLlib SingleAgentEpisodes (chunks) with {obs, task_id} observations."""
        parts = []
        for episode in episodes:
            if len(episode) == 0:
                continue
            obs = episode.get_observations()  # {"obs": [T+1, o], "task_id": [T+1]}
            terminated = np.zeros(len(episode), dtype=np.float32)
            terminated[-1] = float(episode.is_terminated)
            parts.append({
                TASK_ID: np.asarray(obs[TASK_ID][:-1]),
                Columns.OBS: np.asarray(obs[OBS][:-1]),
                Columns.NEXT_OBS: np.asarray(obs[OBS][1:]),
                Columns.ACTIONS: np.asarray(episode.get_actions()),
                Columns.REWARDS: np.asarray(episode.get_rewards()),
                Columns.TERMINATEDS: terminated,
            })
        if not parts:
            return 0
        merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        self.add(merged.pop(TASK_ID), **merged)
        return len(merged[Columns.OBS])

    def sample(self, per_task: int, num_batches: int = 1) -> dict[str, torch.Tensor]:
        """num_batches task-balanced batches back to back: [num_batches * n_tasks * per_task] rows."""
        if self.min_task_size() == 0:
            raise ValueError("a task's replay buffer is empty; sample only after every task has stepped")
        n, t = num_batches, self.num_tasks
        size = torch.from_numpy(self.size).view(1, t, 1)
        index = (torch.rand((n, t, per_task), generator=self.generator) * size).long()  # [n, T, m]
        task = torch.arange(t).view(1, t, 1).expand_as(index)
        batch = {c: s[task, index].reshape(n * t * per_task, *s.shape[2:]) for c, s in self.storage.items()}
        batch[TASK_ID] = task.reshape(-1)
        return batch

    def get_state(self) -> dict:
        """The filled part of every buffer, as tensors and plain containers only (a checkpoint
        file of it loads with torch.load(..., weights_only=True))."""
        filled = int(self.size.max())
        return {
            "size": torch.from_numpy(self.size.copy()), "next_index": torch.from_numpy(self.next_index.copy()),
            "generator": self.generator.get_state(),
            "storage": {c: s[:, :filled].clone() for c, s in self.storage.items()},
        }

    def set_state(self, state: dict) -> None:
        """Restores get_state()'s buffers; a state of other shapes raises (numpy arrays, as older
        checkpoints hold them, are taken too)."""
        size, next_index = np.asarray(state["size"], dtype=np.int64), np.asarray(state["next_index"], dtype=np.int64)
        filled = int(size.max())
        problem = None
        if size.shape != self.size.shape or next_index.shape != self.next_index.shape:
            problem = f"it holds {size.shape[0]} tasks, this replay {self.num_tasks}"
        elif filled > self.capacity or (size < 0).any() or (next_index >= self.capacity).any():
            problem = f"its buffers hold up to {filled} transitions, this replay's capacity is {self.capacity}"
        elif set(state["storage"]) != set(self.storage):
            problem = f"it has the columns {sorted(state['storage'])}, not {sorted(self.storage)}"
        else:
            for c, s in self.storage.items():
                saved = torch.as_tensor(state["storage"][c])
                if saved.shape != (*s.shape[:1], filled, *s.shape[2:]):
                    problem = f"its column {c} has shape {tuple(saved.shape)}, not {(s.shape[0], filled, *s.shape[2:])}"
        if problem:
            raise ValueError(f"the replay state does not fit this replay ({problem}); restore it into a run "
                             "of the same task set, replay_capacity_per_task and observation/action sizes")
        for c, s in self.storage.items():
            s[:, :filled] = torch.as_tensor(state["storage"][c])
        self.size[:] = size
        self.next_index[:] = next_index
        self.generator.set_state(torch.as_tensor(state["generator"]))
