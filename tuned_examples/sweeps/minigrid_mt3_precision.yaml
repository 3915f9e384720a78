# bf16 against fp32 learning (issue 18): MT3 MOORE (multi-head, k = 2), seeds 0-4, both
# learner_precision settings, the full schedule (100 iterations x 2000 vector steps x 3 tasks =
# 600k env steps, evaluated every iteration). Compare the last-10 mean and its 95% CI per precision:
# `rllib report ray_results/mt3-precision`. On this 2-core machine bf16 makes an MT3 iteration
# slower, not faster (docs/speed.md); the sweep is about what bf16 does to learning (a GPU run).
mt3-precision:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4]
    learner_precision:
      grid_search: [fp32, bf16]
    model_config:
      method: moore
      num_experts: 2
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 1   # several trials share the machine's cores
