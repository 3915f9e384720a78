# The MT3 comparison of issue #4, sized for a small machine: MOORE, MOE and MTPPO, multi-head,
# k = 2, seeds 0-2, the full schedule (100 iterations x 2000 vector steps x 3 tasks = 600k env
# steps, evaluated every iteration). The 30-seed version with single heads and PCGrad is
# minigrid_mt3_methods.yaml. `rllib report ray_results/mt3-comparison` makes the figures.
mt3-comparison:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2]
    model_config:
      method:
        grid_search: [moore, moe, single_expert]
      num_experts: 2
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 1   # three trials share the 2 cores
