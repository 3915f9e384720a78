"""The names of the files this package adds to a Tune trial directory, for their writers and readers alike."""

# <trial>/final_evaluation.json: the evaluation of a trial's final weights, one result row (written
# by rllib_moore.checkpoints.write_final_evaluation when a trial ends; read by rllib_moore.analysis).
FINAL_EVALUATION_FILE = "final_evaluation.json"
