"""numpy <-> message conversions with validation.

The ``*_to_msg`` functions accept ``out=``: a message previously returned by the same function,
refilled in place.  Nodes reuse one message per topic, because constructing rosidl messages
(nested headers, poses, quaternions) costs more than publishing them.

Every ``*_from_msg`` function raises :class:`MessageError` (a ``ValueError`` with a one-line
reason) on malformed input: wrong sizes, non-finite numbers, unexpected frame ids.  Nodes log
that line and ignore the message; they never crash on a bad message.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Pose, PoseArray, TwistStamped
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from .topics import body_frame

__all__ = [
    'MessageError', 'STATE_FIELDS', 'State', 'command_from_msg', 'command_to_msg',
    'dt_to_ns', 'measurements_from_msg', 'measurements_to_msg', 'ns_to_time',
    'state_from_msg', 'state_to_msg', 'summary_from_msg', 'summary_to_msg', 'time_to_ns',
    'virtual_z_from_msg', 'virtual_z_to_msg',
]

_NS = 1_000_000_000


class MessageError(ValueError):
    """A received message is malformed; ``str(err)`` says why in one line."""


def dt_to_ns(dt: float) -> int:
    """Simulated step [s] -> integer nanoseconds (stamps are ``step * dt_ns``)."""
    ns = int(round(dt * _NS))
    if ns < 1:
        raise ValueError(f'dt: {dt!r} s is shorter than the 1 ns stamp resolution')
    return ns


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(ns // _NS), nanosec=int(ns % _NS))


def _set_stamp(header, ns: int) -> None:
    header.stamp.sec = int(ns // _NS)
    header.stamp.nanosec = int(ns % _NS)


def time_to_ns(t: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(t.sec) * _NS + int(t.nanosec)


def _finite(values: Sequence[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise MessageError(f'{what}: non-finite value {v!r}')


def _expect_frame(frame_id: str, expected: str, what: str) -> None:
    if frame_id != expected:
        raise MessageError(f'{what}: frame_id {frame_id!r}, expected {expected!r}')


# --- measurements: the three neighbours relative to agent i, in agent i's body frame -------

def measurements_to_msg(agent_id: int, relative: np.ndarray, stamp_ns: int,
                        out: PoseArray | None = None) -> PoseArray:
    """Build agent ``agent_id``'s measurement message.

    Args:
        agent_id: 1..4.
        relative: ``(3, 2)`` [m; agent's body frame]: p_j - p_i of its neighbours j in
            ascending id order.
        stamp_ns: simulated time of the step [ns].
        out: a message from an earlier call to refill (see the module docstring).
    """
    rel = np.asarray(relative, dtype=float).reshape(3, 2).tolist()
    msg = out
    if msg is None or len(msg.poses) != 3:
        msg = PoseArray()
        msg.poses = [Pose() for _ in range(3)]
    _set_stamp(msg.header, stamp_ns)
    msg.header.frame_id = body_frame(agent_id)
    for pose, (x, y) in zip(msg.poses, rel):
        pose.position.x = x
        pose.position.y = y
    return msg


def measurements_from_msg(msg: PoseArray, agent_id: int) -> tuple[int, np.ndarray]:
    """Return ``(stamp_ns, relative (3, 2) [m; body frame])``; raise :class:`MessageError`."""
    what = f'measurements of agent {agent_id}'
    _expect_frame(msg.header.frame_id, body_frame(agent_id), what)
    if len(msg.poses) != 3:
        raise MessageError(f'{what}: {len(msg.poses)} poses, expected 3 neighbours')
    rel = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float)
    _finite(rel.ravel(), what)
    return time_to_ns(msg.header.stamp), rel


# --- velocity commands ---------------------------------------------------------------------

def command_to_msg(agent_id: int, velocity: np.ndarray, stamp_ns: int,
                   out: TwistStamped | None = None) -> TwistStamped:
    """Agent's velocity command ``(2,)`` [m/s; body frame] answering the step ``stamp_ns``."""
    v = np.asarray(velocity, dtype=float).reshape(2)
    msg = out if out is not None else TwistStamped()
    _set_stamp(msg.header, stamp_ns)
    msg.header.frame_id = body_frame(agent_id)
    msg.twist.linear.x = float(v[0])
    msg.twist.linear.y = float(v[1])
    return msg


def command_from_msg(msg: TwistStamped, agent_id: int) -> tuple[int, np.ndarray]:
    """Return ``(stamp_ns, velocity (2,) [m/s; body frame])``; raise :class:`MessageError`.

    A planar robot cannot climb or turn on request: nonzero z or angular parts are rejected.
    """
    what = f'command of agent {agent_id}'
    _expect_frame(msg.header.frame_id, body_frame(agent_id), what)
    lin, ang = msg.twist.linear, msg.twist.angular
    vals = (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    _finite(vals, what)
    if lin.z != 0.0 or ang.x != 0.0 or ang.y != 0.0 or ang.z != 0.0:
        raise MessageError(f'{what}: only linear.x and linear.y may be nonzero, got {vals!r}')
    return time_to_ns(msg.header.stamp), np.array([lin.x, lin.y])


# --- virtual coordinate --------------------------------------------------------------------

def virtual_z_to_msg(virtual_agent_id: int, z: float, stamp_ns: int,
                     out: PointStamped | None = None) -> PointStamped:
    """p_4z [m] valid at the step ``stamp_ns``, published by the virtual agent (1..4)."""
    msg = out if out is not None else PointStamped()
    _set_stamp(msg.header, stamp_ns)
    msg.header.frame_id = body_frame(virtual_agent_id)
    msg.point.z = float(z)
    return msg


def virtual_z_from_msg(msg: PointStamped, virtual_agent_id: int) -> tuple[int, float]:
    """Return ``(stamp_ns, z [m])``; raise :class:`MessageError` (z must be finite, nonzero)."""
    what = 'virtual z'
    _expect_frame(msg.header.frame_id, body_frame(virtual_agent_id), what)
    z = msg.point.z
    _finite((msg.point.x, msg.point.y, z), what)
    if z == 0.0:
        raise MessageError(f'{what}: z must be nonzero, got 0.0')
    return time_to_ns(msg.header.stamp), float(z)


# --- ground truth (monitoring only) --------------------------------------------------------

#: Layout of the state message's data array.
STATE_FIELDS: tuple[str, ...] = (
    ('step', 'sim_time')
    + tuple(f'p{i}{c}' for i in range(1, 5) for c in 'xy')
    + ('z',) + tuple(f'e{a}' for a in ('12', '13', '14', '23', '24', '34'))
    + ('max_abs_error',))


class State(NamedTuple):
    """Ground truth of one step [world frame]."""

    step: int
    sim_time: float              # [s]
    positions: np.ndarray        # (4, 2) [m; world]
    virtual_z: float             # [m]
    distance_errors: np.ndarray  # (6,) [m] signed, edge order


def state_to_msg(state: State, out: Float64MultiArray | None = None) -> Float64MultiArray:
    """Pack a :class:`State` (layout :data:`STATE_FIELDS`, labelled in the message)."""
    err = np.asarray(state.distance_errors, dtype=float)
    data = np.concatenate([[state.step, state.sim_time],
                           np.asarray(state.positions, dtype=float).ravel(),
                           [state.virtual_z], err, [np.max(np.abs(err))]])
    msg = out
    if msg is None:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=','.join(STATE_FIELDS),
                                              size=len(STATE_FIELDS), stride=len(STATE_FIELDS))]
    msg.data = data.tolist()
    return msg


def state_from_msg(msg: Float64MultiArray) -> State:
    """Unpack a state message; raise :class:`MessageError` on a wrong size."""
    if len(msg.data) != len(STATE_FIELDS):
        raise MessageError(f'state: {len(msg.data)} values, expected {len(STATE_FIELDS)}')
    d = np.asarray(msg.data, dtype=float)
    return State(int(d[0]), float(d[1]), d[2:10].reshape(4, 2), float(d[10]), d[11:17])


def summary_to_msg(text: str) -> String:
    """Final summary as a JSON string."""
    return String(data=text)


def summary_from_msg(msg: String) -> str:
    """JSON text of a summary message."""
    return msg.data
