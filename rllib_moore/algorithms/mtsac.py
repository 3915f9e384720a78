"""Multi-task SAC (MTSAC): the SAC that the paper's authors trained MOORE with on MetaWorld.

What differs from RLlib's SAC, and why (the authors' settings: docs/authors_settings.md, Meta-World: MTSAC settings):
- a temperature per task: log_alpha is a vector of n_tasks (in the module), each sample's
  entropy terms use its own task's alpha, and each entry learns only from its task's samples;
- task-balanced replay (replay.py): one buffer per task, every update draws
  `batch_size_per_task` (128) transitions from each task;
- the critics (and their targets) learn once every task's buffer holds `learning_starts_per_task`
  (1500) transitions, the actor and the temperatures only from `actor_warmup_per_task` (3000):
  before, their Adam steps are skipped (weights, moments and step count stay as they are);
- one gradient update per vector step of all tasks (MT10: 1280 samples per 10 env steps);
- with method: paco, PaCo's loss maskout and w-reset (algorithms/paco_maskout.py);
- the actor, critic and alpha losses are summed and back-propagated once: the actor sees the
  critics through detached weights, the critic targets are computed without gradients,
  so each loss only reaches its own parameters.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from ray.rllib.algorithms.sac import SAC, SACConfig
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    ENV_RUNNER_SAMPLING_TIMER,
    LEARNER_RESULTS,
    LEARNER_UPDATE_TIMER,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    REPLAY_BUFFER_ADD_DATA_TIMER,
    REPLAY_BUFFER_SAMPLE_TIMER,
    SYNCH_WORKER_WEIGHTS_TIMER,
)

from rllib_moore.algorithms.common import (
    MultiTaskConfigMixin,
    balance_envs,
    set_multitask_defaults,
    timed,
)
from rllib_moore.algorithms.evaluation import EvaluatedWeightsSteps
from rllib_moore.algorithms.guards import NonFiniteUpdateGuard
from rllib_moore.algorithms.paco_maskout import KeepAllRows, TaskLossMaskout
from rllib_moore.algorithms.precision import MixedPrecisionLearner
from rllib_moore.algorithms.run_state import LearnerProcessRNG, ResumableRun
from rllib_moore.algorithms.replay import TaskBalancedReplay
from rllib_moore.envs.multitask import TASK_ID, task_set_of, with_trial_seed
from rllib_moore.modules import sac_module as out
from rllib_moore.modules.methods import method, network_config
from rllib_moore.modules.sac_module import INITIAL_ALPHA, MooreSACTorchRLModule

REPLAY_STATE_FILE = "task_balanced_replay.pt"
TRANSITIONS_PER_TASK = "replay_transitions_per_task"  # result key: transitions each task's buffer received
# timesteps key of a learner update: the transitions per task at its first minibatch (every
# minibatch of one update call is on the same side of actor_warmup_per_task).
FIRST_UPDATE_TRANSITIONS = "transitions_per_task_at_first_update"
WARMING_UP_OPTIMIZERS = ("actor", "alpha")  # skipped while the transitions per task <= actor_warmup_per_task


class MTSACConfig(MultiTaskConfigMixin, SACConfig):
    """SACConfig with the paper's MetaWorld settings as defaults."""

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or MTSAC)
        # Paper / authors' settings (docs/authors_settings.md, Meta-World: MTSAC settings).
        self.actor_lr = 3e-4
        self.critic_lr = 3e-4
        self.alpha_lr = 1e-4
        self.gamma = 0.99
        self.tau = 0.005
        self.initial_alpha = 1.0
        self.target_entropy = "auto"  # -|A|
        # Multi-task settings.
        self.batch_size_per_task = 128  # transitions per task in every update's batch (task-balanced replay)
        self.replay_capacity_per_task = 1_000_000  # transitions each task's replay buffer holds
        self.learning_starts_per_task = 1500  # the critics learn once every task's buffer holds this many
        self.actor_warmup_per_task = 3000  # the actor and alphas learn from here (= learning_starts: together)
        self.steps_per_iteration = 10_000  # vector steps (each steps every task once) per iteration
        self.eval_episodes_per_task = 10  # evaluation episodes per task after every iteration
        self.eval_protocol = "paper"  # "paper": eval_episodes_per_task per task; "metaworld": metaworld.evaluation, 50 episodes per task
        self.store_replay_in_checkpoints = True  # checkpoints hold the replay buffers (an exact resume; large files)
        # PaCo's loss maskout and w-reset (method: paco only; algorithms/paco_maskout.py): the
        # authors' MT10 configuration.
        self.paco_task_loss_threshold = 3e3  # PaCo: a task whose critic loss exceeds this leaves the update and has its w_c reset
        self.paco_reset_method = "interpolate"  # PaCo: a diverged task's new w_c: interpolate (of the others), copy (one other) or none
        set_multitask_defaults(self)
        # Each task's 10 episodes on 2 envs, 5 rounds: MT50's evaluation holds 100 Meta-World
        # envs (about 2 GB) instead of 500 (about 10 GB).
        self.eval_envs_per_task = 2
        self.rollout_fragment_length = 10  # vector steps per sample call, then as many updates
        self.rl_module_spec = RLModuleSpec(module_class=MooreSACTorchRLModule)

    @override(SACConfig)
    def get_default_learner_class(self):
        return MTSACTorchLearner

    @property
    @override(SACConfig)  # RLlib's private hook for an algorithm's model_config defaults (no public one)
    def _model_config_auto_includes(self) -> dict:
        """RLlib's auto-included settings, and initial_alpha: the module sets log_alpha from it."""
        return super()._model_config_auto_includes | {INITIAL_ALPHA: self.initial_alpha}

    def multitask(
        self,
        *,
        steps_per_iteration: int | None = None,
        batch_size_per_task: int | None = None,
        replay_capacity_per_task: int | None = None,
        learning_starts_per_task: int | None = None,
        actor_warmup_per_task: int | None = None,
        eval_episodes_per_task: int | None = None,
        eval_envs_per_task: int | None = None,
        eval_protocol: str | None = None,
        store_replay_in_checkpoints: bool | None = None,
        learner_precision: str | None = None,
        paco_task_loss_threshold: float | None = None,
        paco_reset_method: str | None = None,
    ) -> "MTSACConfig":
        """Sets the multi-task settings (None keeps the current value)."""
        return self.set_given(dict(locals()))

    @override(SACConfig)
    def validate(self) -> None:
        self.check_and_register()
        env_config = with_trial_seed(self.env, dict(self.env_config or {}), self.seed)  # the creator's seed
        if env_config != (self.env_config or {}):
            self.env_config = env_config
        if self.env is not None and not self.in_evaluation:
            n = balance_envs(self)
            self.min_sample_timesteps_per_iteration = self.steps_per_iteration * n
            learners = max(1, self.num_learners)
            if self.batch_size_per_task % learners:
                raise ValueError(
                    f"batch_size_per_task={self.batch_size_per_task} cannot be split among "
                    f"num_learners={self.num_learners}; use a multiple of {learners}")
            self.train_batch_size_per_learner = self.batch_size_per_task * n // learners
        if self.eval_protocol not in ("paper", "metaworld"):
            raise ValueError(f"eval_protocol={self.eval_protocol!r} is unknown; use 'paper' or 'metaworld'")
        super().validate()


