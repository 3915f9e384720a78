# Multi-task multi-head SAC (MTMHSAC) on MetaWorld MT10-rand: one expert of 400x3 on the state with
# the one-hot task id concatenated, one linear output head per task, on MOORE's schedule, 20M env
# steps. This is the reference implementations' MTMHSAC ("Multi-Task RL Enables Parameter Scaling",
# McLean et al. 2025: 370k actor parameters on MT10); here 372,880 actor and 692,820 twin-critic
# parameters (`rllib list --params`). Every setting not written here is the paper's, as MTSACConfig's
# default (docs/algorithms.md); the wider networks: tuned_examples/sweeps/mt10_mtmhsac_scaling.yaml.
mt10-mtmhsac:
  run: MTSAC
  env: metaworld/MT10-rand
  stop:
    num_env_steps_sampled_lifetime: 20000000
  checkpoint_config:
    checkpoint_at_end: true  # the final weights, evaluated when the run ends (docs/result-keys.md)
  config:
    seed: 0
    model_config:
      method: single_expert   # one expert, no task encoder
      heads: multi            # one output head per task
      task_id_in_input: true  # the one-hot task id concatenated to the state
      expert_hidden: [400, 400, 400]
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
