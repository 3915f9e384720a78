"""Networks (RLModules) apart from algorithms: experts, Gram-Schmidt, heads, MOORE."""

from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.config import METHODS, NetworkConfig
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.fast_paths import FastMooreNetwork, FastPaths, build_network
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule

__all__ = ["METHODS", "FastMooreNetwork", "FastPaths", "MooreNetwork", "MoorePPOTorchRLModule", "NetworkConfig",
           "build_network", "gram_schmidt"]
