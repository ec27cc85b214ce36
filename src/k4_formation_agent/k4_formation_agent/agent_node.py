"""
Agent node: one process per agent, local measurements in, body-frame velocity out.

Run as ``ros2 run k4_formation_agent agent --ros-args -r __ns:=/agent_1 -p agent_id:=1
--params-file config/paper_example.yaml`` (formation namespace NS: ``-r __ns:=/NS/agent_1``).

The agent knows nothing of world coordinates or of its own heading.  It subscribes to its own
``measurements`` (neighbours relative to itself, in its own frame) and, unless it is the
virtual agent, to ``NS/formation/virtual_z``; it publishes ``cmd_vel`` (body frame), stamped
with the step it answers, and (latched) the ``scenario`` it runs.  In real time it answers
only the newest measurement queued (the older ones are steps long gone; skipping is logged).
Before the law and the safety filter it predicts its own motion over the loop's delay
(``delay_compensation``, :mod:`.ownmotion`).

Runs: an agent joins the run latched on ``NS/formation/run`` (it re-announces its scenario
with that ``run_id`` once it hears the agents it needs: :mod:`.joining`), starts over when a
new run is announced and uses only z of the run it joined (:mod:`.zinbox`).  The virtual
agent integrates z with the simulator's zero-order hold and publishes z for the *next* step
as soon as it has answered the current one (one round trip per lockstep step, not 1.5).
``gain``, ``agent_gains`` (its entry), ``virtual_gain``, ``input_timeout`` and ``loop_delay``
can be set while it runs (``ros2 param set``); they apply from the next command.

Robots (:mod:`.core.kinematics`): one factor scales the law's velocity to ``max_speed``; a
``unicycle`` measures hand points and commands ``(linear.x, angular.z) = (v, omega)``.  In
real time an agent whose measurements (or z) are older than ``input_timeout`` commands zero
once and holds still; one that stops (SIGINT, SIGTERM, destroyed) publishes one zero first.
In real time with the safety filter on, every agent halts itself once its deadlock watch
sees the formation held (:mod:`.halting`): where no simulator stops the run, nothing else would.
``foreign_publishers: hold`` guards its inputs (:class:`.inputguard.InputGuard`).
"""

from __future__ import annotations

import sys
from typing import Any

from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from .core.checks import apply_live, check_agent
from .core.command import agent_command, AgentCommand
from .core.errors import ConfigError
from .core.geometry import edge_index, neighbours
from .core.keys import AGENT, live_keys, node_keys, read
from .core.laws import agent_control, AgentLaw
from .core.scenario import scenario_of
from .core.schedule import window_steps
from .core.settings import AgentSettings, read_agent
from .halting import deadlock_halt
from .inputguard import InputGuard
from .joining import Announcer
from .ownmotion import OwnMotion
from .params import declare, declare_node_parameters, live_parameters, refuse_unknown_overrides
from .runtime import last_valid, RejectLog, run_node, StopsWithZero, take_queued
from .switch import Decision, decision_note, edge_share, HybridSwitch, seen_near
from .zinbox import VirtualZ, ZInbox

__all__ = ['AgentNode', 'main']

#: The keys an agent reads (the key table's ``nodes``).
AGENT_KEYS = node_keys(AGENT)
#: The keys that may change on a running agent.
LIVE_KEYS = live_keys(AGENT)
#: Real time: a measurement up to this many steps older than the newest came out of order
#: (delay jitter) and is ignored; one further back: the simulator went back in time.
REORDER_WINDOW_STEPS = 20


