# Issue 20's MiniGrid learning check of the methods MOORE is compared with: CARE, FiLM,
# Soft-Modules and PaCo on MT3, multi-head, seeds 0-2, the full schedule (100 iterations x 2000
# vector steps x 3 tasks = 600k env steps, evaluated every iteration), each on the CNN features as
# docs/methods.md describes; k = 2 where a method has a number of experts/encoders (CARE), the
# other sizes their defaults. One trial at a time (learner on both cores); --resume after an
# interruption. MOORE, MOE and MTPPO on the same settings: minigrid_mt3_comparison.yaml (or the
# committed docs/results/mt3/ runs); report them together with
# `rllib report <storage with both experiments>`.
mt3-new-methods:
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
        grid_search: [care, film, soft_modules, paco]
      num_experts: 2
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2   # one trial at a time: the learner takes both cores
