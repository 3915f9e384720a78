"""rllib-moore: multi-task RL with MOORE (Mixture Of ORthogonal Experts) on Ray RLlib."""

__version__ = "0.1.0"
