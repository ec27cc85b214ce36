"""
What the simulator publishes for each step (rclpy).

In this order: the simulated time on ``/clock``, then each agent's measurements (or, with
``publish_poses``, each robot's pose for a pose bridge) through the simulated link faults
(:mod:`.faults`: noise, loss, delay; the virtual agent first, it has the longest chain), then
the ground truth on ``formation/state`` and the RViz markers.  ``/clock``, the ground truth
and the markers are published only when someone listens; the markers at most
``marker_rate`` times per wall second.  At the end, the summary (latched), whose delivery is
waited for (at most ``SUMMARY_ACK_S``): a reliable sample lost on the way is re-sent only
while its publisher lives.
"""

from __future__ import annotations

import time

from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
from k4_formation_msgs_py.markers import formation_markers
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from .faults import LinkFaults

__all__ = ['SUMMARY_ACK_S', 'StepOutputs']

#: Longest wait [s, wall] at the end for the summary's subscribers to acknowledge it.
SUMMARY_ACK_S = 2.0


class StepOutputs:
    """
    The simulator's per-step publishers.

    :param node: the simulator node (the publishers are its own).
    :param cfg: the run's scenario (``core.settings.Scenario``).
    :param world: the world (:mod:`.worlds`): measurements, poses, headings.
    :param run: the run (:class:`.run.Run`): step, z, distance errors, law.
    :param marker_rate: RViz markers per wall second; 0: none.
    :param steady: the node's steady clock (the delayed-release timer runs on it).
    :param stats: real time: the loop's statistics (:class:`.loop.LoopStats`), which take
        each measurement's age; None in lockstep.
    """

    def __init__(self, node: Node, cfg, world, run, marker_rate: float, steady,
                 stats=None) -> None:
        self._world, self._run, self._dt = world, run, cfg.sim.dt
        self._dt_ns = conv.dt_to_ns(cfg.sim.dt)
        self._virtual = cfg.spec.virtual_index
        self._marker_size = 0.05 * cfg.spec.scale
        self.marker_rate = marker_rate
        self.poses = cfg.sim.publish_poses
        cq = qos.control_qos()
        #: The robots' poses for a pose bridge (publish_poses), or the agents' measurements.
        self.measurement_pubs = [
            node.create_publisher(PoseStamped, topics.robot_topic(i, topics.POSE), cq,
                                  qos_overriding_options=qos.overridable())
            if self.poses else
            node.create_publisher(PoseArray, topics.agent_topic(i, topics.MEASUREMENTS), cq,
                                  qos_overriding_options=qos.overridable())
            for i in range(1, 5)]
        self.stats = stats
        #: Real time: the world's report of each agent's loop (see conversions).  None behind a
        #: pose bridge: that is the path of real robots, where no world reports the loop (the
        #: agents take the configured ``loop_delay``).
        self.loop_pubs = [] if cfg.sim.lockstep or self.poses else [
            node.create_publisher(PointStamped, topics.agent_topic(i, topics.LOOP), cq)
            for i in range(1, 5)]
        self.clock_pub = node.create_publisher(ClockMsg, topics.CLOCK, qos.clock_qos())
        self._clock_msg = ClockMsg()
        self.state_pub = node.create_publisher(Float64MultiArray, topics.STATE,
                                               qos.monitoring_qos())
        self._state_msg = None
        self.marker_pub = node.create_publisher(MarkerArray, topics.MARKERS,
                                                qos.monitoring_qos())
        self._t_markers = 0.0
        self.summary_pub = node.create_publisher(String, topics.SUMMARY, qos.latched_qos())
        # The control loop publishes serialized messages (see conversions).
        self.faults = LinkFaults(cfg.sim.seed, cfg.sim.measurement_noise * cfg.spec.scale,
                                 cfg.sim.measurement_drop, cfg.sim.measurement_delay,
                                 cfg.sim.measurement_jitter)
        if cfg.sim.measurement_delay > 0:
            node.create_timer(0.001, self._release_delayed, clock=steady)
        v = self._virtual if self._virtual is not None else 3
        self._order = [v] + [i for i in range(4) if i != v]

    def step(self, measurements: bool = True,
             loop: list[tuple[int, int, bool]] = ()) -> None:
        """
        Publish the current step; ``measurements`` False: everything but them (a hold).

        ``loop``: real time, ``(agent index, delay [ns], none yet)`` of each agent whose
        command the step integrated (or that has none integrated yet): its loop report goes
        out before its measurements (on the robot's own link, not through the measurement
        faults), so it is there when they arrive; none behind a pose bridge.
        """
        stamp = self._run.step * self._dt_ns
        if self.clock_pub.get_subscription_count() > 0:
            conv.set_time(self._clock_msg.clock, stamp)      # /clock first: then the step
            self.clock_pub.publish(self._clock_msg)
        for i, delay, none_yet in (loop if self.loop_pubs else ()):
            self.loop_pubs[i].publish(conv.loop_report_to_cdr(i + 1, stamp, delay, none_yet))
        if not measurements:
            pass
        elif self.poses:
            self._poses(stamp)
        else:
            rel = self.faults.noisy(self._world.all_measurements())
            now = time.monotonic()
            for i, release in self.faults.deliveries(self._order, now):
                msg = conv.measurements_to_cdr(i + 1, rel[i], stamp)
                if release is None:
                    self.measurement_pubs[i].publish(msg)
                    if self.stats is not None:
                        self.stats.measurement_age(i + 1, time.monotonic() - now)
                else:
                    self.faults.hold(release, i, msg, now)
        self.state()
        self.markers()

    def state(self) -> None:
        """Publish the ground truth of the current step (monitoring only: skip if unheard)."""
        if self.state_pub.get_subscription_count() > 0:
            run, world = self._run, self._world
            self._state_msg = conv.state_to_msg(conv.State(
                run.step, run.step * self._dt, world.p, run.z, run.errors, world.headings,
                run.law_code()), self._state_msg)
            self.state_pub.publish(self._state_msg)

    def summary(self, text: str) -> None:
        """Publish the run's summary, JSON ``text`` (latched)."""
        self.summary_pub.publish(conv.summary_to_msg(text))

    def summary_unacknowledged(self) -> str | None:
        """Wait (bounded) for the summary's acknowledgements; return a warning if one lacks."""
        readers = self.summary_pub.get_subscription_count()
        if readers and not self.summary_pub.wait_for_all_acked(Duration(seconds=SUMMARY_ACK_S)):
            return f'summary not acknowledged by its {readers} subscriber(s) within ' \
                   f'{SUMMARY_ACK_S:g} s'
        return None

    def _poses(self, stamp: int) -> None:
        """Publish every robot's pose (centre and heading, world frame) for a pose bridge."""
        robots = self.faults.noisy(self._world.robots)
        headings = self._world.headings
        for i, _ in self.faults.deliveries(self._order, time.monotonic()):
            self.measurement_pubs[i].publish(conv.pose_to_cdr(topics.WORLD_FRAME, robots[i],
                                                              float(headings[i]), stamp))

    def markers(self, force: bool = False) -> None:
        """Publish the RViz view, throttled to ``marker_rate``, only when someone listens."""
        if self.marker_rate <= 0 or self.marker_pub.get_subscription_count() == 0:
            return
        now = time.monotonic()
        if not force and now - self._t_markers < 1.0 / self.marker_rate:
            return
        self._t_markers = now
        run = self._run
        self.marker_pub.publish(formation_markers(
            self._world.p, run.errors, run.z, self._virtual, run.step * self._dt_ns,
            self._marker_size))

    def _release_delayed(self) -> None:
        """Publish the delayed measurements that are due (real-time delay simulation)."""
        for i, msg, born in self.faults.due(time.monotonic()):
            self.measurement_pubs[i].publish(msg)
            if self.stats is not None:
                self.stats.measurement_age(i + 1, time.monotonic() - born)
