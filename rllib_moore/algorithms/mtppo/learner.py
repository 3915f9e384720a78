"""MTPPO's learner: the PPO loss with its own actor and critic optimisers, the full-batch critic step, PCGrad, the cosine regulariser."""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.policy.sample_batch import SampleBatch
from ray.rllib.utils.annotations import override

from rllib_moore.algorithms.distributed import (
    average_over_learners, broadcast_from_first_learner, max_over_learners, num_learner_processes,
    sum_over_learners,
)
from rllib_moore.algorithms.guards import NonFiniteUpdateGuard
from rllib_moore.algorithms.mtppo.connector import TaskNormalizedGAE, rows_per_task
from rllib_moore.algorithms.pcgrad import pcgrad_mean
from rllib_moore.algorithms.precision import MixedPrecisionLearner
from rllib_moore.algorithms.run_state import LearnerProcessRNG
from rllib_moore.envs.multitask import OBS, TASK_ID, task_set_of
from rllib_moore.modules.cosine import expert_cosine_similarity
from rllib_moore.modules.network import MooreNetwork


PCGRAD_RNG = "pcgrad_rng"  # learner state key of PCGrad's projection-order generator


def _expert_cosine_rows(net: MooreNetwork, batch: dict[str, Any]) -> torch.Tensor:
    """expert_cosine_similarity of one network's expert outputs for every row: [B]."""
    obs = batch[Columns.OBS]
    task = obs[TASK_ID].long()
    return expert_cosine_similarity(net.expert_representations(obs[OBS], task))  # [B]


def _accumulate(total: torch.Tensor | None, grad: torch.Tensor | None, param: torch.Tensor) -> torch.Tensor | None:
    """total + grad, in the parameter's memory layout (None where neither has a gradient).

    autograd.grad may return a transposed (non-contiguous) gradient, which fused Adam would read
    in the wrong element order; backward() gives .grad the parameter's layout, and so does this.
    """
    if grad is None:
        return total
    if total is None:
        return torch.empty_like(param).copy_(grad)
    return total.add_(grad)


