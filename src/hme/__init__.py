"""hme: Help Me Explore — autotelic agents that ask a social partner for goals.

Importing ``hme`` registers the package's gymnasium environments and lets the module paths of the last
release still import (with a DeprecationWarning, :mod:`hme.moved`); nothing else happens at import.
"""

from hme import moved
from hme.envs.registration import register_envs

__version__ = "0.1.0"

register_envs()
moved.install()  # old module paths, for one release (hme.moved)

__all__ = ["__version__"]
