# MTMHSAC made wider on MetaWorld MT10-rand ("Multi-Task RL Enables Parameter Scaling", McLean et
# al. 2025): one expert of three hidden layers of width w on [state, one-hot task id], one linear
# head per task, 10 seeds, the full schedule. The widths give these actor + twin-critic parameter
# counts (`rllib list --params` counts the defaults; docs/methods.md):
#   w =  400:  372,880 actor +  692,820 critics =  1.07M  (tuned_examples/mt10_mtmhsac.yaml)
#   w =  800: 1,385,680 actor + 2,665,620 critics =  4.05M  (MOORE k = 4: 1,379,320 + 2,715,300 = 4.09M)
#   w = 1200: 3,038,480 actor + 5,918,420 critics =  8.96M  (about 9M)
#   w = 2400: 11,836,880 actor + 23,356,820 critics = 35.2M (about 35M)
# Meant for a machine with GPUs: --ray-num-gpus 1 puts each trial's learner on a GPU.
mt10-mtmhsac-scaling:
  run: MTSAC
  env: metaworld/MT10-rand
  stop:
    num_env_steps_sampled_lifetime: 20000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method: single_expert
      heads: multi
      task_id_in_input: true
      expert_hidden:
        grid_search: [[800, 800, 800], [1200, 1200, 1200], [2400, 2400, 2400]]
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