class AgentNode(StopsWithZero, Node):
    """One agent of the formation (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.AGENT_NODE_NAME, **kwargs)
        agent_id = declare(self, 'agent_id')
        if agent_id is None:
            raise ConfigError('agent_id: required (1..4), e.g. -p agent_id:=1')
        formation = topics.formation_of_agent(self.get_namespace(), agent_id)
        if formation is None:
            raise ConfigError(
                f'agent_id: {agent_id} runs in namespace {self.get_namespace()!r}, which does '
                f'not end in agent_{agent_id}; start it with --ros-args -r '
                f'__ns:={topics.agent_namespace(agent_id)} (or /NS/agent_{agent_id}) '
                f'-p agent_id:={agent_id}')
        values = declare_node_parameters(self, AGENT)
        settings = check_agent(read_agent(values))
        self.agent_id, self.index = agent_id, agent_id - 1
        self.settings = settings
        self.spec = settings.spec
        self._target_d2 = self.spec.target_d2
        self.law = AgentLaw(self.spec, self.index)      # its law, the aligned law's image kept
        self._apply_gains()
        self._virtual = self.spec.virtual_index
        self._is_virtual = self._virtual is not None and self._virtual == self.index
        self._dt_ns = conv.dt_to_ns(settings.dt)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Non-virtual agents: z samples by run and stamp, the pending measurement.
        self.z_inbox = ZInbox()
        self._stale_zero = False
        self._pending: tuple[int, np.ndarray] | None = None
        self._last_stamp: int | None = None
        # Virtual agent: z(t) at stamp t and the u_z held since then.
        self.vz = VirtualZ(settings.initial_virtual_z, settings.dt, self._dt_ns)
        # Switching laws: the virtual agent decides the law from the four shares of v.
        self._hybrid = self.spec.switching
        window = window_steps(self.spec.lift_window, settings.dt)
        self.switch = HybridSwitch(agent_id, self._dt_ns, self.spec.switch_potential,
                                   settings.lockstep, self.spec.lifted, window)
        self._gradient_d2 = np.array(self.spec.d2, dtype=float)
        # the filter on: every agent halts itself in a held formation (or takes deadlock_then)
        self.halt = deadlock_halt(self.spec, self.index, self._dt_ns, settings.lockstep,
                                  self.get_logger())
        self._own_edges = [edge_index(self.index, j) for j in neighbours(self.index)]
        self._reject = RejectLog(self.get_logger())   # malformed messages: logged, counted
        self.safety_infeasible = 0             # commands whose safety filter was infeasible
        self.measurements_seen = 0
        self._meas_arrival: int | None = None  # node-clock time [ns] of the latest measurement
        self._meas_stale = False
        self._stopped = False
        self._last_command_stamp = 0           # stamp of the latest command sent [ns]
        # delay_compensation: its commands, the loop's delay, the measurements the law sees
        self.own = OwnMotion(settings, self._dt_ns, RejectLog(self.get_logger(), 'loop report', 5))
        # intruders on its inputs: logged once; hold: such an input is stale (graphwatch)
        self.inputs = InputGuard(self, formation, read(values, 'foreign_publishers') == 'hold',
                                 self._foreign_stop, settings.lockstep, self._steady)
        # the scenario, the run joined and what it still waits for (step 0 waits for it)
        self.announcer = Announcer(self, scenario_of(self.spec, settings.dt, settings.lockstep,
                                                     settings.initial_virtual_z),
                                   lambda: self.run_id)
        cq = qos.control_qos()
        self._cmd_pub = self.create_publisher(TwistStamped, topics.CMD_VEL, cq,
                                              qos_overriding_options=qos.overridable())
        self._meas_sub = self.inputs.subscribe(     # serialized, as the commands (conversions)
            PoseArray, topics.MEASUREMENTS, self._on_measurement, qos.reader(cq),
            topics.MEASUREMENTS, qos_overriding_options=qos.overridable())
        self._behind = RejectLog(self.get_logger(), 'older measurements (fell behind)', 5.0)
        if not settings.lockstep:           # the world's loop report (none from a bridge)
            self.own.listen(self, self.inputs)
            # watchdog on the measurements (a steady timer: it must run when inputs stop)
            self.create_timer(0.05, self._watch_measurements, clock=self._steady)
        self._z_pub = None
        z_topic = topics.resolve(formation, topics.VIRTUAL_Z)
        if self._virtual is not None:
            if self._is_virtual:
                self._z_pub = self.create_publisher(PointStamped, z_topic, qos.virtual_z_qos(),
                                                    qos_overriding_options=qos.overridable())
                self._publish_z(self.vz.z, 0, self.spec.lifted)   # z(0), latched
            else:
                self.announcer.need(self.inputs.subscribe(
                    PointStamped, z_topic, self._on_z, qos.reader(qos.virtual_z_qos()),
                    topics.VIRTUAL_Z, self._virtual + 1, qos_overriding_options=qos.overridable()),
                    1, 'the virtual z publisher')
        share_topic = topics.resolve(formation, topics.EDGE_POTENTIAL)
        self._share_pub = None
        if self._hybrid and self._is_virtual:
            self.announcer.need(self.inputs.subscribe(
                PointStamped, share_topic, self._on_share, qos.reader(qos.control_qos()),
                topics.EDGE_POTENTIAL), 3, 'the 3 edge potential publishers')
        elif self._hybrid:
            self._share_pub = self.create_publisher(PointStamped, share_topic, cq)
        self.announcer.announce()
        run_topic = topics.resolve(formation, topics.RUN)
        self.create_subscription(String, run_topic, self._on_run, qos.latched_qos())
        self.inputs.watch.add(run_topic, topics.RUN, control=False)
        live_parameters(self, self._validate_live, self._apply_live)
        refuse_unknown_overrides(self)
        self.get_logger().info(
            f"agent {agent_id}{' (virtual agent)' if self._is_virtual else ''}: "
            f'law={self.spec.law.value} gain={self.spec.gain:g} alpha={self.spec.alpha:g} '
            f'lockstep={settings.lockstep} kinematics={self.spec.kinematics.value}'
            + (f' max_speed={self.spec.max_speed:g}' if self.spec.max_speed > 0 else ''))

    # --- live parameters -------------------------------------------------------------------

    def _apply_gains(self) -> None:
        # the virtual agent's gain on the rate of z (the planar gains: core.command)
        self._kz = self.spec.gain * self.spec.virtual_gain

    def _validate_live(self, changes: dict[str, Any]) -> tuple[AgentSettings, dict[str, Any]]:
        live = {k: v for k, v in changes.items() if k in LIVE_KEYS}
        return apply_live(self.settings, live), live   # together: the Euler check sees all

    def _apply_live(self, state: tuple[AgentSettings, dict[str, Any]]) -> None:
        self.settings, live = state
        self.own.settings = self.settings
        if not live:
            return
        self.spec = self.settings.spec
        self._apply_gains()
        if self.halt is not None:
            self.halt.spec = self.spec
        self.get_logger().info(f'{live} set (from the next command)')

    def _now_ns(self) -> int:
        """Node-clock time [ns]: simulated time with use_sim_time, else the system clock."""
        return self.get_clock().now().nanoseconds
    # --- runs ------------------------------------------------------------------------------

    @property
    def run_id(self) -> int:
        """Return the simulator run this agent has joined (0: none announced)."""
        return self.z_inbox.run

    def _on_run(self, msg: String) -> None:
        try:
            run = conv.run_from_msg(msg)['run_id']
        except conv.MessageError as err:
            self._reject(err)
            return
        if run == self.run_id:
            return
        if self.run_id:
            self.get_logger().info(f'simulator restarted: run {run} (was {self.run_id})')
        else:
            self.get_logger().info(f'joined run {run}')
        self.z_inbox.join(run, self._now_ns())
        self._pending = None
        self._last_stamp = None
        for part in (self.switch, self.own, self.law):
            part.reset()
        if self.halt is not None:
            self.halt.reset()
        if self._is_virtual:
            self.vz.reset()
            self._publish_z(self.vz.z, 0, self.spec.lifted)   # z(0) of the new run, latched
        self.announcer.announce()

    # --- callbacks -------------------------------------------------------------------------

    @property
    def rejected(self) -> int:
        """Messages ignored so far (malformed, wrong frame, ...)."""
        return self._reject.count

    def _foreign_stop(self) -> None:
        self._pending = None        # hold: the inputs went stale (inputguard)
        if not self.settings.lockstep and not self._stopped and self.measurements_seen:
            self._publish_zero()    # a robot it has commanded: stop it

    def _on_measurement(self, data: bytes) -> None:
        # real time: answer only the newest of what is queued (the others are steps long gone)
        queued = [] if self.settings.lockstep else take_queued(self._meas_sub)
        parsed, older = last_valid([data, *queued],
                                   lambda m: conv.measurements_from_cdr(m, self.agent_id),
                                   self._reject)
        if older:
            self._behind(f'{older} skipped')
        if parsed is None:
            return
        stamp, rel = parsed
        last = self.vz.stamp if self._is_virtual else self._last_stamp
        if last is not None and stamp < last:
            if last - stamp <= REORDER_WINDOW_STEPS * self._dt_ns and not self.settings.lockstep:
                return                            # overtaken by a newer one (delay jitter)
            self.get_logger().info('measurements went back in time: simulator restarted')
            if not self._is_virtual:
                self.z_inbox.forget_after(stamp)     # z samples of the old run's future
            self.switch.reset()
            self.own.reset()
            if self.halt is not None:
                self.halt.reset()
        if self.measurements_seen == 0:
            self.get_logger().info(f'first measurements (t = {stamp * 1e-9:.3f} s): commanding')
        self.measurements_seen += 1
        self._meas_arrival = 0 if self.settings.lockstep else self._now_ns()  # watchdog
        if self._meas_stale:
            self._meas_stale = False
            self.get_logger().info('measurements are fresh again: resuming')
        if self._is_virtual:
            self._step_virtual(stamp, rel)
            return
        self._last_stamp = stamp
        self._pending = (stamp, rel)
        if self._share_pub is not None and (self.spec.lifted or not self._gradient_at(stamp)):
            self._share_pub.publish(conv.edge_potential_to_cdr(
                self.agent_id, self._share(rel), stamp))
        self._try_command()

    def _share(self, rel: np.ndarray) -> float:
        return edge_share(rel, self._gradient_d2[self._own_edges])

    def _gradient_at(self, stamp: int) -> bool:
        """Tell whether the hybrid law is in its gradient phase at ``stamp`` (as known)."""
        if self._is_virtual:
            return self.switch.gradient_at(stamp)
        held = self.z_inbox.at(stamp) if self.settings.lockstep else self.z_inbox.latest
        return held is not None and held[1]

    def _on_z(self, data: bytes) -> None:
        try:
            stamp, z, gradient, run = conv.virtual_z_run_from_cdr(data, self._virtual + 1)
        except conv.MessageError as err:
            self._reject(err)
            return
        if gradient and not self._hybrid:
            self._reject(conv.MessageError('virtual z: a law switch, but this formation runs '
                                           f'the {self.spec.law.value} law'))
            return
        arrival = 0 if self.settings.lockstep else self._now_ns()   # the watchdog's (real time)
        if self.z_inbox.put(run, stamp, (z, gradient), arrival):
            self._try_command()

    # --- control ---------------------------------------------------------------------------

    def _try_command(self) -> None:
        if self._pending is None:
            return
        stamp, rel = self._pending
        z, gradient = None, False
        if self._virtual is not None:
            # Lockstep pairs exactly: z(k) with the measurements of step k.  In real time the
            # newest z is the zero-order hold of the virtual agent's state.
            inbox = self.z_inbox
            held = inbox.at(stamp) if self.settings.lockstep else inbox.latest
            if held is None:
                return            # wait for the virtual agent
            z, gradient = held
            timeout = self.settings.input_timeout
            if (not self.settings.lockstep and timeout > 0
                    and (self._now_ns() - inbox.arrival_ns) * 1e-9 > timeout):
                # watchdog: the virtual agent is silent; hold still rather than act on old z
                if not self._stale_zero:
                    self.get_logger().warning(
                        f'virtual z older than {timeout:g} s: commanding zero velocity')
                self._stale_zero = True
                self._pending = None
                self._send(np.zeros(2), stamp)
                return
            if self._stale_zero:
                self.get_logger().info('virtual z is fresh again: resuming')
                self._stale_zero = False
        self._pending = None
        if self.halt is not None and self.halt.halted(stamp, rel, z or 0.0, z is None or gradient,
                                                      lambda: self._send(np.zeros(2), stamp)):
            return                                  # each agent halts itself, z or not
        target, virtual = self._target_d2, self._virtual
        if gradient:              # a gradient phase of a switching law: no z
            target, virtual, z = self._gradient_d2, None, None
        seen = self.own.seen(stamp, rel)          # against its own point over the loop
        u, _ = self.law(seen, z, target, virtual)
        self._send(self.robot_command(u, seen).command, stamp)

    def _step_virtual(self, stamp: int, rel: np.ndarray) -> None:
        z, how = self.vz.at(stamp, self._kz)
        if self.halt is not None and self.halt.halted(stamp, rel, z, self._gradient_at(stamp),
                                                      lambda: self._send(np.zeros(2), stamp)):
            return                                  # one zero command, then silent, no z
        if how == 'initial':                              # first step, or simulator restarted
            self.get_logger().info(f'virtual z initialised to {z:g} at t = {stamp * 1e-9:.3f} s')
        elif how == 'again':                              # the same step again (resend):
            self._publish_z(z, stamp, self._gradient_at(stamp))   # z(k) too, if it was lost
        seen = self.own.seen(stamp, rel)          # against its own point over the loop
        if self._gradient_at(stamp):
            # a gradient phase: z stays as it was (hybrid: at the switch)
            u, _ = agent_control(self.index, seen, None, self._gradient_d2, None)
            self.vz.hold(z, stamp, 0.0)
            self._send(self.robot_command(u, seen).command, stamp)
            if self.switch.final or not self.spec.lifted:
                self._publish_z(z, stamp + self._dt_ns, gradient=True)
                return
            # lifted, the first gradient phase: v(p(k)) decides whether to lift for k + 1
            near = seen_near(rel, self.spec.filter_reach)     # the barrier's stall: no lift
            self._publish_decision(self.switch.own(stamp, self._share(rel), z, near))
            return
        u, uz = agent_control(self.index, seen, z, self._target_d2, self._virtual)
        cmd, s, _, _ = self.robot_command(u, seen)   # the limits' factor slows z as well
        self.vz.hold(z, stamp, s * float(uz))
        z_next = z + self.settings.dt * self._kz * self.vz.rate
        self._send(cmd, stamp)
        if not self._hybrid:
            self._publish_z(z_next, stamp + self._dt_ns)
            return
        # hybrid: v(p(k)) from the four shares decides the law of step k + 1
        self._publish_decision(self.switch.own(stamp, self._share(rel), z_next))

    def _on_share(self, data: bytes) -> None:
        try:
            agent_id, stamp, share = conv.edge_potential_from_cdr(data)
        except conv.MessageError as err:
            self._reject(err)
            return
        if agent_id == self.agent_id:
            self._reject(conv.MessageError(f'edge potential: agent {agent_id} is this agent'))
            return
        self._publish_decision(self.switch.other(agent_id, stamp, share, self.vz.stamp))

    def _publish_decision(self, decision: Decision | None) -> None:
        """Publish z(k+1) with the law of k+1 once the switch has decided it."""
        if decision is None:
            return
        z_next = decision.z_next
        if decision.lifted is not None:        # the virtual law, z from its start again
            z_next = self.settings.initial_virtual_z
            self.vz.hold(z_next, decision.stamp, 0.0)
        note = decision_note(self.spec, decision, z_next)
        if note:
            self.get_logger().info(note)
        self._publish_z(z_next, decision.stamp + self._dt_ns, gradient=decision.gradient)

    def _watch_measurements(self) -> None:
        """Real time: measurements older than input_timeout -> one zero command, hold still."""
        timeout = self.settings.input_timeout
        if self._meas_arrival is None or self._meas_stale or timeout <= 0 or self._stopped:
            return
        if (self._now_ns() - self._meas_arrival) * 1e-9 > timeout:
            self._meas_stale = True
            self.get_logger().warning(
                f'measurements older than {timeout:g} s: commanding zero velocity')
            self._publish_zero()

    def robot_command(self, u: np.ndarray, rel: np.ndarray) -> AgentCommand:
        """
        Return :func:`.core.command.agent_command` for the law ``u`` ``(2,)`` and ``rel``.

        The gain, the safety filter (on ``rel`` ``(3, 2)``), the limits' one factor (which the
        virtual agent also applies to the rate of z); an infeasible filter is logged once.
        """
        out = agent_command(self.halt.command_spec if self.halt else self.spec, self.index, u,
                            rel)                        # deadlock_then: this stage's escape
        if out.infeasible:
            self.safety_infeasible += 1
            if self.safety_infeasible == 1:
                self.get_logger().warning(
                    'safety filter infeasible (a neighbour closer than safety_distance '
                    f'{self.spec.safety_distance:g} m on each side): commanding the least '
                    'violating velocity (logged once; the simulator counts such steps)')
        return out

    def _send(self, cmd: np.ndarray, stamp: int) -> None:
        self._last_command_stamp = stamp
        self.own.sent(stamp, cmd)
        self._cmd_pub.publish(conv.command_to_cdr(self.agent_id, cmd, stamp,
                                                  self.spec.unicycle))

    def _publish_z(self, z: float, stamp: int, gradient: bool = False) -> None:
        self._z_pub.publish(conv.virtual_z_to_cdr(self.agent_id, z, stamp, gradient,
                                                  self.run_id))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run k4_formation_agent agent``."""
    return run_node(AgentNode, 'agent', args)


if __name__ == '__main__':
    sys.exit(main())
