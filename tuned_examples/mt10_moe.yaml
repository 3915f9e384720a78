# MOE (MOORE without Gram-Schmidt) with multi-task SAC on MetaWorld MT10-rand: the paper's full schedule, 20M env steps
# (2M vector steps of all 10 tasks, one gradient update each), k = 4 experts, multi-head.
# An iteration is 10k vector steps (100k env steps); every iteration evaluates 10 episodes per
# task (success at any step). Every setting not written here is the paper's, as MTSACConfig's
# default (docs/algorithms.md). Cut it short with --stop, put the learner on a GPU with
# --ray-num-gpus 1.
mt10-moe:
  run: MTSAC
  env: metaworld/MT10-rand
  stop:
    num_env_steps_sampled_lifetime: 20000000
  checkpoint_config:
    checkpoint_at_end: true  # the final weights, evaluated when the run ends (docs/result-keys.md)
  config:
    seed: 0
    # The 50 goal/object variations of every task follow the seed (each run its own, as the
    # authors' unseeded runs); to train every seed on the same ones:
    # env_config:
    #   benchmark_seed: 0
    #   reward_function_version: v2   # Meta-World 3's reward (v2 default, v1 the older one)
    model_config:
      method: moe
      num_experts: 4
      heads: multi
    replay_capacity_per_task: 1000000
    # Evaluation on its own env runner, in parallel to training; --local-mode runs it in the
    # driver, after training.
    evaluation_num_env_runners: 1
    evaluation_parallel_to_training: true
    restart_failed_env_runners: true
    learner_num_threads: 2   # torch threads of the learner (Tune starts trials with 1)
    # auto: bf16 autocast of the networks' matmuls where the learner's CPU (AMX, AVX512-BF16) or GPU
    # multiplies bf16 in hardware (2.16x faster MT10 updates with AMX, learning unchanged at 200k
    # env steps: docs/results/mt10_precision/), fp32 elsewhere (an AVX2 CPU emulates bf16, 6.9x
    # slower). Set fp32 or bf16 to fix it across machines.
    learner_precision: auto