class MTPPOTorchLearner(LearnerProcessRNG, MixedPrecisionLearner, NonFiniteUpdateGuard, PPOTorchLearner):
    """PPO loss with a separate actor/critic optimiser and a critic trained for fewer epochs;
    optionally PCGrad over the per-task losses and the cosine regulariser.

    With critic_full_batch the update starts with the critic's full-batch step(s)
    (_create_iterator_if_necessary), and the minibatches that follow train the actor alone.

    Several learners (num_learners > 1) average their gradients themselves, one all_reduce per
    step, instead of through torch DDP: DDP expects the same parameters to get gradients
    in every step, but actor and critic step apart, and PCGrad needs each
    task's gradient summed over the learners before it projects them.
    """

    @override(PPOTorchLearner)
    def build(self) -> None:
        super().build()
        if self.config.learner_num_threads:
            torch.set_num_threads(self.config.learner_num_threads)
        if self._learner_connector is not None:  # Learner's private pipeline (no public accessor)
            self._learner_connector.remove("GeneralAdvantageEstimation")
            self._learner_connector.append(TaskNormalizedGAE(gamma=self.config.gamma, lambda_=self.config.lambda_))
        # PCGrad: each module's per-task losses of the current minibatch, and the projection order's RNG.
        self._task_losses: dict[str, list[torch.Tensor]] = {}
        self._task_present: dict[str, torch.Tensor] = {}  # [T] bool: the tasks with rows in the minibatch
        self._pcgrad_generator = torch.Generator().manual_seed(self.config.seed or 0)
        self._trained_optimizers: dict[str, list[str]] = {}  # module id -> the optimisers this minibatch trains
        self._task_names = task_set_of(self.config).task_names  # for the per-task metrics
        # critic_full_batch false: per module, the rows the critic still trains on in this update.
        self._critic_rows_left: dict[str, int] = {}
        broadcast_from_first_learner([p for m in self.module.values() for p in m.parameters()])  # replicas start equal

    @override(PPOTorchLearner)  # TorchLearner's private build step: the only way to skip DDP's wrapper
    def _make_modules_ddp_if_necessary(self) -> None:
        """No DDP wrapper: compute_gradients averages the gradients over the learners."""

    @override(PPOTorchLearner)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        """RLlib's learner state plus PCGrad's RNG, so a restored run draws the same projection orders."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        # Checkpointable's private component filter, as RLlib's own get_state uses it (no public one).
        if self._check_component(PCGRAD_RNG, components, not_components):
            state[PCGRAD_RNG] = self._pcgrad_generator.get_state()
        return state

    @override(PPOTorchLearner)
    def set_state(self, state: dict) -> None:
        super().set_state(state)
        if PCGRAD_RNG in state:
            self._pcgrad_generator.set_state(state[PCGRAD_RNG])

    @override(PPOTorchLearner)
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        module = self.module[module_id]
        for name, net, lr in (("actor", module.actor, config.lr), ("critic", module.critic, config.critic_lr)):
            params = [p for p in net.parameters() if p.requires_grad]
            if params:  # fused Adam: the non-finite guard skips steps through its found_inf
                self.register_optimizer(
                    module_id=module_id, optimizer_name=name, optimizer=torch.optim.Adam(params, fused=True),
                    params=params, lr_or_lr_schedule=lr,
                )

    @override(PPOTorchLearner)  # Learner's private step: the one place that sees the whole train batch
    def _make_batch_if_necessary(self, training_data):
        batch = super()._make_batch_if_necessary(training_data)
        # critic_full_batch false: the critic trains on the minibatches of its critic_num_epochs
        # epochs (of the largest shard, so that all learners train the critic on the same minibatches).
        epochs = 0 if self.config.critic_full_batch else self.config.critic_num_epochs
        self._critic_rows_left = {
            mid: epochs * int(max_over_learners(torch.tensor(len(b), device=self.device))) if epochs else 0
            for mid, b in batch.policy_batches.items()
        }
        return batch

    @override(PPOTorchLearner)  # Learner's private step: the one place the update's minibatches are made
    def _create_iterator_if_necessary(self, *, training_data, **kwargs):
        """The update's minibatches; with critic_full_batch, led by the critic's full-batch steps."""
        if not self.config.critic_full_batch:
            return super()._create_iterator_if_necessary(training_data=training_data, **kwargs)
        if training_data.data_iterators:
            raise ValueError(
                "critic_full_batch steps the critic on the whole train batch, which a data iterator streams "
                "in minibatches; set critic_full_batch=False to train the critic on the minibatches")
        minibatches = super()._create_iterator_if_necessary(training_data=training_data, **kwargs)
        if minibatches is None:  # the learners skip this update
            return None
        # RLlib's minibatch iterators (cyclic, or one minibatch) hold the whole batch as the private _batch
        # (no public accessor).
        return self._critic_steps_then(minibatches._batch.policy_batches, minibatches)

    def _critic_steps_then(self, batch: dict[str, SampleBatch], minibatches: Iterable) -> Iterator:
        """The critic's critic_num_epochs full-batch steps, then the actor's minibatches.

        A generator: the steps run when the update starts iterating (after
        before_gradient_based_update), on the batch before the minibatch iterator shuffles it.
        """
        for _ in range(self.config.critic_num_epochs):
            self._critic_full_batch_step(batch)
        yield from minibatches

    def _critic_full_batch_step(self, batch: dict[str, SampleBatch]) -> None:
        """One optimiser step of every module's critic on the gradient of its loss over the whole
        batch, all learners' rows (the authors' full-batch fit), guarded as every step is."""
        for optim in self._optimizer_parameters:  # Learner's private {optimiser: param refs} (no public map)
            optim.zero_grad(set_to_none=True)
        losses, grads = {}, {}
        for module_id, module_batch in batch.items():
            losses[module_id], module_grads = self._critic_gradients(module_id, module_batch)
            grads.update(module_grads)
        self.apply_gradients(self.postprocess_gradients(self._guard_gradients(losses, grads)))

    def _critic_gradients(
        self, module_id: str, batch: SampleBatch
    ) -> tuple[torch.Tensor, dict[Any, torch.Tensor]]:
        """(the critic's loss on the whole batch, {param ref: gradient}), the gradient averaged over
        the learners; with PCGrad, the projection of the per-task gradients of the whole batch (the
        authors' PCGrad critic: per-task full-batch losses, one projection) and the tasks' loss sum.

        Computed in chunks of a minibatch's rows, their gradients summed: a minibatch's memory.
        """
        config, module = self.config, self.module[module_id].unwrapped()
        refs = [ref for name, optim in self.get_optimizers_for_module(module_id) if name == "critic"
                for ref in self._optimizer_parameters[optim]]
        if not refs:  # a critic with nothing to train
            return torch.zeros((), device=self.device), {}
        params = [self._params[ref] for ref in refs]  # Learner's private {ref: param} (no public inverse of get_param_ref)
        mask = batch.get(Columns.LOSS_MASK)
        mask = torch.ones_like(batch[Columns.REWARDS], dtype=torch.bool) if mask is None else mask.bool()  # [N]
        # Each group's loss (a task's with PCGrad, else the batch's) is the mean over all learners'
        # rows of the group: the rows' sum over the learners' mean row count, as in compute_loss_for_module.
        groups = module.num_tasks if config.pcgrad else 1
        group = batch[Columns.OBS][TASK_ID].long() if config.pcgrad else torch.zeros_like(mask, dtype=torch.long)
        count = sum_over_learners(rows_per_task(group, mask.float(), groups))  # [G], all learners' rows
        weight = mask / (count.clamp_min(1) / num_learner_processes())[group]  # [N], 0 for masked rows
        sums: list[list[torch.Tensor | None]] = [[None] * len(params) for _ in range(groups)]  # [G][P]
        losses, vf, cos = [], [], []
        chunk = config.minibatch_size or len(mask)
        for start in range(0, len(mask), chunk):
            rows, w, g = batch[start:start + chunk], weight[start:start + chunk], group[start:start + chunk]
            with self.forward_precision():
                values = module.compute_values(rows)  # [B]
            vf_rows = (values - rows[Postprocessing.VALUE_TARGETS]) ** 2  # [B]
            row_loss = config.vf_loss_coeff * vf_rows
            vf.append(vf_rows.detach())
            if config.cosine_loss_coeff:
                with self.forward_precision():
                    cos_rows = _expert_cosine_rows(module.critic, rows)  # [B]
                row_loss = row_loss + config.cosine_loss_coeff * cos_rows
                cos.append(cos_rows.detach())
            for t in range(groups):
                losses.append((torch.where(g == t, w, 0.0) * row_loss).sum())
                grads = torch.autograd.grad(losses[-1], params, retain_graph=t < groups - 1, allow_unused=True)
                sums[t] = [_accumulate(s, d, p) for s, d, p in zip(sums[t], grads, params)]

        def mean(x: list[torch.Tensor]) -> torch.Tensor:
            return torch.where(mask, torch.cat(x), 0.0).sum() / mask.sum().clamp_min(1)

        self.metrics.log_value((module_id, "vf_loss"), mean(vf), window=1)
        if cos:
            self.metrics.log_value((module_id, "critic_cosine_loss"), mean(cos), window=1)
        loss = torch.stack(losses).detach().sum()
        if config.pcgrad:
            return loss, self._pcgrad_network(dict(zip(refs, zip(*sums))), count > 0)
        if num_learner_processes() == 1:  # parameters no row reaches (an absent task's head) keep no gradient
            return loss, {ref: s for ref, s in zip(refs, sums[0]) if s is not None}
        local = [torch.zeros_like(p) if s is None else s for p, s in zip(params, sums[0])]
        return loss, dict(zip(refs, average_over_learners(local)))

    @override(PPOTorchLearner)
    def compute_loss_for_module(self, *, module_id, config, batch: dict[str, Any], fwd_out) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        mask = batch.get(Columns.LOSS_MASK)
        mask = torch.ones_like(batch[Columns.REWARDS], dtype=torch.bool) if mask is None else mask.bool()

        rows = mask.sum()
        # The loss divides by the learners' mean row count: with the gradients averaged over the
        # learners, that is the gradient of the mean over all their rows (one learner: the mean).
        rows_per_learner = sum_over_learners(rows.clone()) / num_learner_processes()

        def mean(x: torch.Tensor) -> torch.Tensor:
            return torch.where(mask, x, 0.0).sum() / rows  # x[mask].mean() without a device sync

        def loss_mean(x: torch.Tensor) -> torch.Tensor:
            return torch.where(mask, x, 0.0).sum() / rows_per_learner

        # Actor: clipped surrogate + entropy bonus; per row, [B].
        dist = module.get_train_action_dist_cls().from_logits(fwd_out[Columns.ACTION_DIST_INPUTS])
        ratio = torch.exp(dist.logp(batch[Columns.ACTIONS]) - batch[Columns.ACTION_LOGP])
        adv = batch[Postprocessing.ADVANTAGES]
        surrogate = torch.min(adv * ratio, adv * ratio.clamp(1 - config.clip_param, 1 + config.clip_param))
        entropy_rows = dist.entropy()
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        nets = [module.actor]
        self._trained_optimizers[module_id] = ["actor"]

        # Critic (critic_full_batch false): MSE to the GAE value targets, only during its first
        # critic_num_epochs passes. With critic_full_batch it took its step before the minibatches.
        vf_rows = None
        if self._critic_rows_left.get(module_id, 0) > 0:
            self._critic_rows_left[module_id] -= len(adv)
            with self.forward_precision():
                values = module.compute_values(batch)  # [B]
            vf_rows = (values - batch[Postprocessing.VALUE_TARGETS]) ** 2
            nets.append(module.critic)
            self._trained_optimizers[module_id].append("critic")
            self.metrics.log_value((module_id, "vf_loss"), mean(vf_rows), window=1)

        # The cosine regulariser of every network that trains now (one more pass of its experts).
        cos_rows = None
        if config.cosine_loss_coeff:
            with self.forward_precision():
                cos_rows = sum(_expert_cosine_rows(net, batch) for net in nets)
            self.metrics.log_value((module_id, "cosine_loss"), mean(cos_rows), window=1)

        def reduced_loss(reduce: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
            """The loss with its per-row terms averaged by `reduce` (over the minibatch or one task)."""
            loss = -reduce(surrogate) - entropy_coeff * reduce(entropy_rows)
            if vf_rows is not None:
                loss = loss + config.vf_loss_coeff * reduce(vf_rows)
            if cos_rows is not None:
                loss = loss + config.cosine_loss_coeff * reduce(cos_rows)
            return loss

        self.metrics.log_dict(
            {
                "policy_loss": -mean(surrogate),
                "entropy": mean(entropy_rows),
                "mean_clip_fraction": mean(((ratio - 1).abs() > config.clip_param).float()),
            },
            key=module_id,
            window=1,
        )
        task = batch[Columns.OBS][TASK_ID].long()
        task_rows = rows_per_task(task, mask.float(), module.num_tasks).clamp_min(1)  # [T]
        task_entropy = rows_per_task(task, torch.where(mask, entropy_rows.detach(), 0.0), module.num_tasks) / task_rows
        self.metrics.log_dict(
            dict(zip(self._task_names, task_entropy)), key=(module_id, "entropy_per_task"), window=1
        )
        if not config.pcgrad:
            return reduced_loss(loss_mean)
        # PCGrad: the same loss restricted to each task's rows; compute_gradients combines them.
        # Every task of the set gets a loss (0, with zero gradient, where a minibatch has none of
        # its rows), so the split needs no host sync; _task_present says which tasks count.
        count = sum_over_learners(rows_per_task(task, mask.float(), module.num_tasks))  # [T], all learners' rows
        learners = num_learner_processes()

        def task_mean(t: int) -> Callable[[torch.Tensor], torch.Tensor]:
            rows = mask & (task == t)
            return lambda x: torch.where(rows, x, 0.0).sum() / (count[t].clamp_min(1) / learners)

        self._task_losses[module_id] = [reduced_loss(task_mean(t)) for t in range(module.num_tasks)]
        present = self._task_present[module_id] = count > 0
        return (torch.stack(self._task_losses[module_id]) * present).sum() / present.sum()

    @override(PPOTorchLearner)
    def compute_gradients(self, loss_per_module, **kwargs):
        if self._task_losses:
            grads = self._pcgrad_gradients()
        else:
            grads = self._average_over_learners(super().compute_gradients(loss_per_module, **kwargs))
        # Parameters without gradient this step (the critic outside its epochs) are left out.
        grads = {pid: g for pid, g in grads.items() if g is not None}
        return self._guard_gradients(loss_per_module, grads)

    def _average_over_learners(self, grads: dict) -> dict:
        """With several learners, the gradients of the networks this minibatch trains, averaged
        over the learners (zero where a parameter got none here, e.g. the head of a task that
        this learner's rows lack); with one learner, grads as they are."""
        if num_learner_processes() == 1:
            return grads
        refs = [
            ref
            for module_id, trained in self._trained_optimizers.items()
            for name, optim in self.get_optimizers_for_module(module_id)
            if name in trained
            for ref in self._optimizer_parameters[optim]
        ]
        local = [grads[ref] if grads.get(ref) is not None else torch.zeros_like(self._params[ref]) for ref in refs]
        return dict(zip(refs, average_over_learners(local)))

    def _pcgrad_gradients(self) -> dict:
        """Per optimiser (the actor, the critic): the mean of the PCGrad-projected task gradients."""
        for optim in self._optimizer_parameters:
            optim.zero_grad(set_to_none=True)
        grads = {}
        for module_id, task_losses in self._task_losses.items():
            optims = [optim for _, optim in self.get_optimizers_for_module(module_id)]
            refs = [ref for optim in optims for ref in self._optimizer_parameters[optim]]
            params = [self._params[ref] for ref in refs]
            # One backward pass per task over both networks; None where a task's loss does not reach a parameter.
            per_task = [
                torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True) for loss in task_losses
            ]
            by_ref = dict(zip(refs, zip(*per_task)))  # param ref -> its T task gradients
            present = self._task_present[module_id]
            for name, optim in self.get_optimizers_for_module(module_id):
                if name not in self._trained_optimizers[module_id]:
                    continue
                task_grads = {ref: by_ref[ref] for ref in self._optimizer_parameters[optim]}
                grads.update(self._pcgrad_network(task_grads, present))
        self._task_losses, self._task_present = {}, {}
        return grads

    def _pcgrad_network(self, task_grads: dict[Any, tuple], present: torch.Tensor) -> dict[Any, torch.Tensor]:
        """{param ref: its T task gradients} of one network -> {param ref: gradient}; {} if no task reaches it.

        With several learners every parameter counts as reached (the learners must agree on the
        flattened layout), and the task gradients are averaged over the learners before PCGrad.
        """
        if num_learner_processes() > 1:
            reached = task_grads
        else:
            reached = {ref: g for ref, g in task_grads.items() if any(t is not None for t in g)}
        if not reached:
            return {}
        params = [self._params[ref] for ref in reached]
        flat = torch.stack([  # [T, P], the network's parameters flattened
            torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for p, g in zip(params, of_task)])
            for of_task in zip(*reached.values())
        ])
        flat = average_over_learners([flat])[0]  # every learner's rows of each task
        update = pcgrad_mean(flat, self._pcgrad_generator, present)  # [P]
        chunks = torch.split(update, [p.numel() for p in params])
        return {ref: chunk.view_as(p) for ref, p, chunk in zip(reached, params, chunks)}
