"""
numpy <-> message conversions with validation.

The control loop itself uses the ``*_cdr`` functions at the end of this module (serialized
messages, see there); :func:`state_to_msg` accepts ``out=`` to refill a message in place.

Every ``*_from_msg`` function raises :class:`MessageError` (a ``ValueError`` with a one-line
reason) on malformed input: wrong sizes, non-finite numbers, unexpected frame ids.  Nodes log
that line and ignore the message; they never crash on a bad message.

Why one module (about 600 lines).  The obvious seam, the message objects against the
serialized fast path, is not a seam of this code:
each message of the contract is one set of rules (its fields, its frame id, its stamp, what
is refused and with which line), and both encodings apply those same rules through the same
helpers (``_finite``, ``_expect_frame``, ``_twist`` / ``_untwist``, ``_planar_pose``); the
fast path falls back to the message converters for any payload that is not plain XCDR1
(``_fallback``); and the tests hold the two encodings of each message equal, byte for byte
and in what they refuse.  Split along that seam, a change to one message (a field, a frame,
a refusal) would have to be made in two files that must not drift apart, and the shared
helpers would become a third module both import.  The module has no other
job (no ROS entities, no QoS, no topic names: those are ``qos.py`` and ``topics.py``).
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Pose, PoseArray, PoseStamped, TwistStamped
import numpy as np
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from .topics import body_frame, parse_body_frame

__all__ = [
    'MessageError', 'STATE_FIELDS', 'State', 'command_from_cdr', 'command_from_msg',
    'command_to_cdr', 'command_to_msg', 'measurements_from_cdr', 'measurements_to_cdr',
    'virtual_z_from_cdr', 'virtual_z_to_cdr', 'edge_potential_from_cdr', 'edge_potential_to_cdr',
    'virtual_z_law_from_cdr', 'virtual_z_run_from_cdr', 'new_run_id', 'run_to_msg',
    'loop_report_from_cdr', 'loop_report_to_cdr',
    'run_from_msg', 'RUN_ID_MAX',
    'dt_to_ns', 'measurements_from_msg', 'measurements_to_msg', 'ns_to_time', 'set_time',
    'state_from_msg', 'state_to_msg', 'summary_from_msg', 'summary_to_msg', 'time_to_ns',
    'virtual_z_from_msg', 'virtual_z_to_msg', 'pose_from_cdr', 'pose_from_msg', 'pose_to_cdr',
    'quaternion_to_yaw', 'yaw_to_quaternion',
]

_NS = 1_000_000_000


class MessageError(ValueError):
    """A received message is malformed; ``str(err)`` says why in one line."""


def dt_to_ns(dt: float) -> int:
    """Convert a simulated step [s] to integer nanoseconds (stamps are ``step * dt_ns``)."""
    ns = int(round(dt * _NS))
    if ns < 1:
        raise ValueError(f'dt: {dt!r} s is shorter than the 1 ns stamp resolution')
    return ns


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(ns // _NS), nanosec=int(ns % _NS))


def set_time(t: Time, ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time in place."""
    t.sec = int(ns // _NS)
    t.nanosec = int(ns % _NS)


def _set_stamp(header, ns: int) -> None:
    set_time(header.stamp, ns)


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

def measurements_to_msg(agent_id: int, relative: np.ndarray, stamp_ns: int) -> PoseArray:
    """
    Build agent ``agent_id``'s measurement message.

    :param agent_id: 1..4.
    :param relative: ``(3, 2)`` [m; agent's body frame]: p_j - p_i of its neighbours j in
        ascending id order.
    :param stamp_ns: simulated time of the step [ns].
    """
    rel = np.asarray(relative, dtype=float).reshape(3, 2).tolist()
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

#: Which of the six twist components (linear x y z, angular x y z) a command uses.
_SINGLE = (0, 1)     # single integrator: linear.x, linear.y [m/s]
_UNICYCLE = (0, 5)   # unicycle: linear.x [m/s] and angular.z [rad/s]


def _twist(velocity: np.ndarray, unicycle: bool) -> list[float]:
    v = np.asarray(velocity, dtype=float).reshape(2)
    out = [0.0] * 6
    for slot, x in zip(_UNICYCLE if unicycle else _SINGLE, v):
        out[slot] = float(x)
    return out


def _untwist(vals: Sequence[float], unicycle: bool, what: str) -> np.ndarray:
    _finite(vals, what)
    used = _UNICYCLE if unicycle else _SINGLE
    if any(v != 0.0 for k, v in enumerate(vals) if k not in used):
        names = 'linear.x and angular.z' if unicycle else 'linear.x and linear.y'
        raise MessageError(f'{what}: only {names} may be nonzero, got {tuple(vals)!r}')
    return np.array([vals[used[0]], vals[used[1]]], dtype=float)


def command_to_msg(agent_id: int, velocity: np.ndarray, stamp_ns: int,
                   unicycle: bool = False) -> TwistStamped:
    """
    Agent's command answering the step ``stamp_ns`` [body frame].

    ``velocity`` ``(2,)`` is (linear.x, linear.y) [m/s] for a single integrator and
    (v [m/s], omega [rad/s]) = (linear.x, angular.z) for a unicycle (``unicycle=True``), what
    a differential-drive controller takes; every other component is zero.
    """
    t = _twist(velocity, unicycle)
    msg = TwistStamped()
    _set_stamp(msg.header, stamp_ns)
    msg.header.frame_id = body_frame(agent_id)
    lin, ang = msg.twist.linear, msg.twist.angular
    lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = t
    return msg


def command_from_msg(msg: TwistStamped, agent_id: int,
                     unicycle: bool = False) -> tuple[int, np.ndarray]:
    """
    Return ``(stamp_ns, command (2,))`` (see :func:`command_to_msg`); raise MessageError.

    A planar robot cannot climb or roll on request, a single integrator does not turn and a
    unicycle does not slide: components the kinematics does not use must be zero.
    """
    what = f'command of agent {agent_id}'
    _expect_frame(msg.header.frame_id, body_frame(agent_id), what)
    lin, ang = msg.twist.linear, msg.twist.angular
    vals = (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    return time_to_ns(msg.header.stamp), _untwist(vals, unicycle, what)


# --- virtual coordinate --------------------------------------------------------------------

def virtual_z_to_msg(virtual_agent_id: int, z: float, stamp_ns: int) -> PointStamped:
    """p_4z [m] valid at the step ``stamp_ns``, published by the virtual agent (1..4)."""
    msg = PointStamped()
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
    + ('max_abs_error',) + tuple(f'th{i}' for i in range(1, 5)) + ('law',))


class State(NamedTuple):
    """Ground truth of one step [world frame]."""

    step: int
    sim_time: float              # [s]
    positions: np.ndarray        # (4, 2) [m; world]
    virtual_z: float             # [m]
    distance_errors: np.ndarray  # (6,) [m] signed, edge order
    headings: np.ndarray | None = None   # (4,) [rad] robot headings (None: zeros)
    law: float = 0.0             # 0 virtual law (hybrid: before the switch), 1 gradient law


def state_to_msg(state: State, out: Float64MultiArray | None = None) -> Float64MultiArray:
    """Pack a :class:`State` (layout :data:`STATE_FIELDS`, labelled in the message)."""
    err = np.asarray(state.distance_errors, dtype=float)
    th = np.zeros(4) if state.headings is None else np.asarray(state.headings, dtype=float)
    data = np.concatenate([[state.step, state.sim_time],
                           np.asarray(state.positions, dtype=float).ravel(),
                           [state.virtual_z], err, [np.max(np.abs(err))], th.ravel(),
                           [state.law]])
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
    return State(int(d[0]), float(d[1]), d[2:10].reshape(4, 2), float(d[10]), d[11:17],
                 d[18:22], float(d[22]))


def summary_to_msg(text: str) -> String:
    """Wrap the final summary (JSON text) in a message."""
    return String(data=text)


def summary_from_msg(msg: String) -> str:
    """JSON text of a summary message."""
    return msg.data


# --- serialized (CDR) fast path ------------------------------------------------------------
#
# Building and taking rosidl Python messages costs 100-150 us per message here, against about
# 30 us for publishing and taking the serialized bytes (measured in one process, bench
# figures in the README), and a lockstep step moves 9 messages and takes 12.  The control
# loop therefore publishes and subscribes ``raw``: these functions write and read the standard
# CDR encoding of the same common_interfaces types, so every other ROS tool sees ordinary
# PoseArray / TwistStamped / PointStamped messages.  Tests check them against
# rclpy.serialization in both directions.

_CDR_LE = b'\x00\x01\x00\x00'


class _CdrWriter:
    """Little-endian CDR (XCDR1) encoder with alignment relative to the payload."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, n: int) -> None:
        self.buf += b'\x00' * ((-(len(self.buf) - 4)) % n)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        frame = frame_id.encode()
        self.buf += struct.pack('<iII', int(stamp_ns // _NS), int(stamp_ns % _NS),
                                len(frame) + 1)
        self.buf += frame + b'\x00'

    def doubles(self, values: Sequence[float]) -> None:
        self.align(8)
        self.buf += struct.pack(f'<{len(values)}d', *values)

    def uint32(self, value: int) -> None:
        self.align(4)
        self.buf += struct.pack('<I', value)


class _OtherEncoding(MessageError):
    """The payload is not plain XCDR1 (e.g. XCDR2 from another RMW): use rclpy's decoder."""


def _fallback(data: bytes, msg_type: type, what: str):
    """
    Decode ``data`` with ``rclpy.serialization`` (the RMW's own type support).

    The fast path reads plain XCDR1 only; anything else (XCDR2, delimited or parameter-list
    encodings an RMW may choose) must never stop the formation, so it takes this slower,
    general path.  A payload the RMW cannot decode either raises MessageError.
    """
    try:
        return deserialize_message(bytes(data), msg_type)
    except Exception as err:   # noqa: B902 - the RMW raises several types; one line out
        raise MessageError(f'{what}: undecodable payload ({len(data)} bytes: '
                           f'{_first_line(err)})'
                           ) from None


def _first_line(err: Exception) -> str:
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text.split(', at /')[0]


class _CdrReader:
    """CDR decoder of the few shapes used here; any inconsistency raises MessageError."""

    def __init__(self, data: bytes, what: str) -> None:
        self.what = what
        if len(data) < 4:
            raise MessageError(f'{what}: truncated message ({len(data)} bytes)')
        if data[0] != 0 or data[1] not in (0, 1):
            raise _OtherEncoding(f'{what}: encapsulation {bytes(data[:2]).hex()}')
        self.data = memoryview(data)[4:]
        self.end = '<' if data[1] == 1 else '>'
        self.pos = 0

    def _take(self, fmt: str, align: int):
        self.pos += (-self.pos) % align
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise MessageError(f'{self.what}: truncated message ({len(self.data) + 4} bytes)')
        out = struct.unpack_from(self.end + fmt, self.data, self.pos)
        self.pos += size
        return out

    def header(self) -> tuple[int, str]:
        sec, nsec, n = self._take('iII', 4)
        if n == 0 or self.pos + n > len(self.data):
            raise MessageError(f'{self.what}: malformed frame_id')
        raw = bytes(self.data[self.pos:self.pos + n - 1])
        self.pos += n
        try:
            frame = raw.decode()
        except UnicodeDecodeError:
            raise MessageError(f'{self.what}: frame_id is not UTF-8') from None
        return sec * _NS + nsec, frame

    def doubles(self, n: int) -> tuple[float, ...]:
        return self._take(f'{n}d', 8)

    def uint32(self) -> int:
        return self._take('I', 4)[0]


def measurements_to_cdr(agent_id: int, relative: np.ndarray, stamp_ns: int) -> bytes:
    """Serialize :func:`measurements_to_msg` (geometry_msgs/PoseArray, CDR)."""
    rel = np.asarray(relative, dtype=float).reshape(3, 2).tolist()
    w = _CdrWriter()
    w.header(stamp_ns, body_frame(agent_id))
    w.uint32(3)
    for x, y in rel:
        w.doubles((x, y, 0.0, 0.0, 0.0, 0.0, 1.0))
    return bytes(w.buf)


def measurements_from_cdr(data: bytes, agent_id: int) -> tuple[int, np.ndarray]:
    """:func:`measurements_from_msg` for a serialized PoseArray; raises MessageError."""
    what = f'measurements of agent {agent_id}'
    try:
        r = _CdrReader(data, what)
    except _OtherEncoding:
        return measurements_from_msg(_fallback(data, PoseArray, what), agent_id)
    stamp, frame = r.header()
    _expect_frame(frame, body_frame(agent_id), what)
    n = r.uint32()
    if n != 3:
        raise MessageError(f'{what}: {n} poses, expected 3 neighbours')
    rel = np.array([r.doubles(7)[:2] for _ in range(3)])
    _finite(rel.ravel(), what)
    return stamp, rel


def command_to_cdr(agent_id: int, velocity: np.ndarray, stamp_ns: int,
                   unicycle: bool = False) -> bytes:
    """Serialize :func:`command_to_msg` (geometry_msgs/TwistStamped, CDR)."""
    w = _CdrWriter()
    w.header(stamp_ns, body_frame(agent_id))
    w.doubles(_twist(velocity, unicycle))
    return bytes(w.buf)


def command_from_cdr(data: bytes, agent_id: int,
                     unicycle: bool = False) -> tuple[int, np.ndarray]:
    """:func:`command_from_msg` for a serialized TwistStamped; raises MessageError."""
    what = f'command of agent {agent_id}'
    try:
        r = _CdrReader(data, what)
    except _OtherEncoding:
        return command_from_msg(_fallback(data, TwistStamped, what), agent_id, unicycle)
    stamp, frame = r.header()
    _expect_frame(frame, body_frame(agent_id), what)
    return stamp, _untwist(r.doubles(6), unicycle, what)


def virtual_z_to_cdr(virtual_agent_id: int, z: float, stamp_ns: int,
                     gradient: bool = False, run_id: int = 0) -> bytes:
    """
    Serialize :func:`virtual_z_to_msg` (geometry_msgs/PointStamped, CDR).

    point.z is z; point.x is the hybrid law's flag: 1.0 when the gradient law is in force at
    this step (the switch rides on the per-step token every agent already waits for), else 0;
    point.y is the simulator run the z belongs to (:func:`new_run_id`; 0: unknown).
    """
    w = _CdrWriter()
    w.header(stamp_ns, body_frame(virtual_agent_id))
    w.doubles((1.0 if gradient else 0.0, float(run_id), float(z)))
    return bytes(w.buf)


#: Run ids are integers below 2^31: exact in a double (point.y) and in JSON.
RUN_ID_MAX = 2 ** 31 - 1


def new_run_id() -> int:
    """Return a random run id in 1..RUN_ID_MAX (one per simulator run)."""
    import secrets          # deferred for start-up: one call per simulator
    return 1 + secrets.randbelow(RUN_ID_MAX)


def virtual_z_run_from_cdr(data: bytes,
                           virtual_agent_id: int) -> tuple[int, float, bool, int]:
    """Return ``(stamp_ns, z, gradient, run_id)`` of a virtual-z message; MessageError."""
    stamp, z, gradient = virtual_z_law_from_cdr(data, virtual_agent_id)
    y = _point_stamped(data, 'virtual z')[2][1]
    if not (0.0 <= y <= RUN_ID_MAX and float(y).is_integer()):
        raise MessageError(f'virtual z: point.y is the run id (an integer), got {y!r}')
    return stamp, z, gradient, int(y)


def run_to_msg(run_id: int, **extra) -> String:
    """Build the simulator's run announcement: JSON ``{"run_id": ..., ...}`` in a String."""
    import json             # deferred for start-up: once per run
    return String(data=json.dumps({'run_id': int(run_id), **extra}))


def run_from_msg(msg: String) -> dict:
    """Read a run announcement; MessageError unless it holds an integer run id."""
    import json             # deferred for start-up: once per run
    try:
        data = json.loads(msg.data)
    except ValueError:
        raise MessageError('run announcement: not JSON') from None
    rid = data.get('run_id') if isinstance(data, dict) else None
    if isinstance(rid, bool) or not isinstance(rid, int) or not 0 < rid <= RUN_ID_MAX:
        raise MessageError(f'run announcement: run_id must be an integer in 1..{RUN_ID_MAX}, '
                           f'got {rid!r}')
    return data


def _point_stamped(data: bytes, what: str) -> tuple[int, str, tuple[float, float, float]]:
    """Read a serialized PointStamped: ``(stamp_ns, frame_id, (x, y, z))``; MessageError."""
    try:
        r = _CdrReader(data, what)
        stamp, frame = r.header()
        return stamp, frame, r.doubles(3)
    except _OtherEncoding:
        msg = _fallback(data, PointStamped, what)
        return (time_to_ns(msg.header.stamp), msg.header.frame_id,
                (msg.point.x, msg.point.y, msg.point.z))


def virtual_z_law_from_cdr(data: bytes, virtual_agent_id: int) -> tuple[int, float, bool]:
    """Return ``(stamp_ns, z, gradient)`` of a virtual-z message; raises MessageError."""
    what = 'virtual z'
    stamp, frame, (x, y, z) = _point_stamped(data, what)
    _expect_frame(frame, body_frame(virtual_agent_id), what)
    _finite((x, y, z), what)
    if z == 0.0:
        raise MessageError(f'{what}: z must be nonzero, got 0.0')
    if x not in (0.0, 1.0):
        raise MessageError(f'{what}: point.x is the law flag (0 or 1), got {x!r}')
    return stamp, float(z), x == 1.0


def virtual_z_from_cdr(data: bytes, virtual_agent_id: int) -> tuple[int, float]:
    """:func:`virtual_z_from_msg` for a serialized PointStamped; raises MessageError."""
    stamp, z, _ = virtual_z_law_from_cdr(data, virtual_agent_id)
    return stamp, z


# --- the world's loop report (real time) ------------------------------------------------------

def loop_report_to_cdr(agent_id: int, stamp_ns: int, delay_ns: int,
                       none_yet: bool = False) -> bytes:
    """
    Serialize the world's report of agent ``agent_id``'s loop at the state ``stamp_ns``.

    geometry_msgs/PointStamped (CDR), frame ``agent_<id>``: point.x is the loop delay [s] the
    world measured for the agent's command it integrated last (first integrated L steps
    after the step it answers: L dt; 0 when every command acts at the step after its
    measurement); point.y is 1.0 while none of the agent's commands has been integrated yet
    (point.x is then the whole run so far: the state lacks all of them), else 0.  The agent
    predicts its own motion over it (delay_compensation).
    """
    w = _CdrWriter()
    w.header(stamp_ns, body_frame(agent_id))
    w.doubles((int(delay_ns) * 1e-9, 1.0 if none_yet else 0.0, 0.0))
    return bytes(w.buf)


def loop_report_from_cdr(data: bytes, agent_id: int) -> tuple[int, int, bool]:
    """Return ``(stamp_ns, delay_ns, none_yet)`` of a loop report (above); MessageError."""
    what = f'loop report of agent {agent_id}'
    stamp, frame, (x, y, z) = _point_stamped(data, what)
    _expect_frame(frame, body_frame(agent_id), what)
    _finite((x, y, z), what)
    if y not in (0.0, 1.0):
        raise MessageError(f'{what}: point.y is the none-yet flag (0 or 1), got {y!r}')
    return stamp, int(round(x * _NS)), y == 1.0


# --- hybrid law: edge potentials and the switch ----------------------------------------------

def edge_potential_to_cdr(agent_id: int, value: float, stamp_ns: int) -> bytes:
    """
    Serialize agent ``agent_id``'s share of v at a step: PointStamped, point.x [m^4].

    The share is ``1/4 sum_j (|r_ij|^2 - d_ij^2)^2`` over the agent's three edges (frame
    ``agent_<id>``); the four shares sum to 2 v (every edge has two ends).
    """
    w = _CdrWriter()
    w.header(stamp_ns, body_frame(agent_id))
    w.doubles((float(value), 0.0, 0.0))
    return bytes(w.buf)


def edge_potential_from_cdr(data: bytes) -> tuple[int, int, float]:
    """Return ``(agent_id, stamp_ns, share)`` of an edge-potential message; MessageError."""
    what = 'edge potential'
    stamp, frame, (x, y, z) = _point_stamped(data, what)
    agent_id = parse_body_frame(frame)
    if agent_id is None:
        raise MessageError(f'{what}: frame_id {frame!r} is not an agent frame')
    _finite((x, y, z), what)
    if x < 0.0:
        raise MessageError(f'{what}: a potential is >= 0, got {x!r}')
    return agent_id, stamp, float(x)


# --- robot poses (pose_bridge input; the simulator's publish_poses output) -----------------

def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about the world z-axis."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (any norm > 0): the heading of the body x-axis in the plane."""
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def pose_to_cdr(frame_id: str, position: Sequence[float], yaw: float, stamp_ns: int) -> bytes:
    """Serialize a planar pose as geometry_msgs/PoseStamped (CDR): (x, y) [m], yaw [rad]."""
    w = _CdrWriter()
    w.header(stamp_ns, frame_id)
    w.doubles((float(position[0]), float(position[1]), 0.0) + yaw_to_quaternion(yaw))
    return bytes(w.buf)


def _planar_pose(frame: str, vals: Sequence[float], what: str) -> tuple[str, np.ndarray, float]:
    _finite(vals, what)
    qx, qy, qz, qw = vals[3:7]
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-12:
        raise MessageError(f'{what}: orientation is not a rotation (zero quaternion)')
    return frame, np.array(vals[:2], dtype=float), quaternion_to_yaw(qx, qy, qz, qw)


def pose_from_msg(msg: PoseStamped, what: str = 'pose') -> tuple[int, str, np.ndarray, float]:
    """Return ``(stamp_ns, frame_id, (x, y) [m], yaw [rad])``; raise :class:`MessageError`."""
    p, q = msg.pose.position, msg.pose.orientation
    frame, xy, yaw = _planar_pose(msg.header.frame_id, (p.x, p.y, p.z, q.x, q.y, q.z, q.w), what)
    return time_to_ns(msg.header.stamp), frame, xy, yaw


def pose_from_cdr(data: bytes, what: str = 'pose') -> tuple[int, str, np.ndarray, float]:
    """:func:`pose_from_msg` for a serialized PoseStamped; raises MessageError."""
    try:
        r = _CdrReader(data, what)
    except _OtherEncoding:
        return pose_from_msg(_fallback(data, PoseStamped, what), what)
    stamp, frame = r.header()
    frame, xy, yaw = _planar_pose(frame, r.doubles(7), what)
    return stamp, frame, xy, yaw