class MTSACTorchLearner(LearnerProcessRNG, MixedPrecisionLearner, NonFiniteUpdateGuard, TorchLearner):
    """The SAC losses with a per-task temperature; targets follow with tau after every step."""

    @override(TorchLearner)
    def build(self) -> None:
        if self.config.learner_num_threads:
            torch.set_num_threads(self.config.learner_num_threads)
        super().build()
        module = self.module[DEFAULT_MODULE_ID].unwrapped()
        self.maskout = KeepAllRows()  # PaCo's maskout and w-reset, for method: paco
        if method(network_config(module.model_config).method).task_loss_maskout:
            cfg = self.config
            self.maskout = TaskLossMaskout(module.num_tasks, cfg.paco_task_loss_threshold, cfg.paco_reset_method, cfg.seed or 0)

    @override(TorchLearner)
    def before_gradient_based_update(self, *, timesteps: dict) -> None:
        """Whether this update call trains the actor and the alphas (an update without the
        count, e.g. a learner used on its own, trains them)."""
        super().before_gradient_based_update(timesteps=timesteps)
        first = timesteps.get(FIRST_UPDATE_TRANSITIONS)
        self._actor_warming_up = first is not None and first <= self.config.actor_warmup_per_task

    @override(TorchLearner)
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        module = self.module[module_id]
        groups = (
            ("actor", list(module.actor.parameters()), config.actor_lr),
            ("critic", [*module.critic.parameters(), *module.critic_twin.parameters()], config.critic_lr),
            ("alpha", [module.log_alpha], config.alpha_lr),
        )
        for name, params, lr in groups:
            params = [p for p in params if p.requires_grad]
            if params:
                self.register_optimizer(
                    module_id=module_id, optimizer_name=name, optimizer=torch.optim.Adam(params, fused=True),
                    params=params, lr_or_lr_schedule=lr,
                )

    def target_entropy(self, module) -> float:
        """-|A| for "auto" (the paper: -4 on MetaWorld)."""
        value = self.config.target_entropy
        return -float(module.action_space.shape[0]) if value in (None, "auto") else float(value)

    @override(TorchLearner)
    def compute_loss_for_module(self, *, module_id, config, batch: dict[str, Any], fwd_out) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        task = batch[TASK_ID].long()
        log_alpha = module.log_alpha[task]  # [B]: each sample's own task's temperature
        alpha = log_alpha.detach().exp()

        # Critics: soft Bellman targets; a terminal step does not bootstrap (truncation does).
        soft_next_value = fwd_out[out.TARGET_Q_NEXT] - alpha * fwd_out[out.NEXT_LOGP]
        target = batch[Columns.REWARDS] + config.gamma * (1.0 - batch[Columns.TERMINATEDS]) * soft_next_value
        td1, td2 = (fwd_out[out.Q1] - target) ** 2, (fwd_out[out.Q2] - target) ** 2  # [B] each
        # PaCo: the rows of a task whose critic loss diverged count as 0 in all three losses (else 1).
        kept = self.maskout.rows_kept(0.5 * (td1 + td2), task)  # [B]
        critic_loss = 0.5 * (td1 * kept).mean() + 0.5 * (td2 * kept).mean()

        # Actor: maximise min Q - alpha log pi (critics frozen inside the module's forward).
        logp = fwd_out[out.NEW_ACTION_LOGP]
        actor_loss = ((alpha * logp - fwd_out[out.Q_NEW_ACTION]) * kept).mean()

        # Temperatures: each task's alpha moves its policy entropy towards the target.
        alpha_loss = -(log_alpha * (logp.detach() + self.target_entropy(module)) * kept).mean()

        self.metrics.log_dict(
            {
                "critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
                "alpha_mean": alpha.mean(), "q_mean": fwd_out[out.Q1].mean(), "entropy": -logp.mean(),
                **self.maskout.metrics(),
            },
            key=module_id, window=1,
        )
        return critic_loss + actor_loss + alpha_loss

    @override(TorchLearner)
    def compute_gradients(self, loss_per_module, **kwargs):
        grads = super().compute_gradients(loss_per_module, **kwargs)
        grads = {pid: g for pid, g in grads.items() if g is not None}
        grads = self._guard_gradients(loss_per_module, grads)
        if getattr(self, "_actor_warming_up", False):
            # The actor's and alphas' gradients exist (every learner's all-reduce needs the same
            # parameters), but their fused Adam skips the step as it skips a non-finite one.
            for module_id in self.module.keys():
                for name, optim in self.get_optimizers_for_module(module_id):
                    if name in WARMING_UP_OPTIMIZERS:
                        optim.found_inf = torch.ones_like(optim.found_inf)
        return grads

    @override(TorchLearner)
    def apply_gradients(self, gradients_dict) -> None:
        super().apply_gradients(gradients_dict)
        tau = self.config.tau
        with torch.no_grad():
            for module_id in self.module.keys():
                for main, target in self.module[module_id].unwrapped().get_target_network_pairs():
                    torch._foreach_lerp_(list(target.parameters()), list(main.parameters()), tau)
                self.maskout.reset_(self.module[module_id].unwrapped())  # PaCo: the diverged tasks' w_c


