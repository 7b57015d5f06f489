"""robustdrl: robust reinforcement learning through a distributional risk-averse objective.

Act on mean − α·std of a learned return distribution instead of its mean, and measure how well the
policy keeps its return when the physics change. CVaR, Wang, power and CPW distortions are the
alternatives (``risk="cvar", risk_param=0.25``; :mod:`robustdrl.risk`).
"""


import importlib
from typing import Any

from robustdrl.errors import InvalidInputError, MujocoWarning, RunFolderError

# The public names, imported on first use (PEP 562): `import robustdrl` and the command line's
# help and argument checks then answer without loading JAX.
_AGENT_NAMES = ("ALGOS", "M2TD3", "NRMDP", "PPO", "QRDQN", "RARL", "SAC", "TD3", "TQC", "M2TD3Config", "NRMDPConfig",
                "PRMDP", "PRMDPConfig", "PPOConfig", "QRDQNConfig", "RARLConfig", "SACConfig", "TD3Config", "TQCConfig")
_RISK_NAMES = ("RISK_MEASURES", "RiskMeasure", "quantile_fractions", "register_risk_measure", "risk_adjusted_value",
               "risk_value")
_LAZY = {**dict.fromkeys(_AGENT_NAMES, "robustdrl.agents"), **dict.fromkeys(_RISK_NAMES, "robustdrl.risk"),
         "make_env": "robustdrl.envs"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'robustdrl' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__version__ = "0.2.0"

__all__ = [
    "ALGOS", "M2TD3", "M2TD3Config", "NRMDP", "NRMDPConfig", "PPO", "PPOConfig", "PRMDP", "PRMDPConfig", "QRDQN", "RARL", "RARLConfig", "RISK_MEASURES", "SAC", "TQC", "InvalidInputError", "MujocoWarning", "QRDQNConfig", "RiskMeasure", "RunFolderError",
    "SACConfig", "TD3", "TD3Config", "TQCConfig", "load", "make_env",
    "quantile_fractions", "register_risk_measure", "risk_adjusted_value", "risk_value",
]


def load(path, env=None):
    """Load any agent from a run folder (the algo is read from its config.json)."""
    from robustdrl.agents.base import Agent

    return Agent.load(path, env=env)
