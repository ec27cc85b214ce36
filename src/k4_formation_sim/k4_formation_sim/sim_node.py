"""
Simulator node: world state, hidden headings, single-integrator or unicycle kinematics.

Run as ``ros2 run k4_formation_sim simulator --ros-args --params-file config/paper_example.yaml``
(in a formation namespace NS: add ``-r __ns:=/NS``; every name below is then under NS).

* Publishes each agent's measurements (neighbours relative to it, rotated into its frame) on
  ``agent_<i>/measurements``, the ground truth on ``formation/state`` (monitoring only) and
  the simulated time of every step on ``/clock`` (``rosgraph_msgs/Clock``).
* Before step 0 it waits for the four agents on the graph and for the scenario each one
  publishes; a scenario that differs from its own (distances, law, dt, gains...) ends the run
  with exit status 2 and one line naming the first key that differs.
* Time: stamps and ``/clock`` are simulated time (``step * dt``); command staleness
  (``command_timeout``) is measured on the node clock (simulated time with ``use_sim_time``);
  wall-time durations (``wall_timeout``, start-up wait, re-send, real-time tick rate) use a
  steady clock, so nothing waits on a clock that only this node drives.
* Integrates ``p_i += dt * R(theta_i) * v_i`` with the agents' body-frame commands
  (``kinematics: unicycle``: ``x += dt v cos theta``, ``y += dt v sin theta``,
  ``theta += dt omega``, with the measurements taken of the hand points).
* ``publish_poses: true``: publishes each robot's pose on ``robot_<i>/pose``
  (``geometry_msgs/PoseStamped``, world frame) instead of the measurements, for
  ``pose_bridge`` to turn into measurements as it would from motion capture.
* ``wait_for_recorder: true``: step 0 also waits for the recorder's ready message.
* ``lockstep: true``: step k is integrated only when all four commands answering step k (and the
  virtual agent's z(k+1)) have arrived, so the run is deterministic and equals the centralised
  model.  Measurements are re-sent when nothing arrives for ``resend_period`` seconds.
* ``lockstep: false``: a wall-clock timer at ``rate_hz`` integrates with the last command held;
  a command older than ``command_timeout`` counts as zero velocity.
* Stops at convergence (``convergence_tolerance``), ``max_steps``, divergence, ``wall_timeout``
  or SIGINT/SIGTERM, then publishes the summary on ``/formation/summary`` (latched), writes it
  to ``summary_file`` (JSON) and the trajectory to ``trajectory_file`` (CSV), and exits with
  status 0 if converged, 1 if not, 2 on a bad configuration.
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, TwistStamped
from k4_formation_agent.core.config import (ConfigError, first_difference, KNOWN_KEYS, live_value,
                                            parse, scenario_of)
from k4_formation_agent.core.model import hybrid_summary, scenario_warnings
from k4_formation_agent.core.report import format_summary, make_summary, write_json
from k4_formation_agent.core.world import World
from k4_formation_agent.params import (declare, declare_formation_parameters, live_parameters,
                                       refuse_unknown_overrides)
from k4_formation_agent.runtime import RejectLog, run_node
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
from k4_formation_msgs_py.markers import formation_markers
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from .recording import Trajectory

__all__ = ['SimulatorNode', 'main']


class SimulatorNode(Node):
    """The simulator (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.SIM_NODE_NAME, **kwargs)
        cfg = parse(declare_formation_parameters(self, KNOWN_KEYS, live=('command_timeout',)),
                    strict=False)
        self.summary_file = str(declare(self, 'summary_file', ''))
        self.trajectory_file = str(declare(self, 'trajectory_file', ''))
        self.wall_timeout = self._nonneg('wall_timeout', 0.0)
        self.progress_period = self._nonneg('progress_period', 1.0)
        self.resend_period = self._nonneg('resend_period', 0.5)
        self.start_timeout = self._nonneg('start_timeout', 30.0)
        self.marker_rate = self._nonneg('marker_rate', 20.0)
        self.command_timeout = cfg.sim.command_timeout
        # wall-time durations: a steady clock, never the (possibly simulated) node clock
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # raises StabilityError past dt*gain*lambda_max = 2
        for warning in scenario_warnings(cfg):
            self.get_logger().warning(warning)
        self.spec = cfg.spec
        self.sim = cfg.sim
        self.world = World(cfg.sim.initial_positions, cfg.sim.headings, cfg.spec.d2,
                           cfg.spec.kinematics, cfg.spec.hand_offset)
        self._unicycle = cfg.spec.unicycle
        self.wait_for_recorder = bool(declare(self, 'wait_for_recorder', False))
        self._recorder_ready = False
        self._virtual = cfg.spec.virtual_index
        self._dt_ns = conv.dt_to_ns(cfg.sim.dt)
        self.step = 0
        self.z = cfg.sim.initial_virtual_z if self._virtual is not None else 0.0
        self.trajectory = Trajectory()
        self._gradient_phase = False          # hybrid: the gradient law is in force
        self.switched_at_step: int | None = None
        self._rejections = RejectLog(self.get_logger())
        self.resends = 0                 # lockstep: steps re-sent after resend_period idle
        self.summary: dict[str, Any] | None = None
        self._exit_code = 1
        self._started = False
        self._t_create = time.monotonic()
        self._t_start = 0.0
        self._t_progress = 0.0
        self._t_activity = 0.0
        # real-time mode: how late each tick ran against the ideal schedule [s]
        self.tick_lateness: list[float] = []
        # lockstep: commands answering the current step; real time: (stamp, v, wall time)
        self._cmds: dict[int, np.ndarray] = {}
        self._held: dict[int, tuple[int, np.ndarray, float]] = {}
        self._fresh = [False] * 4         # real time: whose command is currently fresh
        self._went_silent = [False] * 4
        self._never_warned = [False] * 4
        self._z_by_stamp: dict[int, tuple[float, bool]] = {}   # z and the law flag
        self._z_latest: tuple[float, bool] | None = None
        self._scenario = scenario_of(cfg.spec, cfg.sim.dt, cfg.sim.lockstep,
                                     cfg.sim.initial_virtual_z)
        self._agent_scenarios: dict[int, dict[str, Any]] = {}

        cq = qos.control_qos()
        # The robots' poses for a pose bridge (publish_poses), or the agents' measurements.
        self._publish_poses = cfg.sim.publish_poses
        self._meas_pubs = [
            self.create_publisher(PoseStamped, topics.robot_topic(i, topics.POSE), cq,
                                  qos_overriding_options=qos.overridable())
            if self._publish_poses else
            self.create_publisher(PoseArray, topics.agent_topic(i, topics.MEASUREMENTS), cq,
                                  qos_overriding_options=qos.overridable())
            for i in range(1, 5)]
        if self.wait_for_recorder:
            self.create_subscription(String, topics.RECORDER_READY, self._on_recorder_ready,
                                     qos.latched_qos())
        self._cmd_subs = [
            self.create_subscription(TwistStamped, topics.agent_topic(i, topics.CMD_VEL),
                                     lambda m, i=i: self._on_command(i, m), qos.reader(cq),
                                     raw=True,
                                     qos_overriding_options=qos.overridable())
            for i in range(1, 5)]
        for i in range(1, 5):
            self.create_subscription(String, topics.agent_topic(i, topics.SCENARIO),
                                     lambda m, i=i: self._on_scenario(i, m), qos.latched_qos())
        self._z_sub = None
        if self._virtual is not None:
            self._z_sub = self.create_subscription(PointStamped, topics.VIRTUAL_Z, self._on_z,
                                                   qos.reader(qos.virtual_z_qos()), raw=True,
                                                   qos_overriding_options=qos.overridable())
        self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.clock_qos())
        self._clock_msg = ClockMsg()
        self._state_pub = self.create_publisher(Float64MultiArray, topics.STATE,
                                                qos.monitoring_qos())
        # The control loop publishes and takes serialized messages (see conversions).
        # simulated faults on the measurement links (seeded: runs are repeatable)
        self._rng = np.random.default_rng(cfg.sim.seed)
        self._noise = cfg.sim.measurement_noise * cfg.spec.scale      # sigma [m]
        self._delayed: list[tuple[float, int, bytes]] = []            # (release, agent, msg)
        self.dropped = 0
        if cfg.sim.measurement_delay > 0:
            self.create_timer(0.001, self._release_delayed, clock=self._steady)
        # The virtual agent first: it has the longest chain (z for the others, then its command).
        v = self._virtual if self._virtual is not None else 3
        self._publish_order = [v] + [i for i in range(4) if i != v]
        self._state_msg = None
        self._err = self.world.errors()
        self._summary_pub = self.create_publisher(String, topics.SUMMARY, qos.latched_qos())
        self._marker_pub = self.create_publisher(MarkerArray, topics.MARKERS,
                                                 qos.monitoring_qos())
        self._t_markers = 0.0
        self._wait_timer = self.create_timer(0.02, self._wait_for_agents, clock=self._steady)
        # The loop's timer is created here, with the node, and idles until step 0: a timer
        # created inside another timer's callback sometimes never fired under the
        # EventsExecutor (a real-time run then stopped after step 0; seen in full test runs).
        if not self.sim.lockstep:
            self._tick_timer = self.create_timer(1.0 / self.sim.rate_hz, self._tick,
                                                 clock=self._steady)
        elif self.resend_period > 0:
            self.create_timer(min(self.resend_period, 0.1), self._watchdog, clock=self._steady)
        live_parameters(self, self._validate_live, self._apply_live)
        refuse_unknown_overrides(self)
        mode = 'lockstep' if self.sim.lockstep else f'real time at {self.sim.rate_hz:g} Hz'
        self.get_logger().info(
            f'simulator: law={self.spec.law.value} dt={self.sim.dt:g} mode={mode}; '
            'waiting for the four agents')

    def _nonneg(self, name: str, default: float) -> float:
        v = declare(self, name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
            raise ConfigError(f'{name}: must be a number >= 0, got {v!r}')
        return float(v)

    def _validate_live(self, changes: dict[str, Any]) -> float | None:
        if 'command_timeout' in changes:
            return live_value('command_timeout', changes['command_timeout'])
        return None

    def _apply_live(self, command_timeout: float | None) -> None:
        if command_timeout is not None:
            self.command_timeout = command_timeout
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
        """List what the simulator still waits for before step 0 (graph, scenarios)."""
        missing = []
        if self.wait_for_recorder and not (
                self._recorder_ready and self._state_pub.get_subscription_count() > 0
                and self._clock_pub.get_subscription_count() > 0
                and all(p.get_subscription_count() > 1 for p in self._meas_pubs)):
            missing.append('recorder')
        for i in range(4):
            if self._meas_pubs[i].get_subscription_count() < 1:
                missing.append(f'robot {i + 1} pose subscriber (pose_bridge)'
                               if self._publish_poses else
                               f'agent {i + 1} measurements subscriber')
            if self._cmd_subs[i].get_publisher_count() < 1:
                missing.append(f'agent {i + 1} cmd_vel publisher')
        if self._z_sub is not None and self._z_sub.get_publisher_count() < 1:
            missing.append('virtual z publisher')
        for i in range(1, 5):
            if i not in self._agent_scenarios:
                missing.append(f'agent {i} scenario')
        return missing

    def _on_recorder_ready(self, msg: String) -> None:
        if not self._recorder_ready:
            self._recorder_ready = True
            self.get_logger().info('recorder ready')

    def _on_scenario(self, agent_id: int, msg: String) -> None:
        """Check an agent's scenario (latched): it must be the simulator's own."""
        if self.summary is not None:
            return
        try:
            theirs = json.loads(msg.data)
            if not isinstance(theirs, dict):
                raise ValueError
        except ValueError:
            self._reject(conv.MessageError(f'scenario of agent {agent_id}: not a JSON object'))
            return
        diff = first_difference(self._scenario, theirs)
        if diff is not None:
            key, mine, other = diff
            self._finish(False, f'scenario mismatch: agent {agent_id} runs {key} = {other!r}, '
                                f'the simulator {key} = {mine!r} (start every node with the '
                                'same params file)', code=2)
            return
        self._agent_scenarios[agent_id] = theirs

    def _wait_for_agents(self) -> None:
        if self.summary is not None:
            self._wait_timer.cancel()
            return
        now = time.monotonic()
        missing = self.missing_agents()
        if missing:
            waited = now - self._t_create
            limit = min(t for t in (self.start_timeout, self.wall_timeout, math.inf) if t > 0)
            if waited > limit:
                self._wait_timer.cancel()
                self._finish(False, f'agents not up after {limit:g} s: ' + ', '.join(missing))
            return
        self._wait_timer.cancel()
        self._started = True
        self._t_start = self._t_progress = self._t_activity = now
        self.get_logger().info(f'all agents up after {now - self._t_create:.2f} s; step 0')
        if self._converged_or_done():
            return
        self._publish_step()
        self._next_tick = now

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
        if not self._started or self.summary is not None:
            return
        if self.sim.lockstep:
            if stamp == self.step * self._dt_ns:
                self._cmds[agent_id] = v
                self._try_advance()
        else:
            self._held[agent_id] = (stamp, v, self.get_clock().now().nanoseconds)

    def _on_z(self, data: bytes) -> None:
        try:
            stamp, z, gradient = conv.virtual_z_law_from_cdr(data, self._virtual + 1)
        except conv.MessageError as err:
            self._reject(err)
            return
        if gradient and not self.spec.hybrid:
            self._reject(conv.MessageError('virtual z: a law switch, but this formation runs '
                                           f'the {self.spec.law.value} law'))
            return
        if self.sim.lockstep:
            if stamp > self.step * self._dt_ns:
                self._z_by_stamp[stamp] = (z, gradient)
                self._try_advance()
        else:
            self._z_latest = (z, gradient)

    # --- stepping --------------------------------------------------------------------------

    def _try_advance(self) -> None:
        if len(self._cmds) < 4 or self.summary is not None:
            return
        next_stamp = (self.step + 1) * self._dt_ns
        if self._virtual is not None and next_stamp not in self._z_by_stamp:
            return
        v = np.array([self._cmds[i] for i in range(1, 5)])
        self._cmds.clear()
        if self._virtual is not None:
            self._take_z(*self._z_by_stamp.pop(next_stamp), self.step + 1)
            self._z_by_stamp = {t: z for t, z in self._z_by_stamp.items() if t > next_stamp}
        self._advance(v)

    def _take_z(self, z: float, gradient: bool, step: int) -> None:
        """Hold z (and the hybrid law's flag) for ``step``; note the switch once."""
        self.z = z
        if gradient and not self._gradient_phase:
            self._gradient_phase = True
            self.switched_at_step = step
            self.get_logger().info(f'hybrid: the gradient law from step {step}')

    def _tick(self) -> None:
        if not self._started:
            return                       # idle until step 0
        now = time.monotonic()
        if not self.tick_lateness:
            self._next_tick = now        # the schedule is anchored at the first tick
        self.tick_lateness.append(now - self._next_tick)
        self._next_tick += 1.0 / self.sim.rate_hz
        if self.summary is not None:
            return
        v = np.zeros((4, 2))
        clock_now = self.get_clock().now().nanoseconds   # staleness: the node clock
        for i in range(1, 5):
            held = self._held.get(i)
            fresh = held is not None and (clock_now - held[2]) * 1e-9 <= self.command_timeout
            if fresh:
                v[i - 1] = held[1]
            if fresh != self._fresh[i - 1] and held is not None:
                self._fresh[i - 1] = fresh
                if not fresh:
                    self._went_silent[i - 1] = True
                    self.get_logger().warning(
                        f'agent {i} silent for {self.command_timeout:g} s: '
                        'holding it still until it returns')
                elif self._went_silent[i - 1]:
                    self.get_logger().info(f'agent {i} is commanding again')
            if held is None and not self._never_warned[i - 1] and now - self._t_start > 1.0:
                self._never_warned[i - 1] = True
                self.get_logger().warning(f'agent {i} has not sent a command 1 s into the run '
                                          '(it is held still)')
        if self._virtual is not None and self._z_latest is not None:
            self._take_z(*self._z_latest, self.step + 1)
        self._advance(v)

    def _advance(self, v: np.ndarray) -> None:
        """Integrate one step with body-frame velocities ``v`` (4, 2), then publish or stop."""
        self.world.step(v, self.sim.dt)
        self.step += 1
        self._t_activity = time.monotonic()
        if not (self.world.is_finite()
                and np.max(np.abs(self.world.p)) <= 1e6 * self.spec.scale):
            self._finish(False, f'integration diverged at step {self.step}: reduce dt '
                                f'(dt*gain*lambda_max must stay well below 2)')
            return
        if self._converged_or_done():
            return
        self._publish_step()

    def _converged_or_done(self) -> bool:
        err = self._err = self.world.errors()
        self.trajectory.append(self.step, self.step * self.sim.dt, self.world.p, self.z, err,
                               self.world.headings, self._law_code())
        max_err = float(np.max(np.abs(err)))
        now = time.monotonic()
        if self.progress_period > 0 and now - self._t_progress >= self.progress_period:
            self._t_progress = now
            self.get_logger().info(
                f'step {self.step} t={self.step * self.sim.dt:.2f} s '
                f'max|e|={max_err:.3e} m z={self.z:.5f}')
        tol = self.sim.convergence_tolerance
        if tol > 0 and max_err <= tol:
            self._finish(True, f'max |distance error| <= {tol:g} m')
            return True
        if self.step >= self.sim.max_steps:
            self._finish(False, f'max_steps {self.sim.max_steps} reached')
            return True
        if self.wall_timeout > 0 and now - self._t_start > self.wall_timeout:
            self._finish(False, f'wall_timeout {self.wall_timeout:g} s reached')
            return True
        return False

    def _publish_step(self) -> None:
        stamp = self.step * self._dt_ns
        if self._clock_pub.get_subscription_count() > 0:
            conv.set_time(self._clock_msg.clock, stamp)      # /clock first: then the step
            self._clock_pub.publish(self._clock_msg)
        sim = self.sim
        if self._publish_poses:
            self._publish_pose_step(stamp)
            rel = None
        else:
            rel = self.world.all_measurements()
            if self._noise > 0:
                rel = rel + self._rng.normal(0.0, self._noise, rel.shape)
        for i in self._publish_order if rel is not None else ():
            if sim.measurement_drop > 0 and self._rng.random() < sim.measurement_drop:
                self.dropped += 1
                continue
            if sim.measurement_delay > 0:
                lag = sim.measurement_delay + self._rng.uniform(-sim.measurement_jitter,
                                                                sim.measurement_jitter)
                self._delayed.append((time.monotonic() + lag, i,
                                      conv.measurements_to_cdr(i + 1, rel[i], stamp)))
                continue
            self._meas_pubs[i].publish(conv.measurements_to_cdr(i + 1, rel[i], stamp))
        self._publish_state()
        self._publish_markers(stamp)

    def _law_code(self) -> float:
        """Return the law in force at the current step: 0 virtual, 1 gradient."""
        return 1.0 if self._virtual is None or self._gradient_phase else 0.0

    def _publish_state(self) -> None:
        """Publish the ground truth of the current step (monitoring only: skip if unheard)."""
        if self._state_pub.get_subscription_count() > 0:
            self._state_msg = conv.state_to_msg(conv.State(
                self.step, self.step * self.sim.dt, self.world.p, self.z, self._err,
                self.world.headings, self._law_code()), self._state_msg)
            self._state_pub.publish(self._state_msg)

    def _publish_pose_step(self, stamp: int) -> None:
        """Publish every robot's pose (centre and heading, world frame) for a pose bridge."""
        robots, headings = self.world.robots, self.world.headings
        if self._noise > 0:
            robots = robots + self._rng.normal(0.0, self._noise, robots.shape)
        for i in self._publish_order:
            if self.sim.measurement_drop > 0 and self._rng.random() < self.sim.measurement_drop:
                self.dropped += 1
                continue
            self._meas_pubs[i].publish(conv.pose_to_cdr(topics.WORLD_FRAME, robots[i],
                                                        float(headings[i]), stamp))

    def _publish_markers(self, stamp: int, force: bool = False) -> None:
        """Publish the RViz view, throttled to ``marker_rate``, only when someone listens."""
        if self.marker_rate <= 0 or self._marker_pub.get_subscription_count() == 0:
            return
        now = time.monotonic()
        if not force and now - self._t_markers < 1.0 / self.marker_rate:
            return
        self._t_markers = now
        self._marker_pub.publish(formation_markers(
            self.world.p, self._err, self.z, self._virtual, stamp, 0.05 * self.spec.scale))

    def _release_delayed(self) -> None:
        """Publish the delayed measurements that are due (real-time delay simulation)."""
        if not self._delayed:
            return
        now = time.monotonic()
        due = [d for d in self._delayed if d[0] <= now]
        if due:
            self._delayed = [d for d in self._delayed if d[0] > now]
            for _, i, msg in sorted(due, key=lambda d: d[0]):
                self._meas_pubs[i].publish(msg)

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
        wall = time.monotonic() - (self._t_start or self._t_create)
        extra: dict[str, Any] = {}
        if not self.sim.lockstep and self.tick_lateness:
            late = np.array(self.tick_lateness)
            extra = {'rate_hz': self.sim.rate_hz,
                     'achieved_rate_hz': len(late) / wall if wall > 0 else 0.0,
                     'tick_lateness_p50_ms': float(np.percentile(late, 50) * 1e3),
                     'tick_lateness_p99_ms': float(np.percentile(late, 99) * 1e3)}
            # lateness is against the schedule anchored at the first tick: a tick the timer
            # skips (it runs late past a whole period) adds one period to every later one
            period = 1.0 / self.sim.rate_hz
            extra['ticks_behind_schedule'] = int(round(late[-1] / period))
            minute = int(60 * self.sim.rate_hz)
            if len(late) >= 2 * minute:   # long runs: does the loop get later as it runs?
                gaps = period + np.diff(late)            # wall time between ticks [s]
                extra.update(
                    tick_lateness_first_minute_p99_ms=float(np.percentile(late[:minute], 99)
                                                            * 1e3),
                    tick_lateness_last_minute_p99_ms=float(np.percentile(late[-minute:], 99)
                                                           * 1e3),
                    tick_interval_first_minute_p99_ms=float(np.percentile(gaps[:minute], 99)
                                                            * 1e3),
                    tick_interval_last_minute_p99_ms=float(np.percentile(gaps[-minute:], 99)
                                                           * 1e3))
        self.summary = make_summary(
            self.spec, self.world.p, self.z, self.step, self.sim.dt, converged, wall,
            headings=self.world.headings, robot_positions=self.world.robots,
            mode='lockstep' if self.sim.lockstep else 'realtime', note=note,
            rejected_messages=self.rejected, dropped_measurements=self.dropped,
            resends=self.resends,
            model='distributed (5 processes or nodes)',
            **extra, **hybrid_summary(self.spec, self.switched_at_step))
        self._exit_code = code if code is not None else (0 if converged else 1)
        if self._started:
            self._publish_state()            # the final step too: recorders see the whole run
        self._publish_markers(self.step * self._dt_ns, force=True)
        text = json.dumps(self.summary)
        self._summary_pub.publish(conv.summary_to_msg(text))
        if self.summary_file:
            write_json(self.summary_file, self.summary)
        if self.trajectory_file:
            self.trajectory.write(self.trajectory_file)
        if self._exit_code == 2:
            self.get_logger().error(note)        # one line: a configuration problem
            return
        log = self.get_logger().info if converged else self.get_logger().warning
        log(format_summary(self.summary))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run k4_formation_sim simulator``."""
    return run_node(SimulatorNode, 'simulator', args)


if __name__ == '__main__':
    sys.exit(main())
