"""
Recorder: every topic of one formation into a rosbag2 folder (MCAP storage).

Run as ``ros2 run k4_formation_sim recorder --ros-args --params-file FILE -p bag:=DIR`` (in a
formation namespace NS: add ``-r __ns:=/NS``); ``run_formation.sh --bag DIR`` starts it.

* Writes with ``rosbags`` (a maintained rosbag2 implementation): ``DIR/metadata.yaml`` and
  ``DIR/DIR.mcap``, rosbag2 format version 9 as Jazzy's ``ros2 bag`` writes them, so
  ``ros2 bag info`` / ``play`` and any MCAP tool read them.  Each message is stored as the
  serialized CDR it arrived in, stamped with its receive time on the node clock [ns].
* Topics: every agent's ``measurements``, ``cmd_vel`` and ``scenario``, ``formation/virtual_z``,
  ``formation/state``, ``formation/summary``, the clock, and the robots' ``pose`` topics when
  poses are published.  A topic gets its connection with its first message.
* Readiness: it latches ``formation/recorder_ready`` once every control topic and the
  summary have a publisher and every agent's scenario has arrived (discovery both ways); a
  simulator started with ``wait_for_recorder: true`` takes step 0 only after that, so in
  lockstep the bag holds every command and every virtual-z message of the run.  Readers keep
  up to 1000 samples per topic, so a busy recorder falls behind without losing any.
* Ends by itself (status 0) once the summary is in the bag and the run's last messages from
  the other publishers, which can arrive after it, are in too (lockstep: every agent's last
  command and the last z; at most 2 s); SIGINT / SIGTERM close the bag with what it has
  (status 1 if no summary came).  A folder that exists is refused (exit 2).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import struct
import sys
import time
from typing import Any

from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, TwistStamped
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.keys import read, RECORDER
from k4_formation_agent.params import declare_node_parameters, refuse_unknown_overrides
from k4_formation_agent.runtime import run_node
from k4_formation_msgs_py import qos, topics
import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String

__all__ = ['RecorderNode', 'main', 'read_bag_states']

#: Samples each reader keeps: the recorder may fall this far behind without a loss.
DEPTH = 1000
#: Longest wait [s] after the summary for the run's last messages from other publishers.
DRAIN = 2.0


def _stamp_of(data: bytes) -> int:
    """Header stamp [ns] of a serialized stamped message (CDR: encapsulation, sec, nanosec)."""
    if len(data) < 12:
        return -1
    sec, nsec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    return sec * 1_000_000_000 + nsec


#: The ROS distribution the bag's metadata names (rosbags writes its own name there).
ROS_DISTRO = 'jazzy'


def _stamp_distro(metadata: str) -> None:
    """Make ``metadata.yaml`` name the ROS distribution, as ``ros2 bag record`` writes it."""
    with open(metadata, encoding='utf-8') as fh:
        text = fh.read()
    fixed = text.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}')
    if fixed != text:
        tmp = f'{metadata}.tmp'
        with open(tmp, 'w', encoding='utf-8') as fh:
            fh.write(fixed)
        os.replace(tmp, metadata)


def _string_of(data: bytes) -> str:
    """Return the text of a serialized std_msgs/String."""
    return deserialize_message(bytes(data), String).data


def _deep(profile: QoSProfile) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                      reliability=profile.reliability, durability=profile.durability)


def _bag_qos(profile: QoSProfile):
    """Describe a QoS profile for rosbags (metadata ``offered_qos_profiles``)."""
    # deferred for start-up: rosbags is needed only once a bag is written or read
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    zero = QosTime(sec=0, nsec=0)
    rel = (QosReliability.RELIABLE if profile.reliability == ReliabilityPolicy.RELIABLE
           else QosReliability.BEST_EFFORT)
    dur = (QosDurability.TRANSIENT_LOCAL if profile.durability
           == DurabilityPolicy.TRANSIENT_LOCAL else QosDurability.VOLATILE)
    return Qos(history=QosHistory.KEEP_LAST, depth=profile.depth, reliability=rel,
               durability=dur, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


class RecorderNode(Node):
    """The recorder (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.RECORDER_NODE_NAME, **kwargs)
        values = declare_node_parameters(self, RECORDER)
        path, law, poses = (read(values, k) for k in ('bag', 'control_law', 'publish_poses'))
        refuse_unknown_overrides(self)
        if not path:
            raise ConfigError('bag: required, the new rosbag2 folder (-p bag:=DIR)')
        if os.path.exists(path):
            raise ConfigError(f'bag: {path!r} exists (rosbag2 writes a new folder)')
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise ConfigError(f'bag: no folder {parent!r} to create {path!r} in')
        from rosbags.rosbag2 import StoragePlugin, Writer     # deferred for start-up
        from rosbags.typesys import get_typestore, Stores     # deferred for start-up
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self.path = path
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._summary = False
        self._closed = False
        self._last_stamp: dict[str, int] = {}   # newest header stamp per cmd_vel / z topic
        self._scenarios: set[int] = set()
        cq, lq = qos.control_qos(), qos.latched_qos()
        wanted: list[tuple[str, type, QoSProfile, bool]] = []   # (topic, type, qos, required)
        for i in range(1, 5):
            wanted += [
                (topics.agent_topic(i, topics.MEASUREMENTS), PoseArray, cq, True),
                (topics.agent_topic(i, topics.CMD_VEL), TwistStamped, cq, True),
                (topics.agent_topic(i, topics.SCENARIO), String, lq, True),
                (topics.robot_topic(i, topics.POSE), PoseStamped, cq, poses)]
        wanted += [
            (topics.VIRTUAL_Z, PointStamped, qos.virtual_z_qos(),
             law in ('virtual', 'hybrid', 'lifted')),
            (topics.EDGE_POTENTIAL, PointStamped, qos.control_qos(), law in ('hybrid', 'lifted')),
            (topics.STATE, Float64MultiArray, qos.monitoring_qos(), True),
            (topics.SUMMARY, String, lq, True),
            (topics.CLOCK, ClockMsg, qos.clock_qos(), True)]
        self._required = []
        for name, msg_type, profile, required in wanted:
            entry: dict[str, Any] = {'name': name, 'type': msg_type, 'qos': profile}
            sub = self.create_subscription(
                msg_type, name, lambda data, e=entry: self._on_message(e, data),
                _deep(profile), raw=True)
            entry['topic'] = sub.topic_name          # fully qualified, remaps applied
            entry['agent'] = (int(name.split('/')[0][len('agent_'):])
                              if name.endswith(topics.SCENARIO) else None)
            if required:
                self._required.append(sub)
        self._ready = False
        self._ready_pub = self.create_publisher(String, topics.RECORDER_READY, lq)
        self._ready_timer = self.create_timer(0.05, self._check_ready)
        # created with the node (a timer created in a callback may never fire under the
        # EventsExecutor); idle until the summary is in
        self._want: dict[str, int] = {}
        self._drain_end = 0.0
        self.create_timer(0.02, self._check_drained)
        self.get_logger().info(f'recording into {path}')

    # --- FinishingNode protocol ------------------------------------------------------------

    def finished(self) -> bool:
        """Tell whether the bag is closed."""
        return self._closed

    def exit_code(self) -> int:
        """0 once the summary is in the bag, else 1."""
        return 0 if self._summary else 1

    def request_stop(self, reason: str) -> None:
        """Close the bag with what it has."""
        self.get_logger().info(f'{reason}: closing the bag')
        self.close()

    # --- recording -------------------------------------------------------------------------

    def _check_ready(self) -> None:
        if self._ready:
            return
        missing = [s.topic_name for s in self._required if s.get_publisher_count() < 1]
        if missing or len(self._scenarios) < 4:
            return
        self._ready = True
        self._ready_timer.cancel()
        self._ready_pub.publish(String(data=self.path))
        self.get_logger().info('every topic has a publisher: ready')

    def _on_message(self, entry: dict[str, Any], data: bytes) -> None:
        if self._closed:
            return
        topic = entry['topic']
        conn = self._connections.get(topic)
        if conn is None:
            msg_type = entry['type']
            type_name = f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'
            conn = self._writer.add_connection(topic, type_name, typestore=self._typestore,
                                               offered_qos_profiles=[_bag_qos(entry['qos'])])
            self._connections[topic] = conn
        self._writer.write(conn, self.get_clock().now().nanoseconds, bytes(data))
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if entry['agent'] is not None:
            self._scenarios.add(entry['agent'])
        if entry['name'].endswith(topics.CMD_VEL) or entry['name'] == topics.VIRTUAL_Z:
            self._last_stamp[topic] = max(self._last_stamp.get(topic, -1), _stamp_of(data))
        if entry['name'] == topics.SUMMARY and not self._summary:
            self._summary = True
            self._drain(data)

    def _drain(self, data: bytes) -> None:
        """
        After the summary, wait (at most DRAIN s) for the messages still in flight.

        Other publishers' last messages can arrive after the simulator's summary.  In lockstep
        the run's last command of every agent (stamp (N-1) dt) and z(N) are waited for; in
        real time a short quiet period.  Then the bag is closed.
        """
        self._want = {}
        try:
            s = json.loads(_string_of(data))
            steps, dt_ns = int(s['steps']), int(round(float(s['dt']) * 1e9))
            if s.get('mode') == 'lockstep' and steps > 0:
                for i in range(1, 5):
                    self._want[self.resolve_topic_name(topics.agent_topic(i, topics.CMD_VEL))] \
                        = (steps - 1) * dt_ns
                if s.get('control_law') == 'virtual':
                    self._want[self.resolve_topic_name(topics.VIRTUAL_Z)] = steps * dt_ns
        except (ValueError, KeyError, TypeError):
            pass
        self._drain_end = time.monotonic() + (DRAIN if self._want else 0.3)
        self.get_logger().info('summary recorded: closing the bag once in-flight messages are in')

    def _check_drained(self) -> None:
        if not self._summary or self._closed:
            return
        missing = [t for t, stamp in self._want.items()
                   if self._last_stamp.get(t, -1) < stamp]
        if missing and time.monotonic() < self._drain_end:
            return
        if missing:
            self.get_logger().warning('closing without the last message on ' + ', '.join(missing))
        self.close()

    def close(self) -> None:
        """Write metadata.yaml and close the storage (once)."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        _stamp_distro(os.path.join(self.path, 'metadata.yaml'))
        total = sum(self.counts.values())
        self.get_logger().info(f'bag {self.path}: {total} messages on {len(self.counts)} '
                               'topics')

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def read_bag_states(path: str):
    """
    Read a bag's ``formation/state`` messages back as trajectory rows ``(n, 22)``.

    Rows are in :data:`k4_formation_sim.recording.COLUMNS` order (step, t, points, z, errors,
    headings, law), one per step (a repeated step keeps its first message), sorted by step;
    states of 22 values (recorded before the law was) get a law of NaN.
    """
    from rosbags.highlevel import AnyReader     # deferred for start-up: only plot_run reads bags

    rows: dict[int, np.ndarray] = {}
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith('/' + topics.STATE)]
        if not conns:
            raise ValueError(f'no {topics.STATE} topic in the bag {path!r}')
        for conn, _, raw in reader.messages(connections=conns):
            d = np.asarray(reader.deserialize(raw, conn.msgtype).data, dtype=float)
            if d.size < 22:
                raise ValueError(f'state message of {d.size} values, expected 22')
            law = d[22:23] if d.size >= 23 else [np.nan]
            rows.setdefault(int(d[0]), np.concatenate([d[:17], d[18:22], law]))
    return np.array([rows[k] for k in sorted(rows)])


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run k4_formation_sim recorder``."""
    return run_node(RecorderNode, 'recorder', args)


if __name__ == '__main__':
    sys.exit(main())
