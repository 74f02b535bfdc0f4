"""hme: Help Me Explore — autotelic agents that ask a social partner for goals.

Importing ``hme`` registers the package's gymnasium environments; nothing else happens at import.
"""

from hme.envs.registration import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["__version__"]
