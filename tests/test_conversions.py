"""The contract package: round trips, and malformed messages rejected with a reason."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import Pose
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import topics


def test_topic_names_follow_the_namespaces():
    assert topics.measurements_topic(2) == '/agent_2/measurements'
    assert topics.cmd_vel_topic(4) == '/agent_4/cmd_vel'
    assert topics.measurements_topic(2, 'lab/f1/') == '/lab/f1/agent_2/measurements'
    assert topics.resolve('/', topics.VIRTUAL_Z) == '/formation/virtual_z'
    assert topics.resolve('/f2', topics.VIRTUAL_Z) == '/f2/formation/virtual_z'
    assert topics.agent_namespace(3, '/f2') == '/f2/agent_3'
    assert topics.formation_of_agent('/agent_3', 3) == '/'
    assert topics.formation_of_agent('/lab/f1/agent_3', 3) == '/lab/f1'
    assert topics.formation_of_agent('/lab/agent_1', 3) is None
    assert topics.formation_of_agent('/xagent_3', 3) is None
    assert topics.parse_body_frame(topics.body_frame(3)) == 3
    assert topics.parse_body_frame('world') is None
    with pytest.raises(ValueError, match='agent_id'):
        topics.agent_namespace(5)


def test_measurements_round_trip():
    rel = np.array([[1.5, -2.0], [0.25, 3.0], [-4.0, 0.125]])
    stamp = 1234 * 10_000_000
    msg = conv.measurements_to_msg(3, rel, stamp)
    assert msg.header.frame_id == 'agent_3'
    got_stamp, got = conv.measurements_from_msg(msg, 3)
    assert got_stamp == stamp
    np.testing.assert_array_equal(got, rel)


@pytest.mark.parametrize('mutate,reason', [
    (lambda m: m.poses.pop(), 'expected 3'),
    (lambda m: m.poses.append(Pose()), 'expected 3'),
    (lambda m: setattr(m.poses[1].position, 'x', math.nan), 'non-finite'),
    (lambda m: setattr(m.poses[0].position, 'y', math.inf), 'non-finite'),
    (lambda m: setattr(m.header, 'frame_id', 'world'), "frame_id 'world'"),
    (lambda m: setattr(m.header, 'frame_id', 'agent_2'), 'expected'),
])
def test_malformed_measurements_rejected(mutate, reason):
    msg = conv.measurements_to_msg(1, np.ones((3, 2)), 0)
    mutate(msg)
    with pytest.raises(conv.MessageError, match=reason):
        conv.measurements_from_msg(msg, 1)


def test_command_round_trip_and_rejections():
    msg = conv.command_to_msg(2, np.array([0.5, -0.25]), 42)
    assert conv.command_from_msg(msg, 2)[0] == 42
    np.testing.assert_array_equal(conv.command_from_msg(msg, 2)[1], [0.5, -0.25])
    with pytest.raises(conv.MessageError, match='frame_id'):
        conv.command_from_msg(msg, 1)
    msg.twist.linear.x = math.nan
    with pytest.raises(conv.MessageError, match='non-finite'):
        conv.command_from_msg(msg, 2)
    msg = conv.command_to_msg(2, np.zeros(2), 0)
    msg.twist.angular.z = 1.0
    with pytest.raises(conv.MessageError, match='only linear'):
        conv.command_from_msg(msg, 2)


def test_virtual_z_round_trip_and_rejections():
    msg = conv.virtual_z_to_msg(4, -0.75, 7)
    assert conv.virtual_z_from_msg(msg, 4) == (7, -0.75)
    with pytest.raises(conv.MessageError, match='frame_id'):
        conv.virtual_z_from_msg(msg, 1)
    msg.point.z = math.inf
    with pytest.raises(conv.MessageError, match='non-finite'):
        conv.virtual_z_from_msg(msg, 4)
    msg.point.z = 0.0
    with pytest.raises(conv.MessageError, match='nonzero'):
        conv.virtual_z_from_msg(msg, 4)


def test_state_round_trip_and_size_check():
    p = np.arange(8.0).reshape(4, 2)
    err = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    th = np.array([0.1, 0.2, -3.0, 1.5])
    msg = conv.state_to_msg(conv.State(17, 0.17, p, 0.9, err, th))
    assert msg.layout.dim[0].label.split(',') == list(conv.STATE_FIELDS)
    back = conv.state_from_msg(msg)
    assert back.step == 17 and back.virtual_z == 0.9
    np.testing.assert_array_equal(back.positions, p)
    np.testing.assert_array_equal(back.distance_errors, err)
    np.testing.assert_array_equal(back.headings, th)
    assert msg.data[conv.STATE_FIELDS.index('max_abs_error')] == pytest.approx(0.6)
    no_headings = conv.state_from_msg(conv.state_to_msg(conv.State(1, 0.01, p, 0.9, err)))
    np.testing.assert_array_equal(no_headings.headings, np.zeros(4))
    msg.data = msg.data[:-1]
    with pytest.raises(conv.MessageError, match='values'):
        conv.state_from_msg(msg)


def test_stamps_are_exact_integers_of_steps():
    dt_ns = conv.dt_to_ns(0.01)
    assert dt_ns == 10_000_000
    for step in (0, 1, 999, 123456789):
        t = conv.ns_to_time(step * dt_ns)
        assert conv.time_to_ns(t) // dt_ns == step and conv.time_to_ns(t) % dt_ns == 0
    with pytest.raises(ValueError, match='dt'):
        conv.dt_to_ns(1e-12)


# --- the serialized (CDR) fast path used by the control loop ------------------------------

CDR_CASES = [
    ('measurements', lambda a, s: conv.measurements_to_msg(a, np.arange(6.0).reshape(3, 2) - 2.5,
                                                           s),
     conv.measurements_to_cdr, conv.measurements_from_msg, conv.measurements_from_cdr,
     lambda a, s: (a, np.arange(6.0).reshape(3, 2) - 2.5, s)),
    ('command', lambda a, s: conv.command_to_msg(a, np.array([0.5, -1.25]), s),
     conv.command_to_cdr, conv.command_from_msg, conv.command_from_cdr,
     lambda a, s: (a, np.array([0.5, -1.25]), s)),
    ('virtual_z', lambda a, s: conv.virtual_z_to_msg(a, -0.875, s),
     conv.virtual_z_to_cdr, conv.virtual_z_from_msg, conv.virtual_z_from_cdr,
     lambda a, s: (a, -0.875, s)),
]


@pytest.mark.parametrize('case', CDR_CASES, ids=[c[0] for c in CDR_CASES])
@pytest.mark.parametrize('agent,stamp', [(1, 0), (4, 1_234_567_890_123), (3, 10_000_000)])
def test_cdr_encoding_equals_rclpy_serialization_both_ways(case, agent, stamp):
    from rclpy.serialization import deserialize_message, serialize_message
    _, to_msg, to_cdr, from_msg, from_cdr, args = case
    msg = to_msg(agent, stamp)
    # ours -> rclpy's decoder
    back = deserialize_message(to_cdr(*args(agent, stamp)), type(msg))
    a, b = from_msg(back, agent), from_msg(msg, agent)
    assert a[0] == b[0] == stamp
    np.testing.assert_array_equal(a[1], b[1])
    # rclpy's encoder -> ours
    c = from_cdr(serialize_message(msg), agent)
    assert c[0] == stamp
    np.testing.assert_array_equal(c[1], b[1])


def test_malformed_serialized_messages_are_rejected_with_a_reason():
    from rclpy.serialization import serialize_message
    good = conv.measurements_to_cdr(1, np.ones((3, 2)), 5)
    for data, agent, reason in ((good[:-9], 1, 'truncated'), (b'', 1, 'truncated'),
                                (b'\x07' * 40, 1, 'undecodable'),
                                (good, 2, "frame_id 'agent_1', expected 'agent_2'")):
        with pytest.raises(conv.MessageError, match=reason):
            conv.measurements_from_cdr(data, agent)
    nan = conv.measurements_to_msg(1, np.ones((3, 2)), 5)
    nan.poses[2].position.y = math.nan
    with pytest.raises(conv.MessageError, match='non-finite'):
        conv.measurements_from_cdr(serialize_message(nan), 1)
    short = conv.measurements_to_msg(1, np.ones((3, 2)), 5)
    short.poses = short.poses[:2]
    with pytest.raises(conv.MessageError, match='2 poses'):
        conv.measurements_from_cdr(serialize_message(short), 1)
    spin = conv.command_to_msg(2, np.zeros(2), 0)
    spin.twist.angular.z = 1.0
    with pytest.raises(conv.MessageError, match='only linear'):
        conv.command_from_cdr(serialize_message(spin), 2)
    with pytest.raises(conv.MessageError, match='nonzero'):
        conv.virtual_z_from_cdr(conv.virtual_z_to_cdr(4, 0.0, 0), 4)


def _xcdr2_le(header_stamp_ns: int, frame: str, doubles) -> bytes:
    """A final struct {Header; doubles...} in plain XCDR2 (8-byte values aligned to 4)."""
    import struct
    f = frame.encode() + b'\x00'
    body = struct.pack('<iII', header_stamp_ns // 10**9, header_stamp_ns % 10**9, len(f)) + f
    body += b'\x00' * ((-len(body)) % 4)
    body += struct.pack(f'<{len(doubles)}d', *doubles)
    return b'\x00\x07\x00\x00' + body


def test_other_encodings_fall_back_to_rclpy_serialization():
    # XCDR2 (another RMW's choice) is not the fast path's format: decoded by rclpy instead
    stamp = 3 * 10**9 + 5
    data = _xcdr2_le(stamp, 'agent_4', (0.0, 0.0, 1.25))
    assert data[4:8] != conv.virtual_z_to_cdr(4, 1.25, stamp)[4:8] or len(data) != len(
        conv.virtual_z_to_cdr(4, 1.25, stamp))
    assert conv.virtual_z_from_cdr(data, 4) == (stamp, 1.25)
    cmd = _xcdr2_le(stamp, 'agent_2', (0.5, -0.25, 0.0, 0.0, 0.0, 0.0))
    got_stamp, v = conv.command_from_cdr(cmd, 2)
    assert got_stamp == stamp and v.tolist() == [0.5, -0.25]
    # the fallback still validates: wrong frame, bad value
    with pytest.raises(conv.MessageError, match='expected .agent_3.'):
        conv.command_from_cdr(cmd, 3)
    with pytest.raises(conv.MessageError, match='nonzero'):
        conv.virtual_z_from_cdr(_xcdr2_le(stamp, 'agent_4', (0.0, 0.0, 0.0)), 4)
