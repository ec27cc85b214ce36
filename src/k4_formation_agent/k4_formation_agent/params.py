"""Declaring the formation's ROS parameters (shared by the agent and simulator nodes).

Numeric parameters use dynamic typing: users copy the paper's ``[16, 25, 10, 17, 18, 5]`` and
``alpha: 1``, which ROS types as integers; the core converts and validates every value and
reports a bad one as a single line naming the key.
"""

from __future__ import annotations

from typing import Any, Iterable

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from .core.config import KEY_DESCRIPTIONS, KNOWN_KEYS

__all__ = ['declare', 'declare_formation_parameters']


def declare(node: Node, name: str, default: Any, description: str) -> Any:
    """Declare one dynamically typed parameter and return its value (None when unset)."""
    descriptor = ParameterDescriptor(description=description, dynamic_typing=True)
    return node.declare_parameter(name, default, descriptor).value


def declare_formation_parameters(node: Node, keys: Iterable[str]) -> dict[str, Any]:
    """Declare the scenario ``keys`` (from :data:`KNOWN_KEYS`) and return key -> value.

    Unset optional keys come back as None, which :func:`core.config.parse` treats as
    'use the default'.
    """
    return {k: declare(node, k, KNOWN_KEYS[k], KEY_DESCRIPTIONS[k]) for k in keys}
