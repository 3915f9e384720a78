# Ablation: the number of experts on MiniGrid MT7, k = 1 .. 10, MOORE and MOE, single-head (one
# output head for the 7 tasks, as the paper's figure of this ablation), 30 seeds.
# Cut it down with --num-seeds 3 and --max-concurrent-trials N (and a k grid through --config, e.g.
# '{"model_config": {"num_experts": {"grid_search": [2, 4, 6, 8, 10]}}}'); `rllib report
# ray_results/<experiment>` makes the figures and the table.
mt7-num-experts:
  run: MTPPO
  env: minigrid/MT7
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
        grid_search: [moore, moe]
      num_experts:
        grid_search: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
      heads: single
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
