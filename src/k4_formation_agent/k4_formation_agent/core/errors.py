"""
The refusals every layer of the core raises (pure Python).

Each is a ``ValueError`` whose ``str()`` is one line naming the offending key and value;
command-line tools and nodes print it and exit with status 2 (see ``cli.py``).
"""

from __future__ import annotations

__all__ = ['ConfigError', 'StabilityError']


class ConfigError(ValueError):
    """A configuration value is invalid; ``str(err)`` is one line naming key and value."""


class StabilityError(ValueError):
    """The configured dt * gain is beyond the explicit-Euler stability bound."""
