# The methods of the paper's MetaWorld MT50-rand table and the ones it is compared with, 10 seeds
# each, the full schedule: MOORE and MOE (multi-head, k = 6), MTSAC (one expert, single head, the
# one-hot task id in the state), CARE (k = 6 encoders) and FiLM (multi-head), Soft-Modules (the
# authors' network, 4 x 4 x 128, one output layer: heads single) and PaCo (K = 20, the JAX reference's MT50;
# its loss maskout and w-reset at their defaults, paco_task_loss_threshold 3e3, interpolate).
# The paper ran MOORE and MOE; its MTSAC, CARE, Soft-Modules and PaCo numbers are PaCo's. Each seed
# trains on its own goal variations (env_config.benchmark_seed fixes them for all seeds). Meant for
# machines larger than this one: cut it down with --num-seeds 3 and --max-concurrent-trials N;
# `rllib report ray_results/<experiment>` makes the figures and the table.
mt50-methods:
  run: MTSAC
  env: metaworld/MT50-rand
  stop:
    num_env_steps_sampled_lifetime: 100000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method:
        grid_search: [moore, moe]
      num_experts: 6
      heads: multi
    replay_capacity_per_task: 100000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt50-mtsac:
  run: MTSAC
  env: metaworld/MT50-rand
  stop:
    num_env_steps_sampled_lifetime: 100000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method: single_expert   # one expert, no task encoder (the MTSAC baseline)
      heads: single
      task_id_in_input: true
    replay_capacity_per_task: 100000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt50-care-film:
  run: MTSAC
  env: metaworld/MT50-rand
  stop:
    num_env_steps_sampled_lifetime: 100000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method:
        grid_search: [care, film]   # film has one trunk: num_experts is not used
      num_experts: 6
      heads: multi
    replay_capacity_per_task: 100000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt50-soft-modules:
  run: MTSAC
  env: metaworld/MT50-rand
  stop:
    num_env_steps_sampled_lifetime: 100000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method: soft_modules
      heads: single
      num_layers: 4   # the authors' MT50 network: 4 layers of 4 modules of 128
      num_modules: 4
      module_hidden: 128
    replay_capacity_per_task: 100000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
mt50-paco:
  run: MTSAC
  env: metaworld/MT50-rand
  stop:
    num_env_steps_sampled_lifetime: 100000000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    model_config:
      method: paco
      num_parameter_sets: 20
    replay_capacity_per_task: 100000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
