"""
Pose bridge: four robots' world poses in, each agent's local measurements out.

Run as ``ros2 run k4_formation_agent pose_bridge --ros-args --params-file FILE`` (in a
formation namespace NS: add ``-r __ns:=/NS``).  It is the simulator's measurement side for
real sensing, with the same contract, so the agents run unchanged:

* inputs: four ``geometry_msgs/PoseStamped`` topics, all in one world frame, given by
  ``pose_topics`` (default ``robot_<i>/pose`` in the bridge's namespace); any motion-capture
  topics can be used directly, e.g. ``['/vrpn_mocap/r1/pose', ...]``.  The reader is best
  effort (it matches reliable and best-effort publishers alike);
* outputs: ``agent_<i>/measurements`` (``geometry_msgs/PoseArray``, frame ``agent_<i>``): the
  three neighbours' controlled points relative to agent i, rotated into its body frame (the
  pose's yaw), in ascending neighbour order.  For ``kinematics: unicycle`` the controlled
  points are the hand points ``p + hand_offset (cos yaw, sin yaw)``;
* timing: one measurement set per *round*, as soon as every robot has a new pose since the
  last round, stamped with the newest pose stamp of the round.  A round is published only if
  every pose arrived within ``pose_timeout`` [s, node clock]; otherwise nothing is published
  (and a warning names the stale robot), so the agents' watchdogs (``input_timeout``) hold
  them still;
* a pose in another frame than the others, or with a non-finite value or a zero quaternion,
  is logged and ignored (counted in ``rejected``);
* it latches what it uses (``kinematics``, ``hand_offset``) on
  ``formation/pose_bridge_scenario``; a simulator with ``publish_poses`` checks it against
  its own before step 0 (a mismatch ends the run: exit 2, one line).
"""

from __future__ import annotations

import json
import sys
from typing import Any

from geometry_msgs.msg import PoseArray, PoseStamped
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from .core.keys import BRIDGE, node_keys
from .core.scenario import bridge_scenario
from .core.settings import BridgeSettings, read_bridge
from .core.world import body_measurements, controlled_points
from .params import declare_node_parameters, refuse_unknown_overrides
from .runtime import RejectLog, run_node

__all__ = ['BRIDGE_KEYS', 'PoseBridgeNode', 'main']

#: The keys the bridge reads (the key table's ``nodes``).
BRIDGE_KEYS = node_keys(BRIDGE)


class PoseBridgeNode(Node):
    """The pose bridge (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.BRIDGE_NODE_NAME, **kwargs)
        self.settings: BridgeSettings = read_bridge(declare_node_parameters(self, BRIDGE))
        refuse_unknown_overrides(self)
        names = self.settings.pose_topics or tuple(
            topics.robot_topic(i, topics.POSE) for i in range(1, 5))
        self._rejections = RejectLog(self.get_logger(), 'pose')
        self.rounds = 0
        self.held_back = 0
        self._frame: str | None = None
        self._pose: list[tuple[int, np.ndarray, float, int] | None] = [None] * 4
        self._fresh = [False] * 4             # a new pose since the last round
        self._stale_warned = [False] * 4
        cq = qos.control_qos()
        self._meas_pubs = [
            self.create_publisher(PoseArray, topics.agent_topic(i, topics.MEASUREMENTS), cq,
                                  qos_overriding_options=qos.overridable())
            for i in range(1, 5)]
        self._subs = [
            self.create_subscription(PoseStamped, name, lambda m, i=i: self._on_pose(i, m),
                                     qos.reader(qos.pose_qos()), raw=True,
                                     qos_overriding_options=qos.overridable())
            for i, name in enumerate(names)]
        self.pose_topics = [s.topic_name for s in self._subs]
        self.create_timer(0.1, self._watch, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._scenario_pub = self.create_publisher(String, topics.BRIDGE_SCENARIO,
                                                   qos.latched_qos())
        self._scenario_pub.publish(String(data=json.dumps(bridge_scenario(
            self.settings.kinematics.value, self.settings.hand_offset))))
        self.get_logger().info(
            f'pose bridge: kinematics={self.settings.kinematics.value} poses from '
            + ', '.join(self.pose_topics))

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _reject(self, text: str) -> None:
        self._rejections(text)

    @property
    def rejected(self) -> int:
        """Poses ignored so far."""
        return self._rejections.count

    def _on_pose(self, index: int, data: bytes) -> None:
        what = f'pose of robot {index + 1} ({self.pose_topics[index]})'
        try:
            stamp, frame, xy, yaw = conv.pose_from_cdr(data, what)
        except conv.MessageError as err:
            self._reject(str(err))
            return
        if self._frame is None:
            self._frame = frame
        elif frame != self._frame:
            self._reject(f'{what}: frame_id {frame!r}, the other poses are in {self._frame!r}')
            return
        self._pose[index] = (stamp, xy, yaw, self._now_ns())
        self._fresh[index] = True
        if all(self._fresh):
            self._round()

    def _stale(self) -> list[int]:
        """Robots whose latest pose arrived longer ago than pose_timeout (or never)."""
        now = self._now_ns()
        limit = self.settings.pose_timeout * 1e9
        return [i for i, p in enumerate(self._pose) if p is None or now - p[3] > limit]

    def _round(self) -> None:
        self._fresh = [False] * 4
        stale = self._stale()
        if stale:
            self.held_back += 1
            self._warn_stale(stale)
            return
        poses = [p for p in self._pose if p is not None]
        robots = np.array([p[1] for p in poses])
        yaws = np.array([p[2] for p in poses])
        s = self.settings
        rel = body_measurements(controlled_points(robots, yaws, s.kinematics, s.hand_offset),
                                yaws)
        stamp = max(p[0] for p in poses)
        for i in range(4):
            self._meas_pubs[i].publish(conv.measurements_to_cdr(i + 1, rel[i], stamp))
        self.rounds += 1

    def _warn_stale(self, stale: list[int]) -> None:
        for i in stale:
            if not self._stale_warned[i]:
                self._stale_warned[i] = True
                self.get_logger().warning(
                    f'pose of robot {i + 1} ({self.pose_topics[i]}) older than '
                    f'{self.settings.pose_timeout:g} s: no measurements until it is fresh')

    def _watch(self) -> None:
        """Name stale poses once (when some were seen), and note when they recover."""
        if all(p is None for p in self._pose):
            return
        stale = self._stale()
        self._warn_stale(stale)
        for i in range(4):
            if self._stale_warned[i] and i not in stale:
                self._stale_warned[i] = False
                self.get_logger().info(f'pose of robot {i + 1} is fresh again')


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run k4_formation_agent pose_bridge``."""
    return run_node(PoseBridgeNode, 'pose_bridge', args)


if __name__ == '__main__':
    sys.exit(main())
