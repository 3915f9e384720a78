# The paper's MiniGrid MT3 comparison: MOORE, MOE, MTPPO with multi- and single-head outputs, and
# MOE+PCGrad, 30 seeds each, the full schedule (100 iterations x 2000 vector steps), k = 2.
# Cut it down with --num-seeds 3 and --max-concurrent-trials N; `rllib report
# ray_results/<experiment>` makes the figures and the table.
mt3-methods:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22,
        23, 24, 25, 26, 27, 28, 29]
    model_config:
      method:
        grid_search: [moore, moe, single_expert]
      num_experts: 2
      heads:
        grid_search: [multi, single]
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt3-moe-pcgrad:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22,
        23, 24, 25, 26, 27, 28, 29]
    model_config:
      method: moe
      num_experts: 2
      heads:
        grid_search: [multi, single]
    pcgrad: true
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
