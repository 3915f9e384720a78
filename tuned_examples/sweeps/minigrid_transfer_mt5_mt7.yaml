# The paper's transfer setting MT5 -> MT7, multi-head, k = 3, 30 seeds; the experiments run in
# this order:
# 1. mt5-comparison: MOORE, MOE and MTPPO (one expert) on the base tasks (MT5), checkpointed at
#    the end: minigrid_mt5_comparison.yaml's experiment (a test keeps the two the same), so one run
#    of this file gives the MT5 comparison and the base runs of the transfer (MTPPO has no experts
#    to transfer; its trials are there for the comparison);
# 2. mt7-transfer: Transfer-MOORE / Transfer-MOE on the novel tasks (minigrid/MT7-novel): each
#    trial loads the experts (actor and critic) of the base trial with the same seed and method,
#    frozen, with a fresh task encoder and new heads;
# 3. mt7-scratch: MOORE / MOE on the novel tasks from scratch.
# Cut it down with --num-seeds N and --max-concurrent-trials N. Issue 21's run is seeds 0-4, one
# trial at a time (fp32, MTPPO's default), the base checkpoints outside the repository:
#   rllib train file tuned_examples/sweeps/minigrid_transfer_mt5_mt7.yaml --num-seeds 5 \
#     --max-concurrent-trials 1 --storage-path STORAGE   (then the same with --resume)
# `rllib report STORAGE/mt5-comparison` is the MT5 comparison; `rllib report STORAGE` reads all
# three experiments: the novel tasks' methods are moore/multi+transfer(mt5-comparison) and
# moe/multi+transfer(mt5-comparison) (Transfer-MOORE, Transfer-MOE) against moore/multi and
# moe/multi from scratch.
mt5-comparison:
  run: MTPPO
  env: minigrid/MT5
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
      num_experts: 3
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt7-transfer:
  run: MTPPO
  env: minigrid/MT7-novel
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
      num_experts: 3
      heads: multi
      transfer_from:
        experiment: mt5-comparison
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt7-scratch:
  run: MTPPO
  env: minigrid/MT7-novel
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
      num_experts: 3
      heads: multi
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
