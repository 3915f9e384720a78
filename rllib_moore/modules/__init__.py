"""Networks (RLModules) apart from algorithms: experts, Gram-Schmidt, heads, MOORE and the other methods."""

from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.config import NetworkConfig, NetworkSpec
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.fast.network import FastMooreNetwork, FastPaths, build_network
from rllib_moore.modules.method import Method
from rllib_moore.modules.methods import METHODS, build_method, network_config, register_method
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule

__all__ = ["METHODS", "FastMooreNetwork", "FastPaths", "Method", "MooreNetwork", "MoorePPOTorchRLModule",
           "NetworkConfig", "NetworkSpec", "build_method", "build_network", "gram_schmidt", "network_config",
           "register_method"]
