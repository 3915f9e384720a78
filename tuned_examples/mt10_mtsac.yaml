# The MTSAC baseline on MetaWorld MT10-rand, as the paper ran it: one expert, single head, the
# one-hot task id concatenated to the state. The paper's full schedule, 20M env steps
# (2M vector steps of all 10 tasks, one gradient update each).
# An iteration is 10k vector steps (100k env steps); every iteration evaluates 10 episodes per
# task (success at any step). Every setting not written here is the paper's, as MTSACConfig's
# default (README "Settings"). Cut it short with --stop, put the learner on a GPU with
# --ray-num-gpus 1.
mt10-mtsac:
  run: MTSAC
  env: metaworld/MT10-rand
  stop:
    num_env_steps_sampled_lifetime: 20000000
  config:
    seed: 0
    env_config:
      benchmark_seed: 0      # fixes the 50 goal/object variations of every task
    model_config:
      method: single_expert   # one expert, no task encoder (the MTSAC baseline)
      heads: single
      task_id_in_input: true
    replay_capacity_per_task: 1000000
    # Evaluation on its own env runner, in parallel to training; --local-mode runs it in the
    # driver, after training.
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2   # torch threads of the learner (Tune starts trials with 1)
