"""Deprecated name of :mod:`robustdrl.agents.actor_critic` (kept for one release)."""

import warnings

from robustdrl.agents.actor_critic import *  # noqa: F403
from robustdrl.agents.actor_critic import __all__  # noqa: F401

warnings.warn("robustdrl.agents.soft_actor_critic is now robustdrl.agents.actor_critic", DeprecationWarning, stacklevel=2)
