"""RLlib's `RLModule(config=RLModuleConfig)` deprecation warning, which RLlib 2.61 logs on its own, silenced."""

from __future__ import annotations

import logging

DEPRECATION_LOGGER = "ray._common.deprecation"  # the logger of RLlib's deprecation_warning()
RL_MODULE_CONFIG_DEPRECATION = "DeprecationWarning: `RLModule(config=[RLModuleConfig object])` has been deprecated."


class RLModuleConfigDeprecationFilter(logging.Filter):
    """Drops RL_MODULE_CONFIG_DEPRECATION and lets every other record through."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(RL_MODULE_CONFIG_DEPRECATION)


def quiet_rl_module_config_deprecation() -> None:
    """Adds RLModuleConfigDeprecationFilter to RLlib's deprecation logger in this process (once).

    RLlib 2.61's RLModule.__init__ always builds a (deprecated) RLModuleConfig for its legacy
    `config` attribute, for every RLModule (RLlib's MultiRLModule wrapper first) whatever its
    caller passes, so the warning says nothing about this package's code. ppo_module.py and
    sac_module.py call this at import: every process that builds their modules imports them first.
    """
    logger = logging.getLogger(DEPRECATION_LOGGER)
    if not any(isinstance(f, RLModuleConfigDeprecationFilter) for f in logger.filters):
        logger.addFilter(RLModuleConfigDeprecationFilter())
