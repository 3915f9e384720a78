# The MT3 comparison, sized for the 2-core machine: MOORE, MOE and MTPPO (one expert), multi-head,
# k = 2, seeds 0-4, the full schedule (100 iterations x 2000 vector steps x 3 tasks = 600k env
# steps, evaluated every iteration), fp32 learner (MTPPO's default), one trial at a time
# (--max-concurrent-trials 1; --resume after an interruption). The 30-seed version with single
# heads and PCGrad is minigrid_mt3_methods.yaml. `rllib report ray_results/mt3-comparison` makes the
# figures and rliable's tables. The same experiment is the first of minigrid_transfer_mt3_mt5.yaml:
# run that file (--num-seeds 5) to have the comparison and the MT3 -> MT5 transfer's base runs from
# one set of trials.
mt3-comparison:
  run: MTPPO
  env: minigrid/MT3
  stop:
    training_iteration: 100
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4]
    model_config:
      method:
        grid_search: [moore, moe, single_expert]
      num_experts: 2
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2   # one trial at a time: the learner takes both cores
