"""
DDS Security (SROS2) at start-up: one line when this RMW cannot do it (rclpy).

With ``ROS_SECURITY_ENABLE=true`` rcl looks for the node's enclave in
``ROS_SECURITY_KEYSTORE`` (``--ros-args --enclave E``, or ``ROS_SECURITY_ENCLAVE_OVERRIDE``).
A missing keystore or enclave already fails in rcl with one line, which the nodes print
(``ROS_SECURITY_STRATEGY=Permissive`` runs without security instead).  With a complete
keystore, the Fast DDS of the PyPI wheels (built without ``-DSECURITY=ON``) refuses to create
the participant: measured, "This Fast DDS version doesn't have the security libraries".
:func:`explain` turns that into :data:`NO_DDS_SECURITY`, and :func:`quiet` silences rclpy's
follow-up warning, so every node ends with that one line (after rcl's own INFO line naming
the enclave directory it found, which rcl logs while the context starts).
``python3 -m k4_formation_agent.security [--enclave E] [--prog NAME]`` is the same probe for
scripts (``run_formation.sh`` runs it before starting any node).
"""

from __future__ import annotations

import os
import sys
import warnings

import rclpy
from rclpy.context import Context
# rclpy's documented access to its C extension (its exception types live there)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from .cli import fail

__all__ = ['NO_DDS_SECURITY', 'explain', 'first_line', 'quiet', 'security_enabled']

#: The one line for a keystore this RMW cannot use.
NO_DDS_SECURITY = (
    'ROS_SECURITY_ENABLE=true, but this RMW has no DDS Security (the Fast DDS of the PyPI '
    'ros-jazzy wheels is built without it): for authenticated, encrypted topics install ROS 2 '
    'Jazzy from the ROS apt repository (ros-jazzy-ros-base, with ros-jazzy-sros2 for '
    '`ros2 security`), source /opt/ros/jazzy/setup.bash and run again; or unset '
    'ROS_SECURITY_ENABLE')

_NO_LIBRARIES = "doesn't have the security libraries"


def security_enabled() -> bool:
    """Tell whether ``ROS_SECURITY_ENABLE`` asks for DDS Security (rcl reads ``true``)."""
    return os.environ.get('ROS_SECURITY_ENABLE', '') == 'true'


def quiet() -> None:
    """With security asked for: silence rclpy's warning after a refused participant."""
    if security_enabled():
        warnings.filterwarnings('ignore', message='Failed to fini rosout publisher')


def first_line(err: Exception) -> str:
    """Return an rcl error's first line without its source locations."""
    return str(err).splitlines()[0].split(', at /')[0]


def explain(err: Exception) -> str:
    """Return the one line for an rcl error at node creation (security or not)."""
    if _NO_LIBRARIES in str(err):
        return NO_DDS_SECURITY
    return f'cannot create the node: {first_line(err)}'


def main(argv: list[str] | None = None) -> int:
    """
    Probe: create one node as the formation's would; 0 if it can, else one line and 2.

    ``python3 -m k4_formation_agent.security [--enclave E] [--prog NAME]``: the enclave to
    use, the program the line is signed with.  Without ``ROS_SECURITY_ENABLE=true``: 0.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    opts = dict(zip(argv[::2], argv[1::2]))
    prog = opts.get('--prog', 'security check')
    if not security_enabled():
        return 0
    args = ['k4_security_probe', '--ros-args', '--enclave', opts['--enclave']] \
        if '--enclave' in opts else None
    context = Context()
    try:
        rclpy.init(args=args, context=context)
    except _rclpy.RCLError as err:
        return fail(first_line(err), prog)
    quiet()
    try:
        Node('k4_security_probe', context=context).destroy_node()
    except _rclpy.RCLError as err:
        return fail(explain(err), prog)
    finally:
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
