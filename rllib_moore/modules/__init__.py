"""Networks (RLModules) apart from algorithms: experts, Gram-Schmidt, heads, MOORE."""

from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules.config import METHODS, NetworkConfig
from rllib_moore.modules.network import MooreNetwork
from rllib_moore.modules.fast_paths import FastMooreNetwork, FastPaths, build_network
from rllib_moore.modules.methods import METHOD_BUILDERS, NetworkSpec, build_method, register_method
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule

__all__ = ["METHODS", "METHOD_BUILDERS", "FastMooreNetwork", "FastPaths", "MooreNetwork", "MoorePPOTorchRLModule",
           "NetworkConfig", "NetworkSpec", "build_method", "build_network", "gram_schmidt", "register_method"]
