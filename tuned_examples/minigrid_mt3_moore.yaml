# MOORE with multi-task PPO on MiniGrid MT3, the paper's settings (README "Settings").
# 100 iterations x 2000 vector steps x 3 tasks = 600k env steps; evaluation every iteration:
# 16 episodes per task, stochastic policy, undiscounted return.
minigrid-mt3-moore:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  config:
    seed: 0
    model_config:
      method: moore
      num_experts: 2
      heads: multi
    lr: 0.001
    critic_lr: 0.001
    gamma: 0.99
    lambda_: 0.95
    clip_param: 0.2
    entropy_coeff: 0.01
    num_epochs: 8
    critic_num_epochs: 1
    steps_per_task: 2000
    minibatch_size_per_task: 256
    eval_episodes_per_task: 16
    evaluation_interval: 1
    # Evaluation runs on its own env runner, in parallel to training (it evaluates the
    # weights each iteration starts with); --local-mode moves it into the driver.
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
