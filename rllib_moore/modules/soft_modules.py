"""Soft-Modules (Yang et al. 2020, "Multi-Task Reinforcement Learning with Soft Modularization").

pi(s, c) = f_c(ReLU(sum_i q_i g_L,i)): a base network of L layers of m modules each, whose layer l+1
module j reads ReLU(sum_i p^l_{j,i} g_{l,i}), the outputs g_{l,i} of layer l's modules weighted by
soft module-selection probabilities; and a routing network that computes every p^l [B, m, m] (and
the last layer's weights q [B, m]) from the product of the state embedding f(s) and the task
embedding h(c), each layer's routing conditioned on the probabilities of the layers before it.

Defaults: the authors' MT10 network (their Soft-Module code's mt10 config): f(s) an MLP 400-400,
h(c) a Linear of the one-hot task id to 400, L = 2 layers of m = 2 modules of width 256, routing
MLP 256-256 (McLean et al. 2025 count 691k for this actor with one shared linear output layer).
Their MT50 config is num_layers 4, num_modules 4, module_hidden 128. On images (MiniGrid), f(s) is
the paper's CNN (one ConvExperts expert) and the base network runs on its features. The output
function is the package's head (model_config.heads, head_hidden), as for every method.
"""

from __future__ import annotations

import torch
from torch import nn

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.heads import build_head
from rllib_moore.modules.layers import CNNEmbedding, relu_mlp
from rllib_moore.modules.method import Method
from rllib_moore.rules import Rule, integer, list_of


class ModuleLayer(nn.Module):
    """m Linear modules of one base layer, stored [m, in, out]; each module reads its own input."""

    def __init__(self, num_modules: int, in_dim: int, out_dim: int):
        super().__init__()
        linears = [nn.Linear(in_dim, out_dim) for _ in range(num_modules)]  # PyTorch's init, per module
        self.weight = nn.Parameter(torch.stack([l.weight.T for l in linears]).detach())  # [m, in, out]
        self.bias = nn.Parameter(torch.stack([l.bias for l in linears]).detach())  # [m, out]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, m, in] (module j's input at j) or [B, in] (shared by all) -> [B, m, out]."""
        if x.dim() == 2:
            return torch.einsum("bi,mio->bmo", x, self.weight) + self.bias
        return torch.einsum("bmi,mio->bmo", x, self.weight) + self.bias


class RoutingNetwork(nn.Module):
    """The soft module-selection probabilities of every layer from f(s) and h(c).

    e = W(ReLU(f(s) * h(c))) (an MLP of routing_hidden); p^1 = softmax(W_d^1 ReLU(e));
    p^{l+1} = softmax(W_d^{l+1} ReLU(W_u^{l+1} [p^1 .. p^l] * e)), each row over the m source
    modules; the last one (q) has m entries, the weights of the last layer's modules. [p^1 .. p^l]
    concatenates all earlier layers' probabilities, as the authors' code does (the paper writes
    p^l alone: the same for the default L = 2).
    """

    def __init__(self, embed_dim: int, num_tasks: int, num_layers: int, num_modules: int, hidden: tuple[int, ...]):
        super().__init__()
        m, h = num_modules, hidden[-1]
        self.num_modules = m
        self.task_embedding = nn.Linear(num_tasks, embed_dim)  # h(c) = W one_hot(c) + b
        self.trunk = relu_mlp((embed_dim, *hidden))
        self.first = nn.Linear(h, m * m)
        # layers 2..L-1 give [m, m] matrices, the last gives q [m]; each reads all earlier probabilities
        self.conditions = nn.ModuleList(nn.Linear(l * m * m, h) for l in range(1, num_layers))
        self.outputs = nn.ModuleList(nn.Linear(h, m * m if l < num_layers - 1 else m) for l in range(1, num_layers))

    def forward(self, state: torch.Tensor, task_id: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """state f(s) [B, D], task_id [B] -> ([p^1 .. p^{L-1}] each [B, m, m] (rows: target module), q [B, m])."""
        one_hot = nn.functional.one_hot(task_id, self.task_embedding.in_features).to(state.dtype)
        e = self.trunk(torch.relu(state * self.task_embedding(one_hot)))  # [B, h]
        m = self.num_modules
        flat = [torch.softmax(self.first(torch.relu(e)).view(-1, m, m), dim=-1).flatten(1)]  # [B, m m]
        for condition, output in zip(self.conditions, self.outputs):
            c = torch.relu(condition(torch.cat(flat, dim=-1)) * e)  # [B, h]
            flat.append(torch.softmax(output(c).view(len(c), -1, m), dim=-1).flatten(1))
        return [p.view(-1, m, m) for p in flat[:-1]], flat[-1]


class SoftModulesNetwork(nn.Module):
    """pi(s, c) = f_c(ReLU(sum_i q_i g_{L,i})), the base network routed by p^1 .. p^{L-1}, q."""

    def __init__(self, input_shape: tuple[int, ...], num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        if len(input_shape) == 3:
            self.state_embedding: nn.Module = CNNEmbedding(input_shape)
            embed_dim = self.state_embedding.out_dim
        else:
            self.state_embedding = relu_mlp((input_shape[0], *cfg.embedding_hidden))
            embed_dim = cfg.embedding_hidden[-1]
        m, width = cfg.num_modules, cfg.module_hidden
        self.routing = RoutingNetwork(embed_dim, num_tasks, cfg.num_layers, m, tuple(cfg.routing_hidden))
        self.layers = nn.ModuleList(ModuleLayer(m, embed_dim if l == 0 else width, width) for l in range(cfg.num_layers))
        self.head = build_head(num_tasks, width, out_dim, cfg)

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]."""
        state = self.state_embedding(x)  # [B, D]: f(s)
        probs, last = self.routing(state, task_id)  # L-1 x [B, m, m], [B, m]
        g = self.layers[0](torch.relu(state))  # [B, m, w]: every first-layer module on ReLU(f(s))
        for p, layer in zip(probs, self.layers[1:]):
            g = layer(torch.relu(torch.bmm(p, g)))  # [B, m, w]: module j reads ReLU(sum_i p_{j,i} g_i)
        v = torch.relu(torch.bmm(last.unsqueeze(1), g).squeeze(1))  # [B, w]
        return self.head(v, task_id)  # [B, out_dim]


def build_soft_modules(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """Soft-Modules for spec: the MLP f(s) of a vector input, the CNN's of an image."""
    return SoftModulesNetwork(spec.input_shape, spec.num_tasks, spec.out_dim, cfg)


SOFT_MODULES = Method(
    name="soft_modules", build=build_soft_modules, shared=("state_embedding", "layers"),
    size=lambda cfg: f"{cfg.num_layers}x{cfg.num_modules}",  # layers x modules per layer
    rules={
        "num_layers": integer(2),
        "num_modules": integer(1),
        "module_hidden": integer(1),
        "routing_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
        "embedding_hidden": Rule("a non-empty list of integers >= 1", list_of(integer(1)).test),
    },
    summary="layers of modules, routed per sample by soft probabilities from the state and the task (Yang et al. 2020)",
)