def update_segments(first: int, last: int, actor_warmup: int) -> list[tuple[int, int]]:
    """The updates at first..last transitions per task as (first, count) runs that lie wholly at
    or below actor_warmup (critics only) or wholly above it (all three losses)."""
    if last < first:
        return []
    split = min(max(actor_warmup + 1, first), last + 1)  # the first update that trains the actor
    return [(start, end - start) for start, end in ((first, split), (split, last + 1)) if end > start]


class MTSAC(ResumableRun, EvaluatedWeightsSteps, SAC):
    """SAC with a task-balanced replay in the driver and one update per vector step."""

    @classmethod
    @override(SAC)
    def get_default_config(cls) -> MTSACConfig:
        return MTSACConfig()

    @override(SAC)
    def setup(self, config) -> None:
        super().setup(config)
        cfg = self.config
        task_set = task_set_of(cfg)
        env = task_set.make(0)
        self.replay = TaskBalancedReplay(
            task_set.num_tasks, cfg.replay_capacity_per_task, env.observation_space["obs"].shape[0],
            env.action_space.shape[0], seed=cfg.seed or 0,
        )
        self._steps_per_task = 0  # transitions each task's buffer has received (= vector steps)

    @override(SAC)
    def training_step(self) -> None:
        cfg = self.config
        with timed(self.metrics, ENV_RUNNER_SAMPLING_TIMER):
            episodes, env_runner_results = synchronous_parallel_sample(
                worker_set=self.env_runner_group, concat=True, sample_timeout_s=cfg.sample_timeout_s,
                _uses_new_env_runners=True, _return_metrics=True,
            )
        self.metrics.aggregate(env_runner_results, key=ENV_RUNNER_RESULTS)
        with timed(self.metrics, REPLAY_BUFFER_ADD_DATA_TIMER):
            added = self.replay.add_episodes(episodes)
        # One update per vector step taken after every task's buffer held learning_starts_per_task.
        before, self._steps_per_task = self._steps_per_task, self._steps_per_task + added // self.replay.num_tasks
        self.metrics.log_value(TRANSITIONS_PER_TASK, self._steps_per_task, window=1)
        first = max(before, cfg.learning_starts_per_task) + 1  # transitions per task at the first update
        for start, n_updates in update_segments(first, self._steps_per_task, cfg.actor_warmup_per_task):
            self._update(start, n_updates)
        if self._steps_per_task < first:
            return
        with timed(self.metrics, SYNCH_WORKER_WEIGHTS_TIMER):
            self.env_runner_group.sync_weights(
                from_worker_or_learner_group=self.learner_group, policies=[DEFAULT_MODULE_ID],
                inference_only=True,
            )

    def _update(self, first: int, n_updates: int) -> None:
        """n_updates learner updates, the first at `first` transitions per task."""
        cfg = self.config
        # Each learner draws its share of every task's samples; their gradients are averaged
        # (equal shares), which is the gradient of the whole task-balanced batch.
        learners = max(1, cfg.num_learners)
        per_task = cfg.batch_size_per_task // learners
        with timed(self.metrics, REPLAY_BUFFER_SAMPLE_TIMER):
            batches = [
                MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(b)}, env_steps=len(b[TASK_ID]))
                for b in (self.replay.sample(per_task, num_batches=n_updates) for _ in range(learners))
            ]
        with timed(self.metrics, LEARNER_UPDATE_TIMER):
            learner_results = self.learner_group.update(
                **({"batch": batches[0]} if learners == 1 else {"batches": batches}),
                minibatch_size=per_task * self.replay.num_tasks, num_epochs=1, shuffle_batch_per_epoch=False,
                timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: self.metrics.peek(
                    (ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0),
                    FIRST_UPDATE_TRANSITIONS: first},
            )
        self.metrics.aggregate(learner_results, key=LEARNER_RESULTS)

    # -- checkpoints: the replay buffers travel with the algorithm's state --------------------

    @override(SAC)
    def save_to_path(self, path=None, *args, **kwargs) -> str:
        path = super().save_to_path(path, *args, **kwargs)
        if self.config.store_replay_in_checkpoints:
            state = {"replay": self.replay.get_state(), "steps_per_task": self._steps_per_task}
            save_atomically(state, os.path.join(path, REPLAY_STATE_FILE))
        return path

    @override(SAC)
    def restore_from_path(self, path, *args, **kwargs) -> None:
        super().restore_from_path(path, *args, **kwargs)
        if args or kwargs.get("component"):
            return
        file = os.path.join(str(path), REPLAY_STATE_FILE)
        if not os.path.exists(file):
            if self.config.store_replay_in_checkpoints:
                raise FileNotFoundError(
                    f"checkpoint '{path}' has no {REPLAY_STATE_FILE}, which its run writes "
                    "(store_replay_in_checkpoints); restore a complete checkpoint, e.g. the trial's previous one")
            return
        state = load_replay_file(file)
        self.replay.set_state(state["replay"])
        self._steps_per_task = int(state["steps_per_task"])


def save_atomically(state: dict, file: str) -> None:
    """torch.save to a temporary file beside `file`, flushed to disk, then renamed over it: a
    reader finds the old file or the whole new one, never a part."""
    tmp = f"{file}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, file)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load_replay_file(file: str) -> dict:
    """A replay file of save_to_path, loaded with weights_only=True (tensors and plain containers;
    an older file's numpy arrays through torch's allow-list of numpy's array types)."""
    import pickle

    import numpy as np

    # Arrays and every dtype class (the generator's state is uint8, the columns float32, ...).
    numpy_types = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,
                   *(getattr(np.dtypes, name) for name in np.dtypes.__all__)]
    try:
        try:
            return torch.load(file, weights_only=True)
        except pickle.UnpicklingError:  # an older file's numpy arrays
            with torch.serialization.safe_globals(numpy_types):
                return torch.load(file, weights_only=True)
    except (pickle.UnpicklingError, EOFError, RuntimeError, OSError) as error:
        raise ValueError(
            f"{file} is not a complete replay file that this version reads ({error}): if it was cut short, "
            "restore the trial's previous checkpoint; if another rllib-moore version wrote it, resume with that one"
        ) from error
