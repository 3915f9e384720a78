# The methods of the paper's MetaWorld MT10-rand table and the ones it is compared with, 10 seeds
# each, the full schedule: MOORE and MOE (multi-head, k = 4), MTSAC (one expert, single head, the
# one-hot task id in the state), CARE (k = 4 encoders) and FiLM (multi-head), Soft-Modules (the
# authors' network, 2 x 2 x 256, one output layer: heads single) and PaCo (K = 5, the authors' MT10;
# its loss maskout and w-reset at their defaults, paco_task_loss_threshold 3e3, interpolate).
# The paper ran MOORE and MOE; its MTSAC, CARE, Soft-Modules and PaCo numbers are PaCo's. Each seed
# trains on its own goal variations (env_config.benchmark_seed fixes them for all seeds). Meant for
# machines larger than this one: cut it down with --num-seeds 3 and --max-concurrent-trials N;
# `rllib report ray_results/<experiment>` makes the figures and the table.
mt10-methods:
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
      method:
        grid_search: [moore, moe]
      num_experts: 4
      heads: multi
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt10-mtsac:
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
      method: single_expert   # one expert, no task encoder (the MTSAC baseline)
      heads: single
      task_id_in_input: true
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt10-care-film:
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
      method:
        grid_search: [care, film]   # film has one trunk: num_experts is not used
      num_experts: 4
      heads: multi
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt10-soft-modules:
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
      method: soft_modules
      heads: single
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt10-paco:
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
      method: paco
      num_parameter_sets: 5
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
