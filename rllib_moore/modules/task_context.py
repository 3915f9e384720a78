"""What CARE and FiLM share: each task's embedding (learned from the task id or read from a file),
their settings, and the trunk on [encoding, context] before the head."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig
from rllib_moore.modules.heads import build_head
from rllib_moore.modules.layers import relu_layers
from rllib_moore.rules import NONE, STRING, Rule, SettingError, integer, list_of

WIDTHS = Rule("a list of integers >= 1 (one per hidden layer; [] for none)", list_of(integer(1), non_empty=False).test)
# CARE's and FiLM's own settings (NetworkConfig's task_embedding_dim, task_embeddings_file, encoder_hidden, trunk_hidden).
TASK_CONTEXT_RULES: dict[str, Rule] = {
    "task_embedding_dim": integer(1), "task_embeddings_file": STRING | NONE, "encoder_hidden": WIDTHS, "trunk_hidden": WIDTHS,
}


def load_task_embeddings(path: str, num_tasks: int) -> torch.Tensor:
    """The user's per-task embeddings [T, e] from a .npy file or a .json list of lists."""
    file = Path(path).expanduser()
    if not file.is_file():
        raise SettingError(f"model_config.task_embeddings_file: {path!r} does not exist; give a .npy or .json file of shape [num_tasks, e]")
    rows = np.load(file) if file.suffix == ".npy" else np.asarray(json.loads(file.read_text()), dtype=np.float32)
    if rows.ndim != 2 or rows.shape[0] != num_tasks:
        raise SettingError(
            f"model_config.task_embeddings_file: {path!r} has shape {list(rows.shape)}; "
            f"give one embedding per task, shape [{num_tasks}, e]"
        )
    return torch.as_tensor(rows, dtype=torch.float32)


class TaskContext(nn.Module):
    """z_c [B, e] of each sample's task: a learned nn.Embedding(T, e) row, or, with
    task_embeddings_file, the file's frozen row [e_file] through a learned Linear(e_file -> e)
    (CARE's context encoder over fixed task descriptions)."""

    def __init__(self, num_tasks: int, cfg: NetworkConfig):
        super().__init__()
        self.dim = cfg.task_embedding_dim
        self.embedding = self.projection = None
        if cfg.task_embeddings_file is None:
            self.embedding = nn.Embedding(num_tasks, self.dim)
        else:
            fixed = load_task_embeddings(cfg.task_embeddings_file, num_tasks)  # [T, e_file]
            self.register_buffer("fixed", fixed)  # frozen: in the state dict, never trained
            self.projection = nn.Linear(fixed.shape[1], self.dim)

    def forward(self, task_id: torch.Tensor) -> torch.Tensor:
        """task_id [B] -> z_c [B, e]."""
        if self.embedding is not None:
            return self.embedding(task_id)
        return self.projection(self.fixed[task_id])


def check_no_task_id_input(cfg: NetworkConfig) -> None:
    """CARE and FiLM read the task from their context, not from a one-hot appended to the state."""
    if cfg.task_id_in_input:
        raise SettingError(
            f"model_config.task_id_in_input: true is not used by method '{cfg.method}' (its task context "
            f"z_c carries the task); remove it or set it to false"
        )



def trunk_and_head(num_tasks: int, in_dim: int, out_dim: int, cfg: NetworkConfig) -> tuple[nn.Sequential, nn.Module]:
    """The trunk on [encoding, context] [B, in_dim] (the ReLU layers of trunk_hidden) and the output functions of build_head on it."""
    trunk = relu_layers(in_dim, cfg.trunk_hidden)
    return trunk, build_head(num_tasks, cfg.trunk_hidden[-1] if cfg.trunk_hidden else in_dim, out_dim, cfg)
