# MOE with multi-task PPO on MiniGrid MT5: the paper's full schedule, 100 iterations x
# 2000 vector steps x 5 tasks = 1000k env steps, evaluated every iteration (16 episodes
# per task, stochastic policy, undiscounted return). Every setting not written here is the
# paper's, as MTPPOConfig's default (docs/algorithms.md).
minigrid-mt5-moe:
  run: MTPPO
  env: minigrid/MT5
  stop:
    training_iteration: 100
  config:
    seed: 0
    model_config:
      method: moe
      num_experts: 3
      heads: multi
    # Evaluation on its own env runner, in parallel to training (it evaluates the weights
    # each iteration starts with); --local-mode runs it in the driver, after training.
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2   # torch threads of the learner (Tune starts trials with 1)
