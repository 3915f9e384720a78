"""MTPPOConfig (the paper's MiniGrid settings as defaults) and MTPPO (RLlib PPO's training step, written out with exact timers)."""

from __future__ import annotations

import math

from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core import ALL_MODULES
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS, ENV_RUNNER_SAMPLING_TIMER, LEARNER_RESULTS, LEARNER_UPDATE_TIMER,
    NUM_ENV_STEPS_SAMPLED_LIFETIME, NUM_MODULE_STEPS_TRAINED_LIFETIME, SYNCH_WORKER_WEIGHTS_TIMER,
)

from rllib_moore.algorithms.common import (
    MultiTaskConfigMixin, balance_envs, set_multitask_defaults, timed,
)
from rllib_moore.algorithms.evaluation import EvaluatedWeightsSteps
from rllib_moore.algorithms.mtppo.learner import MTPPOTorchLearner
from rllib_moore.algorithms.run_state import ResumableRun
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule


class MTPPOConfig(MultiTaskConfigMixin, PPOConfig):
    """PPOConfig with the paper's MiniGrid settings as defaults."""

    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or MTPPO)
        # Paper / authors' settings (docs/authors_settings.md, MiniGrid: MTPPO settings).
        self.lr = 1e-3
        self.gamma = 0.99
        self.lambda_ = 0.95
        self.clip_param = 0.2
        self.entropy_coeff = 0.01
        self.num_epochs = 8
        self.use_kl_loss = False
        self.kl_coeff = 0.0
        self.vf_clip_param = math.inf
        self.vf_loss_coeff = 1.0
        self.grad_clip = None
        # Multi-task settings.
        self.steps_per_task = 2000  # vector steps per iteration; each steps every task once
        self.minibatch_size_per_task = 256  # policy minibatch rows per task (drawn at random from the whole batch)
        self.critic_lr = 1e-3  # the critic's Adam learning rate (lr: the actor's)
        self.critic_num_epochs = 1  # critic epochs per iteration
        self.critic_full_batch = True  # each critic epoch: one step on the whole batch's gradient
        self.eval_episodes_per_task = 16  # evaluation episodes per task after every iteration (stochastic policy)
        self.pcgrad = False  # PCGrad: per-task gradients, conflicting ones projected (Yu et al. 2020)
        self.cosine_loss_coeff = 0.0  # weight of the mean |cosine| between expert outputs (0: off)
        set_multitask_defaults(self)
        self.rl_module_spec = RLModuleSpec(module_class=MoorePPOTorchRLModule)
        self.shuffle_batch_per_epoch = True

    @override(PPOConfig)
    def get_default_learner_class(self):
        return MTPPOTorchLearner

    def multitask(
        self,
        *,
        steps_per_task: int | None = None,
        minibatch_size_per_task: int | None = None,
        critic_lr: float | None = None,
        critic_num_epochs: int | None = None,
        critic_full_batch: bool | None = None,
        eval_episodes_per_task: int | None = None,
        pcgrad: bool | None = None,
        cosine_loss_coeff: float | None = None,
        learner_precision: str | None = None,
    ) -> "MTPPOConfig":
        """Sets the multi-task settings (None keeps the current value)."""
        return self.set_given(dict(locals()))

    @override(PPOConfig)
    def validate(self) -> None:
        self.check_and_register()
        # Derive the batch sizes from the task count: equal samples per task.
        if self.env is not None and not self.in_evaluation:
            n = balance_envs(self)
            runners, learners = max(1, self.num_env_runners), max(1, self.num_learners)
            for name, rows in (("train batch", self.steps_per_task * n), ("minibatch", self.minibatch_size_per_task * n)):
                if rows % learners:
                    raise ValueError(
                        f"the {name} of {rows} rows cannot be split into equal shares for num_learners="
                        f"{self.num_learners}; use a num_learners that divides {rows}")
            # An iteration trains on a full batch, also while an env runner restarts.
            self.min_sample_timesteps_per_iteration = self.steps_per_task * n
            self.train_batch_size_per_learner = self.steps_per_task * n // learners
            self.minibatch_size = self.minibatch_size_per_task * n // learners
            self.rollout_fragment_length = self.steps_per_task * n // (
                runners * self.num_envs_per_env_runner
            ) or 1
        super().validate()




class MTPPO(ResumableRun, EvaluatedWeightsSteps, PPO):
    """PPO with MTPPOConfig's defaults and learner."""

    @classmethod
    @override(PPO)
    def get_default_config(cls) -> MTPPOConfig:
        return MTPPOConfig()

    @override(PPO)
    def training_step(self) -> None:
        """RLlib PPO's step (sample a full batch, update, sync weights), its timers also summed
        over the iteration (`timers/<timer>_iteration_s`, as MTSAC's)."""
        cfg = self.config
        with timed(self.metrics, ENV_RUNNER_SAMPLING_TIMER):
            episodes, env_runner_results = synchronous_parallel_sample(
                worker_set=self.env_runner_group, max_env_steps=cfg.total_train_batch_size,
                sample_timeout_s=cfg.sample_timeout_s, _uses_new_env_runners=True, _return_metrics=True,
            )
            if not episodes:  # every env runner failed: no update this iteration
                return
            self.metrics.aggregate(env_runner_results, key=ENV_RUNNER_RESULTS)
        with timed(self.metrics, LEARNER_UPDATE_TIMER):
            learner_results = self.learner_group.update(
                episodes=episodes,
                timesteps={
                    NUM_ENV_STEPS_SAMPLED_LIFETIME: self.metrics.peek(
                        (ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME)),
                    NUM_MODULE_STEPS_TRAINED_LIFETIME: self.metrics.peek(
                        (LEARNER_RESULTS, ALL_MODULES, NUM_MODULE_STEPS_TRAINED_LIFETIME), default=0),
                },
                num_epochs=cfg.num_epochs, minibatch_size=cfg.minibatch_size,
                shuffle_batch_per_epoch=cfg.shuffle_batch_per_epoch,
            )
            self.metrics.aggregate(learner_results, key=LEARNER_RESULTS)
        with timed(self.metrics, SYNCH_WORKER_WEIGHTS_TIMER):
            self.env_runner_group.sync_weights(
                from_worker_or_learner_group=self.learner_group,
                policies=set(learner_results[0]) - {ALL_MODULES}, inference_only=True,
            )
