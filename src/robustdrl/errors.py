"""Errors that mean "the input is wrong", as opposed to a bug.

The command line turns these into a one-line message and exit code 2. They subclass ValueError so
that library users can catch them the ordinary way.
"""


class InvalidInputError(ValueError):
    """A user-supplied value (argument, config, env parameter, file) is not acceptable."""


class RunFolderError(InvalidInputError):
    """A run folder is missing, incomplete or corrupted."""


class MujocoWarning(UserWarning):
    """A warning MuJoCo's compiler gave while building an env's model (for example a deprecated
    attribute in Gymnasium's XML). Shown once per process, like any Python warning, instead of on
    every env built; silence it with ``warnings.filterwarnings("ignore", category=MujocoWarning)``."""
