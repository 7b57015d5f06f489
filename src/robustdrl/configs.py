"""Deprecated name of :mod:`robustdrl.validation` (kept for one release)."""

import warnings

from robustdrl.validation import *  # noqa: F403
from robustdrl.validation import __all__  # noqa: F401

warnings.warn("robustdrl.configs is now robustdrl.validation", DeprecationWarning, stacklevel=2)
