"""Algorithms (losses, updates, evaluation) apart from the networks."""

from rllib_moore.algorithms.mtppo import MTPPO, MTPPOConfig

ALGORITHMS = {"MTPPO": MTPPO}

__all__ = ["ALGORITHMS", "MTPPO", "MTPPOConfig"]
