"""
Simulator node: the world (kinematic or MuJoCo), hidden headings, the agents' measurements.

Run as ``ros2 run k4_formation_sim simulator --ros-args --params-file config/paper_example.yaml``
(in a formation namespace NS: add ``-r __ns:=/NS``; every name below is then under NS).

* Publishes each agent's measurements (neighbours relative to it, rotated into its frame) on
  ``agent_<i>/measurements``, the ground truth on ``formation/state`` (monitoring only) and
  the simulated time of every step on ``/clock`` (``rosgraph_msgs/Clock``).
* Each run has an identity: a random ``run_id`` latched on ``formation/run``.  Before step 0
  it waits for the four agents on the graph and for the scenario each one publishes, with
  this ``run_id`` (:mod:`.startup`); a scenario that differs from its own (distances, law,
  dt, gains...) ends the run with exit status 2 and one line naming the first key that
  differs.  z messages of another run are ignored (``other_run_messages`` in the summary).
  In real time the world stands at step 0 until every agent has answered it.
* Time: stamps and ``/clock`` are simulated time (``step * dt``); command staleness
  (``command_timeout``) is measured on the node clock (simulated time with ``use_sim_time``);
  wall-time durations (``wall_timeout``, start-up wait, re-send, real-time tick rate) use a
  steady clock, so nothing waits on a clock that only this node drives.
* ``publish_poses: true``: publishes each robot's pose on ``robot_<i>/pose``
  (``geometry_msgs/PoseStamped``, world frame) instead of the measurements, for
  ``pose_bridge`` to turn into measurements as it would from motion capture.
* ``wait_for_recorder: true``: step 0 also waits for the recorder's ready message.
* Intruders (``foreign_publishers``: named; ``hold``: the formation held still): :mod:`.intruders`.
* When a step is integrated and when the run stops: :mod:`.run` (the node is its ROS side).
* Stops at convergence (``convergence_tolerance``), ``max_steps``, divergence, ``wall_timeout``
  or SIGINT/SIGTERM, then publishes the summary on ``/formation/summary`` (latched, delivery
  awaited), writes it to ``summary_file`` (JSON) and the trajectory to ``trajectory_file``
  (CSV), and exits with status 0 if converged, 1 if not, 2 on a bad configuration.
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from geometry_msgs.msg import PointStamped, TwistStamped
from k4_formation_agent.core.checks import check_scenario, scenario_warnings
from k4_formation_agent.core.keys import read, SIMULATOR
from k4_formation_agent.core.report import format_summary, write_json
from k4_formation_agent.core.scenario import scenario_of
from k4_formation_agent.core.settings import live_value, read_scenario
from k4_formation_agent.params import (declare_node_parameters, live_parameters,
                                       refuse_unknown_overrides)
from k4_formation_agent.runtime import RealtimePriority, RejectLog, run_node
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from .intruders import IntruderHold
from .loop import CommandDelay, loop_reports, LoopStats, REPORT_EVERY, TickSchedule
from .outputs import StepOutputs
from .recording import Trajectory
from .run import HeldCommands, LockstepGate, Run, StopRules
from .startup import FirstAnswers, StartGate
from .video import open_video
from .worlds import make_world

__all__ = ['SimulatorNode', 'main']


class SimulatorNode(Node):
    """The simulator (see the module docstring)."""

    def __init__(self, keep_trajectory: bool = False, own_process: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(topics.SIM_NODE_NAME, **kwargs)
        values = declare_node_parameters(self, SIMULATOR)
        cfg = check_scenario(read_scenario(values, strict=False))
        self.summary_file = read(values, 'summary_file')
        self.trajectory_file = read(values, 'trajectory_file')
        self.wall_timeout = read(values, 'wall_timeout')
        self.progress_period = read(values, 'progress_period')
        self.resend_period = read(values, 'resend_period')
        self.start_timeout = read(values, 'start_timeout')
        self._start_limit = min((t for t in (self.start_timeout, self.wall_timeout) if t > 0),
                                default=0.0)
        self.command_timeout = cfg.sim.command_timeout
        # wall-time durations: a steady clock, never the (possibly simulated) node clock
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        for warning in scenario_warnings(cfg):     # StabilityError past dt*gain*lambda_max 2
            self.get_logger().warning(warning)
        self.spec, self.sim = cfg.spec, cfg.sim
        self.world = make_world(cfg)
        self.video = open_video(self.world, cfg, read(values, 'video_file'),
                                self.get_logger().warning)
        # the rows go to the file as they come; none are kept unless an embedding program
        # asks (SimulatorNode(keep_trajectory=True): the in-process tests)
        self.trajectory = Trajectory(self.trajectory_file or None, keep=keep_trajectory)
        self.run = Run(cfg, self.world, self.trajectory,
                       StopRules(cfg.sim.convergence_tolerance, cfg.sim.max_steps,
                                 self.wall_timeout, cfg.spec.scale), self._log)
        self._unicycle = cfg.spec.unicycle
        self.wait_for_recorder = read(values, 'wait_for_recorder')
        self._virtual = cfg.spec.virtual_index
        self._dt_ns = conv.dt_to_ns(cfg.sim.dt)
        self._rejections = RejectLog(self.get_logger())
        self.resends = 0                 # lockstep: steps re-sent after resend_period idle
        self.summary: dict[str, Any] | None = None
        self._exit_code, self._started = 1, False
        self._t_create = time.monotonic()
        self._t_start = self._t_progress = self._t_activity = 0.0
        # when a step is integrated (lockstep gate or real-time hold and ticks), when it stops
        self._gate = LockstepGate(self._dt_ns, self._virtual is not None)
        self._held = HeldCommands(self.command_timeout, self._log, self._dt_ns)
        self._first = FirstAnswers(self._held, self.resend_period, self._start_limit,
                                   self._publish_step, lambda note: self._finish(False, note))
        self._held_within: tuple[int, ...] = ()   # held agents last said to stop convergence
        self.ticks = TickSchedule(cfg.sim.rate_hz)
        self._z_latest: tuple[float, bool] | None = None     # real time: z and the law flag
        # real time: the commands' simulated delay, what the loop was, the world's reports
        self._cmd_delay = (CommandDelay(cfg.sim.seed, cfg.sim.command_delay,
                                        cfg.sim.command_jitter)
                           if not cfg.sim.lockstep and cfg.sim.command_delay > 0 else None)
        self.loop_stats = None if cfg.sim.lockstep else LoopStats()
        self._loop_reports: list[tuple[int, int, bool]] = []
        self.run_id = conv.new_run_id()
        self.other_run_messages = 0       # z messages of another run (ignored)
        cq = qos.control_qos()
        self._publish_poses = cfg.sim.publish_poses
        # /clock, measurements or poses (through the link faults), ground truth, markers
        self.out = StepOutputs(self, cfg, self.world, self.run, read(values, 'marker_rate'),
                               self._steady, self.loop_stats)
        self._cmd_subs = [
            self.create_subscription(TwistStamped, topics.agent_topic(i, topics.CMD_VEL),
                                     lambda m, i=i: self._on_command(i, m), qos.reader(cq),
                                     raw=True,
                                     qos_overriding_options=qos.overridable())
            for i in range(1, 5)]
        self._z_sub = None
        if self._virtual is not None:
            self._z_sub = self.create_subscription(PointStamped, topics.VIRTUAL_Z, self._on_z,
                                                   qos.reader(qos.virtual_z_qos()), raw=True,
                                                   qos_overriding_options=qos.overridable())
        self.start_gate = StartGate(
            self, scenario_of(cfg.spec, cfg.sim.dt, cfg.sim.lockstep, cfg.sim.initial_virtual_z),
            self.run_id,
            (self.out.measurement_pubs, self._cmd_subs, self._z_sub, self.out.state_pub,
             self.out.clock_pub, self.out.summary_pub),
            self._publish_poses, self.wait_for_recorder,
            lambda note: self._finish(False, note, code=2), self._reject)
        # intruders: publishers that are not the formation's own (foreign_publishers)
        self.intruders = IntruderHold(
            self, read(values, 'foreign_publishers') == 'hold',
            None if self._virtual is None else self._virtual + 1, cfg.spec.switching,
            self._publish_poses, self._cmd_subs, self._z_sub, self._drop_collected,
            lambda: self.sim.lockstep and self._publish_step())   # lockstep: the held step
        self.foreign = self.intruders.watch
        self.create_timer(0.1, lambda: self.intruders.poll(time.monotonic(), self._running()),
                          clock=self._steady)
        self._run_pub = self.create_publisher(String, topics.RUN, qos.latched_qos())
        self._run_pub.publish(conv.run_to_msg(self.run_id))
        self._wait_timer = self.create_timer(0.02, self._wait_for_agents, clock=self._steady)
        # The loop's timer idles from here until step 0: one created inside another timer's
        # callback sometimes never fired under the EventsExecutor (a run stopped after step 0)
        own_loop = own_process and not self.sim.lockstep   # real time, its own process: FIFO
        self.priority = RealtimePriority(cfg.sim.realtime_priority if own_loop else 0,
                                         self.get_logger().info)
        if not self.sim.lockstep:
            self._tick_timer = self.create_timer(1.0 / self.sim.rate_hz, self._tick,
                                                 clock=self._steady)
        elif self.resend_period > 0:
            self.create_timer(min(self.resend_period, 0.1), self._watchdog, clock=self._steady)
        live_parameters(self, self._validate_live, self._apply_live)
        refuse_unknown_overrides(self)
        mode = 'lockstep' if self.sim.lockstep else f'real time at {self.sim.rate_hz:g} Hz'
        self.get_logger().info(
            f'simulator: run {self.run_id}, law={self.spec.law.value} dt={self.sim.dt:g} '
            f'mode={mode}; waiting for the four agents')

    def _validate_live(self, changes: dict[str, Any]) -> float | None:
        if 'command_timeout' in changes:
            return live_value(SIMULATOR, 'command_timeout', changes['command_timeout'])
        return None

    def _apply_live(self, command_timeout: float | None) -> None:
        if command_timeout is not None:
            self.command_timeout = self._held.timeout = command_timeout
            self.get_logger().info(f'command_timeout set to {command_timeout:g} s')

    # --- FinishingNode protocol ------------------------------------------------------------

    def finished(self) -> bool:
        """Tell whether the summary is out."""
        return self.summary is not None

    def exit_code(self) -> int:
        """0 converged, 1 not, 2 the agents run another scenario."""
        return self._exit_code

    def request_stop(self, reason: str) -> None:
        """Stop now (signal): keep everything computed so far in the summary."""
        if self.summary is None:
            self._finish(False, f'interrupted by {reason}')

    # --- start-up --------------------------------------------------------------------------

    def missing_agents(self) -> list[str]:
        """
        List what step 0 still waits for: the graph, the scenarios, then the intruders.

        ``hold``: until the control topics carry only the formation's own endpoints; ``warn``:
        until every endpoint is named (or its grace is over), an intruder named before step 0.
        """
        return self.start_gate.missing() or self.intruders.before_step_0(time.monotonic())

    @property
    def holding(self) -> bool:
        """Tell whether ``foreign_publishers: hold`` holds the formation still now."""
        return self.intruders.holding

    def _running(self) -> bool:
        return self._started and self.summary is None

    def _wait_for_agents(self) -> None:
        if self.summary is not None:
            self._wait_timer.cancel()
            return
        now = time.monotonic()
        missing = self.missing_agents()
        if missing:
            limit = self._start_limit or math.inf
            if now - self._t_create > limit:
                self._wait_timer.cancel()
                self._finish(False, f'agents not up after {limit:g} s: ' + ', '.join(missing))
            return
        self._wait_timer.cancel()
        self._started = True
        self._t_start = self._t_progress = self._t_activity = now
        self.get_logger().info(f'all agents up after {now - self._t_create:.2f} s; step 0')
        self._judge_and_publish()

    def _drop_collected(self) -> None:
        """Drop the answers and commands that may rest on an intruder's (a hold began)."""
        self._gate.forget_commands()
        self._held.forget()

    # --- subscriptions ---------------------------------------------------------------------

    def _reject(self, err: conv.MessageError) -> None:
        self._rejections(err)

    @property
    def rejected(self) -> int:
        """Messages ignored so far (malformed, wrong frame, ...)."""
        return self._rejections.count

    def _on_command(self, agent_id: int, data: bytes) -> None:
        try:
            stamp, v = conv.command_from_cdr(data, agent_id, self._unicycle)
        except conv.MessageError as err:
            self._reject(err)
            return
        if not self._running() or not self.intruders.admits_command(agent_id, True):
            return
        if self.sim.lockstep:
            if self._gate.command(agent_id, stamp, v, self.step):
                self.intruders.second_answer(agent_id, self.step)
                return
            self._try_advance()
        elif self._cmd_delay is not None:
            self._cmd_delay.hold(agent_id, stamp, v, time.monotonic())   # the robot's side
        else:
            self._held.command(agent_id, stamp, v, self.get_clock().now().nanoseconds,
                               self.step, time.monotonic())

    def _on_z(self, data: bytes) -> None:
        try:
            stamp, z, gradient, run = conv.virtual_z_run_from_cdr(data, self._virtual + 1)
        except conv.MessageError as err:
            self._reject(err)
            return
        if run != self.run_id:
            self.other_run_messages += 1      # an earlier run's (latched), or not yet joined
            return
        if gradient and not self.spec.switching:
            self._reject(conv.MessageError('virtual z: a law switch, but this formation runs '
                                           f'the {self.spec.law.value} law'))
            return
        if not self.intruders.admits_z(self._running()):
            return
        if self.sim.lockstep:
            self._gate.z(stamp, (z, gradient), self.step)
            self._try_advance()
        else:
            self._z_latest = (z, gradient)

    # --- stepping --------------------------------------------------------------------------

    @property
    def step(self) -> int:
        """Return the current step k."""
        return self.run.step

    @property
    def z(self) -> float:
        """Return the virtual coordinate held for the current step [m]."""
        return self.run.z

    def _try_advance(self) -> None:
        if self.summary is not None or self.holding:
            return
        ready = self._gate.take(self.step)
        if ready is None:
            return
        v, z = ready
        if z is not None:
            self.run.take_z(*z, self.step + 1)
        self._advance(v)

    def _log(self, level: str, text: str) -> None:
        # one call site per severity: rclpy refuses two severities from one call site
        if level == 'warning':
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _tick(self) -> None:
        if not self._started or self.summary is not None:
            return                       # idle until step 0, and after the end
        now = time.monotonic()
        now_ns = self.get_clock().now().nanoseconds                   # staleness: node clock
        if self._cmd_delay is not None:
            for agent_id, stamp, cmd, arrival in self._cmd_delay.due(now):
                self._held.command(agent_id, stamp, cmd, now_ns, self.step, arrival)
        if self._first.waiting and self._first.poll(now, self._t_start):
            return                       # step 0 waits for every agent's first answer
        self.ticks.tick(now)
        v = self._held.velocities(now_ns, self.step)
        self._loop_reports = loop_reports(self._held, self.step, self._dt_ns, self.loop_stats,
                                          now, REPORT_EVERY)
        if self.holding:
            v = np.zeros_like(v)
        if self._virtual is not None and self._z_latest is not None:
            self.run.take_z(*self._z_latest, self.step + 1)
        self._advance(v)

    def _advance(self, v: np.ndarray) -> None:
        """Integrate one step with body-frame velocities ``v`` (4, 2), then publish or stop."""
        diverged = self.run.integrate(v)
        if self.video is not None:
            self.video.step(self.step)
        self._t_activity = time.monotonic()
        if diverged:
            if not self.sim.lockstep and self._held.max_lag > 0:
                diverged += (f'; or the agents answered late: commands up to '
                             f'{self._held.max_lag} step(s) late arrived (real time '
                             'tolerates a lag of d steps only while dt*gain*lambda_max < '
                             '2 sin(pi/(2(2d+1))): lower gain, docs/robustness.md)')
            self._finish(False, diverged)
            return
        self._judge_and_publish()

    def _judge_and_publish(self) -> None:
        """End the run at the current step or publish it; then book it (the agents computing)."""
        verdict = self._verdict()
        if verdict is None:
            self._publish_step()
        self.run.book()
        if verdict is not None:
            self._finish(*verdict)

    def _verdict(self) -> tuple[bool, str] | None:
        """Record the current step's errors; return ``(converged, note)`` if the run ends."""
        max_err = self.run.record()
        now = time.monotonic()
        if self.progress_period > 0 and now - self._t_progress >= self.progress_period:
            self._t_progress = now
            self.get_logger().info(self.run.progress_line(max_err))
        held = () if self.sim.lockstep else self._held.held()
        if held != self._held_within and (self.run.stop.within(max_err) or not held):
            if held:
                names = ', '.join(map(str, held))
                self.get_logger().warning(
                    f'max|e|={max_err:.3e} m is within tolerance, but agent(s) {names} held '
                    'still (no fresh command): the run goes on until they command again')
            self._held_within = held
        return self.run.stop.verdict(self.step, max_err, now - self._t_start,
                                     self.run.deadlock, held)

    def _publish_step(self) -> None:
        self.out.step(measurements=not self.holding,    # hold: no measurements
                      loop=self._loop_reports)

    def _watchdog(self) -> None:
        """Lockstep: re-send a step nobody answered; end a stalled run at wall_timeout."""
        if self.summary is not None or not self._started:
            return
        now = time.monotonic()
        if self.wall_timeout > 0 and now - self._t_start > self.wall_timeout:
            self._finish(False, f'wall_timeout {self.wall_timeout:g} s reached '
                                f'(stalled at step {self.step}: waiting for agents)')
        elif now - self._t_activity > self.resend_period:
            self._t_activity = now
            self.resends += 1            # a lost message, or an agent that is not there
            self._publish_step()

    # --- the end ---------------------------------------------------------------------------

    def _finish(self, converged: bool, note: str, code: int | None = None) -> None:
        self.start_gate.closed = True
        wall = time.monotonic() - (self._t_start or self._t_create)
        extra = {} if self.sim.lockstep else {
            **self.ticks.summary(wall), **self._held.lag_summary(),
            'loop': self.loop_stats.summary(self.spec.delay_compensation),
            'realtime_priority': self.priority.applied}
        self.priority.leave()                # the summary and the files: normal scheduling
        extra.update(delay_compensation=self.spec.delay_compensation,
                     loop_delay_steps=self.spec.loop_delay_steps)
        self.summary = self.run.summary(
            converged, wall, note=note, run_id=self.run_id,
            other_run_messages=self.other_run_messages, rejected_messages=self.rejected,
            foreign_publishers=list(self.foreign.seen),
            conflicting_answers=self.intruders.conflicting_answers,
            foreign_hold_s=self.intruders.held_s(time.monotonic()),
            dropped_measurements=self.out.faults.dropped,
            resends=self.resends + self._first.resends, **extra)
        self._exit_code = code if code is not None else (0 if converged else 1)
        if self._started:
            self.out.state()                 # the final step too: recorders see the whole run
        self.out.markers(force=True)
        self.out.summary(json.dumps(self.summary))
        if self.summary_file:
            write_json(self.summary_file, self.summary)
        self.trajectory.close()
        if self.video is not None:
            self.video.close()
            self.get_logger().info(f'video: {self.video.frames} frames in {self.video.path}')
        if unheard := self.out.summary_unacknowledged():
            self.get_logger().warning(unheard)
        if self._exit_code == 2:
            self.get_logger().error(note)        # one line: a configuration problem
            return
        log = self.get_logger().info if converged else self.get_logger().warning
        log(format_summary(self.summary))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run k4_formation_sim simulator``."""
    return run_node(lambda: SimulatorNode(own_process=True), 'simulator', args)


if __name__ == '__main__':
    sys.exit(main())
