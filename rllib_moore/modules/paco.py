"""PaCo (Sun et al. 2022, "PaCo: Parameter-Compositional Multi-Task Reinforcement Learning").

Task c's network has the parameters theta_c = Phi w_c: Phi [n, K] is a shared set of K parameter
vectors of one whole network (n its parameter count), w_c [K] the task's composition weights. The
network is a template (a single-task network, never trained itself) run with each task's theta_c
through torch.func.functional_call, the rows grouped by task.

Template: on vector states the JAX reference's MLP, expert_hidden (400-400-400) with ReLU and a
linear output layer (K = 5: the MT10 actor has 5 x 340,008 + 10 x 5 = 1,700,090 parameters, McLean
et al. 2025's 1.70M); on images the paper's CNN (one expert), tanh and the head_hidden MLP, as
`single_expert`. The heads setting does not apply: every layer is task-specific through w_c.
Init: the K parameter vectors are K independent PyTorch inits of the template; w_c is a random
non-negative direction of unit norm (our choice), so theta_c starts at the template init's scale.
The loss maskout (a task whose loss is above a threshold leaves the total loss) and the reset of a
diverged task's w_c run in MTSAC's learner (algorithms/paco_maskout.py); the network gives
`reset_task_weights_`.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.func import functional_call

from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.layers import CNNEmbedding, tanh_mlp
from rllib_moore.modules.method import Method
from rllib_moore.rules import integer

RESET_INTERPOLATE, RESET_COPY = "interpolate", "copy"  # PaCo's two w-reset rules (reset_task_weights_)


def build_template(input_shape: tuple[int, ...], out_dim: int, cfg: NetworkConfig) -> nn.Module:
    """The single-task network whose parameters PaCo composes."""
    if len(input_shape) == 3:
        cnn = CNNEmbedding(input_shape)
        return nn.Sequential(cnn, nn.Tanh(), tanh_mlp(cnn.out_dim, cfg.head_hidden, out_dim))
    dims = (input_shape[0], *cfg.expert_hidden)
    layers: list[nn.Module] = []
    for d_in, d_out in zip(dims, dims[1:]):
        layers += [nn.Linear(d_in, d_out), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(dims[-1], out_dim))


def random_task_weights(num_tasks: int, k: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """[T, K]: per task a uniform non-negative vector scaled to unit norm."""
    w = torch.rand(num_tasks, k, generator=generator)
    return w / w.norm(dim=-1, keepdim=True)


class PaCoNetwork(nn.Module):
    """pi(s, c) = template(s; Phi w_c)."""

    def __init__(self, input_shape: tuple[int, ...], num_tasks: int, out_dim: int, cfg: NetworkConfig):
        super().__init__()
        k = cfg.num_parameter_sets
        inits = [build_template(input_shape, out_dim, cfg) for _ in range(k)]  # K independent inits
        self.names = [name for name, _ in inits[0].named_parameters()]
        self.shapes = [p.shape for p in inits[0].parameters()]
        flat = [torch.cat([p.detach().flatten() for p in net.parameters()]) for net in inits]
        self.parameter_sets = nn.Parameter(torch.stack(flat))  # [K, n]: Phi^T
        self.task_weights = nn.Parameter(random_task_weights(num_tasks, k))  # [T, K]: w_c per row
        self.template = [inits[0].to("meta")]  # a list: its parameters are not this module's (only its structure runs)
        self.num_tasks = num_tasks
        self.out_dim = out_dim

    def task_parameters(self, tasks: torch.Tensor) -> torch.Tensor:
        """theta_c = Phi w_c of each task in tasks [P]: [P, n]."""
        return self.task_weights[tasks] @ self.parameter_sets

    def forward(self, x: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
        """x [B, ...], task_id [B] -> [B, out_dim]: each task's rows through the template with theta_c."""
        if not task_id.numel():
            return x.new_empty(0, self.out_dim)
        counts = torch.bincount(task_id, minlength=self.num_tasks).tolist()  # group sizes, on the host
        if len(counts) > self.num_tasks:
            raise ValueError(f"task id {len(counts) - 1} has no weights ({self.num_tasks} tasks); use a module built for this task set")
        order = torch.argsort(task_id, stable=True)
        groups = [g for g in torch.split(x[order], counts) if len(g)]
        present = torch.tensor([t for t, n in enumerate(counts) if n], device=x.device, dtype=torch.long)
        thetas = self.task_parameters(present)  # [P, n]
        outs = [functional_call(self.template[0], self.unflatten(theta), (g,)) for theta, g in zip(thetas, groups)]
        grouped = torch.cat(outs)  # [B, out] in task order
        out = torch.empty_like(grouped)
        out[order] = grouped  # back in the rows' order
        return out

    def unflatten(self, theta: torch.Tensor) -> dict[str, torch.Tensor]:
        """One task's flat parameters [n] as the template's named parameters."""
        sizes = [s.numel() for s in self.shapes]
        return {name: t.view(shape) for name, t, shape in zip(self.names, torch.split(theta, sizes), self.shapes)}

    @torch.no_grad()
    def reset_task_weights_(self, diverged: torch.Tensor, method: str = RESET_INTERPOLATE,
                            generator: torch.Generator | None = None) -> None:
        """PaCo's w-reset (the authors' code): w_c of every task where diverged [T] (bool) holds
        becomes a random convex combination of the other tasks' w ("interpolate", the authors'
        MT10 setting) or a copy of one other task's w chosen at random ("copy"); where every task
        diverged, every w_c is drawn anew (random_task_weights; our choice: the authors' code has
        no rule for it). No host sync: the learner calls it after every PaCo update."""
        w = self.task_weights  # [T, K]
        diverged = diverged.to(w.device)
        normal = (~diverged).to(w.dtype)  # [T]
        r = torch.rand(self.num_tasks, self.num_tasks, generator=generator).to(w.device) * normal  # [T, T]: on normal tasks
        if method == RESET_COPY:
            mix = nn.functional.one_hot(r.argmax(dim=1), self.num_tasks).to(w.dtype) * normal  # one other task each
        else:
            mix = r / r.sum(dim=1, keepdim=True).clamp_min(torch.finfo(w.dtype).tiny)  # convex weights
        redrawn = random_task_weights(self.num_tasks, w.shape[1], generator).to(w.device)
        fresh = torch.where(diverged.all(), redrawn, mix @ w)  # [T, K]
        w.copy_(torch.where(diverged[:, None], fresh, w))

def build_paco(spec: NetworkSpec, cfg: NetworkConfig) -> nn.Module:
    """PaCo for spec."""
    return PaCoNetwork(spec.input_shape, spec.num_tasks, spec.out_dim, cfg)


PACO = Method(
    name="paco", build=build_paco, shared=("parameter_sets",), task_loss_maskout=True,
    size=lambda cfg: f"K={cfg.num_parameter_sets}",  # the K parameter sets
    rules={"num_parameter_sets": integer(1)},
    summary="each task's network the composition Phi w_c of K shared parameter sets (Sun et al. 2022)",
)
