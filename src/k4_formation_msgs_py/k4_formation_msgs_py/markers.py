"""
RViz view of the formation: ``visualization_msgs/MarkerArray`` in the world frame.

Markers (namespace ``k4_formation``): ids 0-3 agents (spheres), 4 edges (line list, each
edge coloured from green = on target to red = |error| >= ``red_error``), 5 the virtual apex
(p_v, z) and 6 its stem down to the virtual agent, 10-13 agent labels.
"""

from __future__ import annotations

from geometry_msgs.msg import Point
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .conversions import ns_to_time
from .topics import WORLD_FRAME

__all__ = ['formation_markers']

_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_AGENT_COLORS = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16))


def _marker(mid: int, kind: int, stamp_ns: int, scale: float) -> Marker:
    m = Marker()
    m.header.frame_id = WORLD_FRAME
    m.header.stamp = ns_to_time(stamp_ns)
    m.ns = 'k4_formation'
    m.id = mid
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = scale
    m.color.a = 1.0
    return m


def formation_markers(positions: np.ndarray, errors: np.ndarray, z: float | None,
                      virtual_agent: int | None, stamp_ns: int, size: float,
                      red_error: float = 0.1) -> MarkerArray:
    """
    Markers for positions ``(4, 2)`` [m; world], signed errors ``(6,)`` [m], z [m].

    ``virtual_agent`` is 0-based (None: gradient law, no apex); ``size`` sets the sphere
    diameter [m] (a few percent of the formation's size reads well).
    """
    p = np.asarray(positions, dtype=float).reshape(4, 2)
    out = MarkerArray()
    for i in range(4):
        m = _marker(i, Marker.SPHERE, stamp_ns, size)
        m.pose.position.x, m.pose.position.y = float(p[i, 0]), float(p[i, 1])
        m.color.r, m.color.g, m.color.b = _AGENT_COLORS[i]
        out.markers.append(m)
        label = _marker(10 + i, Marker.TEXT_VIEW_FACING, stamp_ns, size)
        label.pose.position.x, label.pose.position.y = float(p[i, 0]), float(p[i, 1])
        label.pose.position.z = size
        label.text = f'{i + 1}'
        label.color.r = label.color.g = label.color.b = 1.0
        out.markers.append(label)
    edges = _marker(4, Marker.LINE_LIST, stamp_ns, size * 0.25)
    for k, (i, j) in enumerate(_EDGES):
        badness = float(min(1.0, abs(float(errors[k])) / red_error))
        color = ColorRGBA(r=badness, g=1.0 - badness, b=0.0, a=1.0)
        for a in (i, j):
            edges.points.append(Point(x=float(p[a, 0]), y=float(p[a, 1]), z=0.0))
            edges.colors.append(color)
    out.markers.append(edges)
    if virtual_agent is not None and z is not None:
        v = virtual_agent
        apex = _marker(5, Marker.SPHERE, stamp_ns, size * 0.8)
        apex.pose.position.x, apex.pose.position.y = float(p[v, 0]), float(p[v, 1])
        apex.pose.position.z = float(z)
        apex.color.r, apex.color.g, apex.color.b = _AGENT_COLORS[v]
        apex.color.a = 0.5
        stem = _marker(6, Marker.LINE_LIST, stamp_ns, size * 0.1)
        stem.points = [Point(x=float(p[v, 0]), y=float(p[v, 1]), z=0.0),
                       Point(x=float(p[v, 0]), y=float(p[v, 1]), z=float(z))]
        stem.color.r = stem.color.g = stem.color.b = 0.6
        out.markers.append(apex)
        out.markers.append(stem)
    return out
