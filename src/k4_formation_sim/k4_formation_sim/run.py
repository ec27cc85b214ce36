"""
One simulator run: its state, its schedule and its end (numpy, no ROS).

The simulator node (:mod:`.sim_node`) owns the ROS side (publishers, subscriptions, timers,
messages); this module holds the run and decides, from what arrived and when:

* :class:`Run`: the world, the step, the virtual coordinate and the law in force (the hybrid
  switch), the trajectory record, one step's integration and the verdict after it.  A step
  is integrated, judged (:meth:`Run.record`), published by the node, and only then booked
  (:meth:`Run.book`: its trajectory row, closest approach, what the filter's law asks),
  so the bookkeeping runs while the agents compute the next step;

* :class:`LockstepGate`: step k is integrated only when all four commands answering step k,
  and (virtual law) the virtual agent's z(k+1), have arrived; anything else is ignored.
* :class:`HeldCommands`: real time: each agent's latest command is held until a newer one
  arrives; a command older than ``command_timeout`` (node clock) counts as zero velocity,
  and the transitions (silent, commanding again, never commanded) are reported once each;
  an agent held still this way keeps the run from ending as converged (:class:`StopRules`).
* :class:`StopRules`: convergence, ``max_steps``, ``wall_timeout`` and divergence.

Integration: ``p_i += dt * R(theta_i) * v_i`` with the agents' body-frame commands
(``kinematics: unicycle``: ``x += dt v cos theta``, ``y += dt v sin theta``,
``theta += dt omega``, with the measurements taken of the hand points).  ``lockstep: true``
makes the run deterministic and equal to the centralised model; measurements are re-sent
when nothing arrives for ``resend_period`` seconds (the node's watchdog).  ``lockstep:
false``: a wall-clock timer at ``rate_hz`` integrates with the last command held.

Times are integer nanoseconds on the node clock for stamps and staleness, and seconds on a
steady clock for wall durations (see docs/running.md, "which clock measures what").
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import Any, Callable

from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import hybrid_summary, velocities
from k4_formation_agent.core.report import make_summary
from k4_formation_agent.core.separation import moved_shape, pairs_text, SafetyRecord
from k4_formation_agent.core.settings import FormationConfig
import numpy as np

__all__ = ['HeldCommands', 'LockstepGate', 'Run', 'StopRules']

#: A z message: (z [m], True once the hybrid law runs the gradient law).
ZSample = tuple[float, bool]


class LockstepGate:
    """
    Collect what step k needs: the four commands answering k, and z(k+1) for the virtual law.

    :param dt_ns: the step [ns]; a command answers step k when its stamp is ``k * dt_ns``.
    :param virtual: whether a virtual agent publishes z.
    """

    def __init__(self, dt_ns: int, virtual: bool) -> None:
        self._dt_ns = dt_ns
        self._virtual = virtual
        self._cmds: dict[int, np.ndarray] = {}
        self._z: dict[int, ZSample] = {}

    def command(self, agent_id: int, stamp: int, v: np.ndarray, step: int) -> bool:
        """
        Keep agent ``agent_id``'s command if it answers ``step`` (else it is stale).

        The first answer counts: an agent answers a re-sent step again with the same command,
        and the zero command a stopping agent sends (stamped as its last answer) must not
        replace the answer the step is integrated with.  Return True for a second answer
        that differs from the first and is not that zero: evidence of a second sender.
        """
        if stamp != step * self._dt_ns:
            return False
        first = self._cmds.get(agent_id)
        if first is None:
            self._cmds[agent_id] = v
            return False
        return not np.array_equal(first, v) and bool(np.any(v != 0.0))

    def z(self, stamp: int, sample: ZSample, step: int) -> None:
        """Keep a z message for a step after ``step`` (older ones are of steps done)."""
        if stamp > step * self._dt_ns:
            self._z[stamp] = sample

    def forget_commands(self) -> None:
        """Drop the answers collected so far (the step is answered again after a hold)."""
        self._cmds.clear()

    def take(self, step: int) -> tuple[np.ndarray, ZSample | None] | None:
        """
        Return the commands ``(4, 2)`` for ``step`` and z(step + 1), once all are in.

        None while something is missing; what is taken is forgotten, with every z of a step
        up to ``step + 1``.
        """
        if len(self._cmds) < 4:
            return None
        next_stamp = (step + 1) * self._dt_ns
        if self._virtual and next_stamp not in self._z:
            return None
        v = np.array([self._cmds[i] for i in range(1, 5)])
        self._cmds.clear()
        z = None
        if self._virtual:
            z = self._z.pop(next_stamp)
            self._z = {t: s for t, s in self._z.items() if t > next_stamp}
        return v, z


@dataclass
class _Held:
    stamp: int
    v: np.ndarray
    arrival_ns: int
    arrival: float = 0.0          # [s, steady] when it reached the simulator
    lag: int | None = None        # [steps] at its first integration (None: not yet)


class HeldCommands:
    """
    Real time: the latest command of each agent, zero once older than ``timeout``.

    Each command's lag is measured as it arrives: the current step minus the step it answers
    (0: it answers the measurements just published, in time for the next integration).
    Commands d steps late make the loop x(k+1) = x(k) - a x(k-d), stable only for
    a = dt*gain*lambda_max < 2 sin(pi / (2(2d+1))) (docs/robustness.md, "Delay bound"); an
    agent working through a backlog of old measurements sends such commands.

    :param timeout: command staleness limit [s, node clock] (the live ``command_timeout``).
    :param log: ``log(level, text)`` for the transitions (``'warning'`` or ``'info'``).
    :param dt_ns: the step [ns]: commands are stamped with the step they answer.
    """

    def __init__(self, timeout: float, log: Callable[[str, str], None],
                 dt_ns: int = 10_000_000) -> None:
        self.timeout = timeout
        self._log = log
        self._dt_ns = dt_ns
        self.max_lag = 0              # the largest lag [steps] of a command on arrival
        self.late = 0                 # commands that arrived at least one step late
        self.overtaken = 0            # commands older than the one held (never integrated)
        #: The loop delay [steps] of each agent's command the last :meth:`velocities`
        #: integrates, as measured at its first integration (a command held over a lost or
        #: late successor keeps it: the loop is no longer for that); None: held still.  And
        #: the commands it integrates for the first time: ``(agent_id, lag, arrival [s])``.
        self.applied: list[int | None] = [None] * 4
        self.first_used: list[tuple[int, int, float]] = []
        self._held: dict[int, _Held] = {}
        self._fresh = [False] * 4
        self._went_silent = [False] * 4

    def command(self, agent_id: int, stamp: int, v: np.ndarray, now_ns: int,
                step: int | None = None, arrival: float = 0.0) -> None:
        """
        Hold agent ``agent_id``'s newest command, received at ``now_ns`` (node clock).

        ``step``: the step the run is at (the lag is measured against it); ``arrival`` [s,
        steady]: when it reached the simulator.  A command older than the one held (overtaken
        on a jittery link) is never integrated; one of the same stamp replaces it (the zero
        an agent sends when it stops is stamped as its last answer).
        """
        lag = 0 if step is None else step - stamp // self._dt_ns
        if lag > 0:
            self.late += 1
            self.max_lag = max(self.max_lag, lag)
        held = self._held.get(agent_id)
        if held is not None and stamp < held.stamp:
            self.overtaken += 1
            return
        self._held[agent_id] = _Held(stamp, v, now_ns, arrival)

    def velocities(self, now_ns: int, step: int = 0) -> np.ndarray:
        """
        Return the commands ``(4, 2)`` to integrate now (zero for a stale or missing one).

        ``step``: the step integrated from (the loop delay of a command is this minus the step
        it answers, at its first integration).  A missing one: the simulator integrates step 0
        only once every agent has commanded (:class:`.startup.FirstAnswers`), so that is one
        dropped at a hold.
        """
        v = np.zeros((4, 2))
        self.first_used = []
        for i in range(1, 5):
            held = self._held.get(i)
            fresh = held is not None and (now_ns - held.arrival_ns) * 1e-9 <= self.timeout
            if fresh:
                v[i - 1] = held.v
                if held.lag is None:
                    held.lag = step - held.stamp // self._dt_ns
                    self.first_used.append((i, held.lag, held.arrival))
            self.applied[i - 1] = held.lag if fresh else None
            if fresh != self._fresh[i - 1] and held is not None:
                self._fresh[i - 1] = fresh
                if not fresh:
                    self._went_silent[i - 1] = True
                    self._log('warning', f'agent {i} silent for {self.timeout:g} s: holding it '
                                         'still until it returns')
                elif self._went_silent[i - 1]:
                    self._log('info', f'agent {i} is commanding again')
        return v

    def forget(self) -> None:
        """Drop every held command (a hold began: they may rest on an intruder's messages)."""
        self._held.clear()

    def commanded(self, agent_id: int) -> bool:
        """Tell whether agent ``agent_id`` has sent a command yet."""
        return agent_id in self._held

    def lag_summary(self) -> dict[str, int]:
        """Return the summary keys of the commands' lag (real time)."""
        return {'max_command_lag_steps': self.max_lag, 'late_commands': self.late,
                'overtaken_commands': self.overtaken}

    def held(self) -> tuple[int, ...]:
        """Return the agents (1..4) the last :meth:`velocities` held still: stale or none."""
        return tuple(i for i in range(1, 5) if not self._fresh[i - 1])


@dataclass(frozen=True)
class StopRules:
    """
    When a run ends: converged, ``max_steps``, ``wall_timeout`` or diverged.

    A run is not converged while an agent is held still for want of commands (real time:
    silent, killed, not restarted yet): the other three can reach the shape around a frozen
    robot, and ending the run then would leave a restarted agent no run to join (measured:
    docs/robustness.md).  It goes on until that agent commands again, or to ``max_steps``
    / ``wall_timeout``.

    :ivar tolerance: convergence tolerance on max |d_ij - d_ij*| [m]; 0 disables.
    :ivar max_steps: the step limit.
    :ivar wall_timeout: [s, steady clock] since step 0; 0 = never.
    :ivar scale: the formation's size [m]: a state beyond 1e6 x it has diverged.
    """

    tolerance: float
    max_steps: int
    wall_timeout: float
    scale: float

    def diverged(self, points: np.ndarray, finite: bool, z: float = 0.0) -> bool:
        """Tell whether the state (z too) turned non-finite or grew past 1e6 x the size."""
        return (not finite or not math.isfinite(z)
                or max(float(np.max(np.abs(points))), abs(z)) > 1e6 * self.scale)

    def within(self, max_error: float) -> bool:
        """Tell whether max |d_ij - d_ij*| = ``max_error`` [m] is within the tolerance."""
        return self.tolerance > 0 and max_error <= self.tolerance

    def verdict(self, step: int, max_error: float, run_time: float,
                deadlock: dict | None = None,
                held: tuple[int, ...] = ()) -> tuple[bool, str] | None:
        """
        Return ``(converged, note)`` when the run ends at ``step``, else None.

        ``held``: the agents (1..4) held still for want of commands; while there is one the
        run is not converged.
        """
        if deadlock is not None:
            return False, (f'deadlock at step {deadlock["step"]}: the safety filter holds '
                           f"pair(s) {pairs_text(deadlock['pairs'])} (see docs/safety.md)")
        if self.within(max_error) and not held:
            return True, f'max |distance error| <= {self.tolerance:g} m'
        if step >= self.max_steps:
            return False, f'max_steps {self.max_steps} reached'
        if self.wall_timeout > 0 and run_time > self.wall_timeout:
            return False, f'wall_timeout {self.wall_timeout:g} s reached'
        return None


class Run:
    """
    The state of one run: the world at step k, z, the law in force, and its record.

    :param cfg: the checked scenario.
    :param world: the simulated world (:class:`.worlds.SimWorld`: kinematic or MuJoCo).
    :param trajectory: where each step's row goes (:class:`.recording.Trajectory`).
    :param stop: when the run ends.
    :param log: ``log(level, text)``.
    """

    def __init__(self, cfg: FormationConfig, world: Any, trajectory: Any, stop: StopRules,
                 log: Callable[[str, str], None]) -> None:
        self.spec, self.sim = cfg.spec, cfg.sim
        self.world = world
        self.trajectory = trajectory
        self.stop = stop
        self._log = log
        self._virtual = cfg.spec.virtual_index
        self.step = 0
        self.z = cfg.sim.initial_virtual_z if self._virtual is not None else 0.0
        # switching laws: the gradient law in force (lifted: from step 0), the phases' steps
        self.gradient_phase = cfg.spec.lifted
        self.switched_at_step: int | None = None
        self.lifted_at_step: int | None = None
        self.errors = world.errors()
        self._start = world.p.copy()            # the controlled points at step 0 (T_opt)
        self._gradient = cfg.spec.with_law(ControlLaw.GRADIENT)
        # the recorded step k: its points, z and law (the safety record and the deadlock
        # watch compare step k + 1 with what the law asked at step k)
        self._recorded = (world.p.copy(), self.z, self.spec, float(np.max(np.abs(self.errors))),
                          world.headings.copy())
        self.safety = SafetyRecord(cfg.spec.safety_distance, cfg.sim.convergence_tolerance,
                                   cfg.spec.deadlock_then)
        self._base = cfg.spec                   # deadlock_then: self.spec takes each escape
        self.safety.observe(0, world.p, world.robots)   # a run that never starts has it too
        self._asked: tuple[int, Any] | None = None      # (step, what the law asked there)
        # lockstep loop_delay_steps d: the commands answering the last d steps, not yet
        # integrated (the command answering k is integrated at step k + d)
        self._delayed: deque[np.ndarray] = deque()

    def take_z(self, z: float, gradient: bool, step: int) -> None:
        """Hold z (and the switching law's flag) for ``step``; note each change once."""
        self.z = z
        if gradient and not self.gradient_phase:
            self.gradient_phase = True
            self.switched_at_step = step
            self._log('info', f'{self.spec.law.value}: the gradient law from step {step}')
        elif not gradient and self.gradient_phase and self.spec.lifted:
            self.gradient_phase = False
            self.lifted_at_step = step
            self._log('info', f'lifted: the gradient law stalled; the virtual law from step '
                              f'{step}')

    def law_code(self) -> float:
        """Return the law in force at the current step: 0 virtual, 1 gradient."""
        return 1.0 if self._virtual is None or self.gradient_phase else 0.0

    def integrate(self, v: np.ndarray) -> str | None:
        """
        Integrate one step of commands ``v`` ``(4, 2)``; return a note if it diverged.

        Lockstep with ``loop_delay_steps`` d: ``v`` answers the current step k and is
        integrated at step k + d; this step integrates the commands of k - d (zero before).

        The safety record takes the new state: the closest approach, and (evaluated at the
        true positions of step k, as the agents did in lockstep) whether the filter changed
        a command or had no solution; the deadlock watch compares the motion made with the
        motion the law asked (:class:`k4_formation_agent.core.safety.DeadlockWatch`).
        """
        points, z, _, max_error, _ = self._recorded
        asked = self._asked_now()
        if self.sim.lockstep and self.spec.loop_delay_steps > 0:
            self._delayed.append(np.array(v, dtype=float))
            v = (self._delayed.popleft() if len(self._delayed) > self.spec.loop_delay_steps
                 else np.zeros((4, 2)))
        self.world.step(v, self.sim.dt)
        self.step += 1
        if self.stop.diverged(self.world.p, self.world.is_finite(), self.z):
            late = (f'; the loop is {self.spec.loop_delay_steps} step(s) late with '
                    f'delay_compensation: {self.spec.delay_compensation} (check_config judges '
                    'the delay)' if self.sim.lockstep and self.spec.loop_delay_steps else '')
            return (f'integration diverged at step {self.step}: reduce dt '
                    f'(dt*gain*lambda_max must stay well below 2){late}')
        if asked is not None:
            self.safety.filtered(bool(asked.active), bool(asked.infeasible))
            moved = moved_shape(points, self.world.p, self.z - z, self.sim.dt)
            watch = self.safety.watch
            stage = watch.stage
            watch.update(self.step, moved, float(asked.nominal_rate), max_error, asked.held)
            if watch.stage != stage:                # the agents take the next escape
                self.spec = self._base.after_deadlocks(watch.stage)
                self._gradient = self.spec.with_law(ControlLaw.GRADIENT)
                sw = watch.switches[-1]
                self._log('warning', f"deadlock at step {sw['step']} (the filter holds pair(s) "
                                     f"{pairs_text(sw['pairs'])}): every agent goes on with "
                                     f"escape {sw['escape']}")
        return None

    @property
    def deadlock(self) -> dict | None:
        """Return the deadlock the run is held in ``{step, pairs}``, or None."""
        return self.safety.watch.deadlock

    def record(self) -> float:
        """Take the current step's errors (what the verdict needs); return max |error| [m]."""
        err = self.errors = self.world.errors()
        max_error = float(np.max(np.abs(err)))
        law = self._gradient if self.gradient_phase else self.spec
        self._recorded = (self.world.p.copy(), self.z, law, max_error,
                          self.world.headings.copy())
        return max_error

    def book(self) -> None:
        """
        Keep the recorded step's trajectory row, closest approach and what the law asks there.

        What the law asks (safety filter) is what the next integration compares with.
        Nothing the verdict or the published step needs: the simulator node calls it after
        publishing the step, so this runs while the agents compute (a lockstep step waits
        only for the integration, the verdict and the publishing).
        """
        self.trajectory.append(self.step, self.step * self.sim.dt, self.world.p, self.z,
                               self.errors, self.world.headings, self.law_code())
        if self.step > 0:                       # step 0: observed as the run was made
            self.safety.observe(self.step, self.world.p, self.world.robots)
        self._asked_now()

    def _asked_now(self) -> Any:
        """Return (once per step) what the law asks at the recorded step; None unfiltered."""
        if self._asked is None or self._asked[0] != self.step:
            points, z, law, _, headings = self._recorded
            self._asked = (self.step, velocities(law, points, z, headings)
                           if self.spec.safe else None)
        return self._asked[1]

    def progress_line(self, max_error: float) -> str:
        """Return the progress line of the current step."""
        return (f'step {self.step} t={self.step * self.sim.dt:.2f} s '
                f'max|e|={max_error:.3e} m z={self.z:.5f}')

    def summary(self, converged: bool, wall: float, **extra: Any) -> dict[str, Any]:
        """Build the run's summary, as ``core.report.make_summary`` lays it out."""
        return make_summary(
            self._base, self.world.p, self.z, self.step, self.sim.dt, converged, wall,
            headings=self.world.headings, robot_positions=self.world.robots,
            start_points=self._start, mode='lockstep' if self.sim.lockstep else 'realtime',
            model='distributed (5 processes or nodes)',
            **self.safety.summary(self.spec.unicycle), **self.world.summary(), **extra,
            **hybrid_summary(self._base, self.switched_at_step, self.lifted_at_step))
