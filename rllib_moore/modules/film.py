"""FiLM (Perez et al. 2018, "FiLM: Visual Reasoning with a General Conditioning Layer"): a small
state encoder whose layers' outputs are scaled and shifted by the task, then a shared trunk on
[encoding, context] (the network of the JAX reference, docs/methods.md).

    z_c = relu(E c)                          # [e]: the task embedding (modules/task_context.py)
    (gamma_l, beta_l)_l = G(z_c)             # the generator MLP: one scalar pair per encoder layer l
    h_l = gamma_l * relu(W_l h_{l-1}) + beta_l   # after the activation, for the hidden layers
    h_L = gamma_L * (W_L h_{L-1}) + beta_L       # and on the linear last layer (e outputs)
    out = f_c(trunk([h_L, z_c]))             # the ReLU trunk (trunk_hidden), then the head (build_head)

The encoder and G are MLPs of `encoder_hidden`; gamma_l and beta_l are one number each per layer
and task (the reference's shape), the same for every feature. On MiniGrid images the encoder is the
paper's CNN (its two ReLU convolutions and its linear last one, each modulated), flattened after
the last modulation (1024 features).
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.experts import ConvExperts
from rllib_moore.modules.layers import relu_mlp
from rllib_moore.modules.method import Method
from rllib_moore.modules.task_context import TASK_CONTEXT_RULES, TaskContext, check_no_task_id_input, trunk_and_head


def build_encoder(input_shape: tuple[int, ...], cfg: NetworkConfig) -> tuple[nn.Sequential, int]:
    """The state encoder and its flat output size: the paper's CNN for [C, H, W], an MLP of encoder_hidden with e outputs for [in]."""
    if len(input_shape) == 3:
        cnn = ConvExperts(1, input_shape)
        return cnn.net, cnn.out_dim
    if len(input_shape) == 1:
        return relu_mlp((input_shape[0], *cfg.encoder_hidden, cfg.task_embedding_dim)), cfg.task_embedding_dim
    raise ValueError(f"observation shape {input_shape} is not supported; use [C, H, W] images or flat vectors")


def modulated(encoder: nn.Sequential) -> list[bool]:
    """Per encoder layer, whether FiLM acts on its output: every ReLU's (after the activation) and the last layer's."""
    return [isinstance(layer, nn.ReLU) or i == len(encoder) - 1 for i, layer in enumerate(encoder)]


class FilmNetwork(nn.Module):
    """f_c(trunk([h_L, z_c])) with h_l = gamma_l(c) * act(layer_l(h_{l-1})) + beta_l(c)."""

    def __init__(self, encoder: nn.Sequential, encoding_size: int, num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        self.encoder = encoder
        self.context = TaskContext(num_tasks, cfg)
        self.num_modulated = sum(modulated(encoder))  # L
        self.generator = relu_mlp((self.context.dim, *cfg.encoder_hidden, 2 * self.num_modulated))  # G: z_c -> L (gamma, beta)
        self.trunk, self.head = trunk_and_head(num_tasks, encoding_size + self.context.dim, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        z = torch.relu(self.context(task_id))  # [B, e]
        return self.head(self.trunk(torch.cat([self.features(x, z), z], dim=-1)), task_id)

    def film_parameters(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(gamma, beta) of every modulated layer: z_c [B, e] -> ([B, L], [B, L])."""
        pairs = self.generator(z).view(z.shape[0], self.num_modulated, 2)  # [B, L, (gamma, beta)]
        return pairs[..., 0], pairs[..., 1]

    def features(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The modulated encoder: x [B, ...], z_c [B, e] -> h_L flattened [B, d]."""
        gamma, beta = self.film_parameters(z)  # [B, L] each
        m = 0  # the next modulated layer
        h = x
        for layer, is_modulated in zip(self.encoder, modulated(self.encoder)):
            h = layer(h)  # [B, C] or [B, C, H, W]
            if is_modulated:
                shape = (h.shape[0], *[1] * (h.dim() - 1))  # one number per sample, broadcast over features
                h = gamma[:, m].view(shape) * h + beta[:, m].view(shape)
                m += 1
        return h.flatten(1)  # [B, d]


def build_film(spec: NetworkSpec, cfg: NetworkConfig) -> FilmNetwork:
    """FiLM on the state encoder for this input (num_experts is not used)."""
    check_no_task_id_input(cfg)
    encoder, encoding_size = build_encoder(spec.input_shape, cfg)
    return FilmNetwork(encoder, encoding_size, spec.num_tasks, spec.out_dim, cfg)


FILM = Method(
    name="film", build=build_film, shared=("encoder",), one_expert=True, rules=TASK_CONTEXT_RULES,
    summary="a small state encoder, each layer scaled and shifted by the task's context z_c; a trunk on [encoding, z_c] (Perez et al. 2018)",
)
