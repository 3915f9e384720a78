# The single-task PPO reference (the paper's dashed lines): one run per MiniGrid task of MT7 (a
# superset of MT3 and MT5), one expert, 200k env steps each (100 iterations x 2000 steps), 30
# seeds.
# Cut it down with --num-seeds 3 and --max-concurrent-trials N; `rllib report
# ray_results/<experiment>` makes the figures and the table.
single-task:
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
      method: single_expert
      heads: multi
    env_config:
      tasks:
        grid_search: [[MiniGrid-DoorKey-6x6-v0], [MiniGrid-DistShift1-v0], [MiniGrid-RedBlueDoors-6x6-v0],
          [MiniGrid-LavaGapS7-v0], [MiniGrid-MemoryS11-v0], [MiniGrid-SimpleCrossingS9N2-v0], [MiniGrid-MultiRoom-N2-S4-v0]]
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
