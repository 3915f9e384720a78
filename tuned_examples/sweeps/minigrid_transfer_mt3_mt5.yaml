# The paper's transfer setting MT3 -> MT5, multi-head, k = 2, 30 seeds; the experiments run in
# this order:
# 1. mt3-comparison: MOORE, MOE and MTPPO (one expert) on the base tasks (MT3), checkpointed at
#    the end: minigrid_mt3_comparison.yaml's experiment (a test keeps the two the same), so one run
#    of this file gives the MT3 comparison and the base runs of the transfer (MTPPO has no experts
#    to transfer; its trials are there for the comparison);
# 2. mt5-transfer: Transfer-MOORE / Transfer-MOE on the novel tasks (minigrid/MT5-novel): each
#    trial loads the experts (actor and critic) of the base trial with the same seed and method,
#    frozen, with a fresh task encoder and new heads;
# 3. mt5-scratch: MOORE / MOE on the novel tasks from scratch.
# Cut it down with --num-seeds N and --max-concurrent-trials N. Issue 21's run is seeds 0-4, one
# trial at a time (fp32, MTPPO's default), the base checkpoints outside the repository:
#   rllib train file tuned_examples/sweeps/minigrid_transfer_mt3_mt5.yaml --num-seeds 5 \
#     --max-concurrent-trials 1 --storage-path STORAGE   (then the same with --resume)
# `rllib report STORAGE/mt3-comparison` is the MT3 comparison; `rllib report STORAGE` reads all
# three experiments: the novel tasks' methods are moore/multi+transfer(mt3-comparison) and
# moe/multi+transfer(mt3-comparison) (Transfer-MOORE, Transfer-MOE) against moore/multi and
# moe/multi from scratch.
mt3-comparison:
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
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt5-transfer:
  run: MTPPO
  env: minigrid/MT5-novel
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
      num_experts: 2
      heads: multi
      transfer_from:
        experiment: mt3-comparison
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt5-scratch:
  run: MTPPO
  env: minigrid/MT5-novel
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
      num_experts: 2
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
