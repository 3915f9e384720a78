"""Multi-task PPO (MTPPO) as the paper ran it on MiniGrid.

What differs from RLlib's PPO, and why (the authors' settings: docs/authors_settings.md, MiniGrid: MTPPO settings):
- advantages are normalised per task, not over the whole batch;
- actor and critic are separate networks with their own Adam; the actor is trained for
  `num_epochs` (8) epochs over minibatches, the critic for `critic_num_epochs` (1); with
  `critic_full_batch` (default, the authors': MushroomRL's batch_size=0) each critic epoch is one
  Adam step on the gradient of the whole batch, taken at the start of the update, before the
  actor's minibatches (`critic_full_batch: false`: a critic step with every minibatch of the
  critic's epochs);
- plain MSE critic loss (no value clipping), no KL penalty;
- every iteration samples `steps_per_task` vector steps, one env step per task each, and
  minibatches hold `minibatch_size_per_task` x n_tasks samples;
- evaluation: `eval_episodes_per_task` episodes per task, stochastic policy,
  undiscounted return (rllib_moore/algorithms/evaluation.py);
- the training step is RLlib PPO's (sample, update, sync weights) written out, so that each timer
  is also summed over the iteration (`timers/<timer>_iteration_s`).

Baselines, off by default: `pcgrad` (PCGrad on the per-task losses, rllib_moore/algorithms/pcgrad.py;
the full-batch critic projects the per-task gradients of the whole batch) and `cosine_loss_coeff`
(the paper's appendix cosine-similarity regulariser, for MOE).
"""

from rllib_moore.algorithms.mtppo.algorithm import MTPPO, MTPPOConfig
from rllib_moore.algorithms.mtppo.connector import TaskNormalizedGAE, standardize_per_task
from rllib_moore.algorithms.mtppo.learner import MTPPOTorchLearner

__all__ = ["MTPPO", "MTPPOConfig", "MTPPOTorchLearner", "TaskNormalizedGAE", "standardize_per_task"]
