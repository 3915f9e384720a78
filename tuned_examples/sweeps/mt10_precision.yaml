# bf16 against fp32 learning on Meta-World (issue 18): MT10 MOORE-SAC (multi-head, k = 4), seeds
# 0-2, both learner_precision settings, a short run of 200k env steps (2 iterations of 100k; the
# paper's schedule is 20M). Compare losses, Q values (learners/default_policy: critic_loss,
# q_mean, alpha_mean) and evaluation success side by side: `rllib report ray_results/mt10-precision`.
# Each seed trains both precisions on the same goal variations (they follow the seed).
mt10-precision:
  run: MTSAC
  env: metaworld/MT10-rand
  stop:
    num_env_steps_sampled_lifetime: 200000
  checkpoint_config:
    checkpoint_at_end: true
  config:
    seed:
      grid_search: [0, 1, 2]
    learner_precision:
      grid_search: [fp32, bf16]
    model_config:
      method: moore
      num_experts: 4
      heads: multi
    replay_capacity_per_task: 1000000
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2
