"""
Centralised model of the whole system and its linearisation (pure numpy, no ROS).

State: positions ``p`` ``(..., 4, 2)`` [m; world frame] and the virtual coordinate ``z``
``(...)`` [m].  The discrete model is the explicit-Euler zero-order-hold step that the
distributed system runs in lockstep mode:

    p_i(k+1) = p_i(k) + dt * gain * g_i * u_i(k),     z(k+1) = z(k) + dt * gain * g_z * u_z(k),

with the per-agent multipliers g_i (``agent_gains``, default 1) and g_z (``virtual_gain``);
with ``preconditioner: jacobi`` u_i is first multiplied by agent i's block Jacobi metric
(:func:`.laws.precondition`), as the agents do.

Explicit Euler is stable near the target only while dt * gain * lambda_max < 2
(:mod:`.linearization` has the linearisation and the bound).  The aligned law has no z; its
state is each agent's image of the shape (``mirror``), carried from step to step.

Why one module over 450 lines: one step of the whole system (:func:`step`, its delayed
form) and the run around it (:func:`simulate`) share every stage of the agents' pipeline
(law, gains, limits, filter) in one order; split, that order would be written twice.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

from .critical import gradient_potential
from .geometry import distance_errors, neighbours
from .kinematics import speed_factor, unicycle_euler, unicycle_limited
from .laws import aligned_velocity, centralized_velocity, ControlLaw, precondition
from .prediction import predict_points
from .safety import safe_commands
from .scalar import ALIGN_KEEP
from .schedule import LawSchedule, window_steps
from .separation import held_pairs, moved_shape, near_barrier, SafetyRecord, shape_rate
from .spec import FormationSpec
from .world import controlled_points, rotation

_NBR = np.array([neighbours(i) for i in range(4)])       # (4, 3): each agent's neighbours

__all__ = ['SimResult', 'Step', 'Velocities', 'asked', 'delayed_step', 'euler_step',
           'hybrid_summary', 'law_code', 'law_velocity', 'simulate', 'step', 'unicycle_step',
           'velocities']


class Step(NamedTuple):
    """One explicit-Euler step of the whole system (batch-shaped like its input)."""

    robots: np.ndarray          # (..., 4, 2) robot positions [m; world] after the step
    theta: np.ndarray           # (..., 4) headings [rad] after the step
    z: np.ndarray               # (...) virtual coordinate [m] after the step
    active: np.ndarray          # (...) bool: the safety filter changed some agent's command
    infeasible: np.ndarray      # (...) bool: some agent's safety constraints had no solution
    nominal_rate: np.ndarray    # (...) [m/s]: how fast the law's velocities change the shape
    held: np.ndarray            # (..., 6) bool: the pairs the barrier holds (edge order)
    mirror: np.ndarray | None = None    # (..., 4) the aligned law's image of each agent


def _filtered(spec: FormationSpec, points: np.ndarray, vel: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply each agent's safety filter to ``vel`` ``(..., 4, 2)`` [m/s; world] (if on)."""
    if not spec.safe:
        off = np.zeros(vel.shape[:-2], dtype=bool)
        return vel, off, off
    rel = points[..., _NBR, :] - points[..., :, None, :]             # (..., 4, 3, 2)
    res = safe_commands(vel, rel, spec.safety_distance, spec.safety_gain, spec.deadlock_escape)
    return res.command, np.any(res.active, axis=-1), np.any(res.infeasible, axis=-1)


class Velocities(NamedTuple):
    """What every agent commands at one state (batch-shaped), in the world frame."""

    u: np.ndarray               # (..., 4, 2) the law's unit-gain velocities
    vel: np.ndarray             # (..., 4, 2) after the gains (the limits: limit_first) and
    #                             the safety filter [m/s]
    u_z: np.ndarray             # (...) the law's unit-gain rate of z
    active: np.ndarray          # (...) bool: the safety filter changed some agent's command
    infeasible: np.ndarray      # (...) bool: some agent's safety constraints had no solution
    nominal_rate: np.ndarray    # (...) [m/s]: how fast the law's velocities change the shape
    #                             (0 without the filter: the deadlock watch is off)
    held: np.ndarray            # (..., 6) bool: the pairs the barrier holds (edge order)
    pre: np.ndarray             # (..., 4) the limits' factor applied before the filter (1 but
    #                             with limit_first); the virtual agent's slows z too
    mirror: np.ndarray | None = None    # (..., 4) the aligned law's image of each agent


def limit_factors(spec: FormationSpec, vel: np.ndarray, theta: np.ndarray | None
                  ) -> np.ndarray:
    """
    Return each agent's limit factor ``(..., 4)`` for velocities ``vel`` ``(..., 4, 2)`` [world].

    A single integrator's speed limit; a unicycle's (v, omega) limits in its body frame at
    headings ``theta`` ``(..., 4)`` (:func:`.kinematics.unicycle_limited`).
    """
    if spec.unicycle:
        th = np.zeros(np.shape(vel)[:-1]) if theta is None else np.asarray(theta, dtype=float)
        body = np.einsum('...iba,...ib->...ia', rotation(th), vel)      # R(theta_i)^T vel_i
        return unicycle_limited(body, spec.hand_offset, spec.max_speed, spec.max_turn_rate)[1]
    return speed_factor(vel, spec.max_speed)


def _asked_rate(spec: FormationSpec, points: np.ndarray, vel: np.ndarray,
                z_rate: np.ndarray) -> np.ndarray:
    """
    Return how fast the law's velocities, within the robots' speed, change the shape [m/s].

    The deadlock watch compares the motion made with this.  Each agent's ``vel`` is scaled
    to the fastest its controlled point can go (:attr:`.spec.FormationSpec.point_speed`;
    unscaled where nothing bounds it), and z's rate by the virtual agent's
    factor: a speed-limited formation far from its shape asks thousands of times faster
    than it can move (measured: MuJoCo robots at 0.11 m/s "deadlocked" at step 100 in 30 of
    100 starts when the watch compared with the unlimited law).
    """
    cap = spec.point_speed
    if math.isinf(cap):
        return shape_rate(points, vel, z_rate)
    s = speed_factor(vel, cap)                                         # (..., 4)
    sz = s[..., spec.virtual_index] if spec.virtual_index is not None else 1.0
    return shape_rate(points, vel * s[..., None], z_rate * sz)


def asked(spec: FormationSpec, points: np.ndarray, z: np.ndarray | float
          ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return what the deadlock watch needs of :func:`velocities`: ``(nominal, held)``.

    ``nominal`` ``(...)`` [m/s] is how fast the law asks the shape to change, ``held``
    ``(..., 6)`` which pairs the barrier holds; the filtered velocities are not computed
    (the basin study checks thousands of samples every 50 steps).
    """
    u, u_z = law_velocity(spec, points, z)
    g = np.asarray(spec.agent_gains, dtype=float)[:, None]
    return _asked(spec, points, spec.gain * g * u, u_z)


def law_velocity(spec: FormationSpec, points: np.ndarray, z: np.ndarray | float,
                 mirror: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the unit-gain law ``(u, u_z)`` at ``points`` ``(..., 4, 2)`` [m; world], ``z``.

    :func:`.laws.centralized_velocity`, each agent's input then multiplied by its block
    Jacobi metric with ``preconditioner: jacobi`` (as :func:`.command.agent_command`); the
    aligned law's :func:`.laws.aligned_velocity` with each agent's image ``mirror``
    ``(..., 4)`` (None: the better one).
    """
    return _law(spec, points, z, mirror)[:2]


def _law(spec: FormationSpec, points: np.ndarray, z: np.ndarray | float,
         mirror: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`law_velocity` and the aligned law's new images (None for the other laws)."""
    if spec.aligned:
        m = np.zeros(np.shape(points)[:-1]) if mirror is None else mirror
        u, m = aligned_velocity(points, spec.shape, m, ALIGN_KEEP)
        return u, np.zeros(np.shape(points)[:-2]), m
    u, u_z = centralized_velocity(points, z, spec.target_d2, spec.virtual_index)
    if spec.jacobi:
        points = np.asarray(points, dtype=float)
        rel = points[..., _NBR, :] - points[..., :, None, :]         # (..., 4, 3, 2)
        u = precondition(rel, u, spec.scale)
    return u, u_z, None


def _asked(spec: FormationSpec, points: np.ndarray, vel: np.ndarray, u_z: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`asked` from the law's velocities ``vel`` [m/s, world] and z's unit-gain rate."""
    nominal = _asked_rate(spec, points, vel, spec.gain * spec.virtual_gain * u_z)
    held = (held_pairs(points, vel, spec.safety_distance, spec.safety_gain) if spec.safe
            else np.zeros(np.shape(points)[:-2] + (6,), dtype=bool))
    return nominal, held


def velocities(spec: FormationSpec, points: np.ndarray, z: np.ndarray | float,
               theta: np.ndarray | None = None, mirror: np.ndarray | None = None
               ) -> Velocities:
    """
    Return every agent's velocity at controlled points ``points`` ``(..., 4, 2)`` and ``z``.

    The law's (after each agent's gain), then each agent's safety filter (when on), in the
    world frame; the robots' limits are applied by :func:`step`.  With the filter and a limit
    on (:attr:`.spec.FormationSpec.limit_first`) the filter sees the limited velocity (a
    unicycle's limits need its headings ``theta`` ``(..., 4)``), and ``pre`` is that factor.
    ``mirror``: the aligned law's images of the step before (:func:`law_velocity`).
    """
    u, u_z, mirror = _law(spec, points, z, mirror)
    g = np.asarray(spec.agent_gains, dtype=float)[:, None]
    vel = spec.gain * g * u                                           # world frame [m/s]
    batch = np.shape(vel)[:-2]              # no filter, no deadlock to judge: 0, none held
    nominal, held = (_asked(spec, points, vel, u_z) if spec.safe
                     else (np.zeros(batch), np.zeros(batch + (6,), dtype=bool)))
    pre = np.ones(np.shape(vel)[:-1])
    if spec.limit_first:
        pre = limit_factors(spec, vel, theta)
        vel = vel * pre[..., None]
    vel, active, infeasible = _filtered(spec, points, vel)
    return Velocities(u, vel, u_z, active, infeasible, nominal, held, pre, mirror)


def step(spec: FormationSpec, robots: np.ndarray, theta: np.ndarray, z: np.ndarray | float,
         dt: float, mirror: np.ndarray | None = None) -> Step:
    """
    One explicit-Euler step of the whole system (batch-capable), as the agents compute it.

    Each agent's velocity is :func:`velocities`' (the law after its gains, then its safety
    filter), then the robots' limits (one factor; the virtual agent's also slows the rate of
    z).  Single integrators move by it; unicycles take it as their hand point's velocity
    (:func:`.kinematics.unicycle_command`, integrated by :func:`.kinematics.unicycle_euler`,
    the simulator's order).

    :param robots: ``(..., 4, 2)`` robot positions [m; world]; theta: ``(..., 4)`` [rad].
    :param z: ``(...)`` virtual coordinate [m] (carried unchanged by the gradient law).
    :param dt: step [s]; ``mirror``: the aligned law's images (:func:`velocities`).
    """
    z = np.asarray(z, dtype=float)
    theta = np.asarray(theta, dtype=float)
    points = controlled_points(robots, theta, spec.kinematics, spec.hand_offset)
    out = velocities(spec, points, z, theta, mirror)
    u, vel, u_z, active, infeasible, nominal, held, pre = out[:8]
    if spec.unicycle:
        body = np.einsum('...iba,...ib->...ia', rotation(theta), vel)   # R(theta_i)^T vel_i
        cmd, s = unicycle_limited(body, spec.hand_offset, spec.max_speed, spec.max_turn_rate)
        robots, theta = unicycle_euler(robots, theta, cmd, dt)
        s = s * pre                                  # z takes both factors (limit_first)
    elif spec.max_speed > 0 or spec.safe:
        s = speed_factor(vel, spec.max_speed)                           # (..., 4)
        robots = robots + dt * vel * s[..., None]
        s = s * pre
    else:                                     # the paper's case, exactly as it always was
        g = np.asarray(spec.agent_gains, dtype=float)[:, None]
        return Step(robots + dt * spec.gain * g * u, theta,
                    z + dt * spec.gain * spec.virtual_gain * u_z, active, infeasible, nominal,
                    held, out.mirror)
    sz = s[..., spec.virtual_agent] if spec.virtual_index is not None else 1.0
    return Step(robots, theta, z + dt * spec.gain * spec.virtual_gain * sz * u_z, active,
                infeasible, nominal, held, out.mirror)


def delayed_step(spec: FormationSpec, robots: np.ndarray, theta: np.ndarray,
                 z: np.ndarray | float, dt: float, queue: deque,
                 mirror: np.ndarray | None = None) -> Step:
    """
    One step of the delayed loop (``loop_delay_steps`` d > 0), batch-capable.

    Every agent computes its command at step k as :func:`step` does, except that with
    ``delay_compensation: own_motion`` it first predicts its own controlled point (and a
    unicycle's heading) over its d pending commands (:func:`.prediction.predict_points`) and
    takes the others as they are at step k.  The command joins ``queue`` (the commands not
    yet integrated, oldest first: single integrators' world-frame velocities after the
    limits, unicycles' (v, omega)); the robots move by the command of step k - d (zero
    before the first).  z is the virtual agent's own number, not delayed:
    z(k+1) = z(k) + dt * gain * virtual_gain * s_v * u_z(k).  What the safety record needs
    (the filter's activity, the law's rate, held pairs) is judged at the measured state, as
    the simulator judges it.
    """
    z = np.asarray(z, dtype=float)
    theta = np.asarray(theta, dtype=float)
    points = controlled_points(robots, theta, spec.kinematics, spec.hand_offset)
    measured = velocities(spec, points, z, theta, mirror)
    vel, u_z, heading, pre = measured.vel, measured.u_z, theta, measured.pre
    images = None if measured.mirror is None else np.array(measured.mirror)
    if spec.compensating and queue:
        hat, heading = predict_points(robots, theta, list(queue), dt, spec.unicycle,
                                      spec.hand_offset)
        vel, pre = np.array(vel), np.array(pre)
        for i in range(4):
            seen = np.array(points)
            seen[..., i, :] = hat[..., i, :]
            own = velocities(spec, seen, z, heading, mirror)
            vel[..., i, :] = own.vel[..., i, :]
            pre[..., i] = own.pre[..., i]
            if images is not None:           # each agent's image, from what it sees
                images[..., i] = own.mirror[..., i]
            if i == spec.virtual_index:
                u_z = own.u_z
    if spec.unicycle:
        body = np.einsum('...iba,...ib->...ia', rotation(heading), vel)   # R(theta_i)^T vel_i
        cmd, s = unicycle_limited(body, spec.hand_offset, spec.max_speed, spec.max_turn_rate)
    else:
        s = speed_factor(vel, spec.max_speed)
        cmd = vel * s[..., None]
    s = s * pre                                      # z takes both factors (limit_first)
    queue.append(cmd)
    applied = queue.popleft() if len(queue) > spec.loop_delay_steps else np.zeros_like(cmd)
    if spec.unicycle:
        robots, theta = unicycle_euler(robots, theta, applied, dt)
    else:
        robots = robots + dt * applied
    sz = s[..., spec.virtual_agent] if spec.virtual_index is not None else 1.0
    return Step(robots, theta, z + dt * spec.gain * spec.virtual_gain * sz * u_z,
                measured.active, measured.infeasible, measured.nominal_rate, measured.held,
                images)


def euler_step(spec: FormationSpec, p: np.ndarray, z: np.ndarray | float,
               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """
    One explicit-Euler step of single integrators (batch-capable): :func:`step`'s positions.

    :param p: ``(..., 4, 2)`` positions [m; world frame]; z: ``(...)`` [m]; dt: step [s].

    :returns: ``(p_next, z_next)`` with the shapes of the inputs.
    """
    out = step(spec, p, np.zeros(np.shape(p)[:-1]), z, dt)
    return out.robots, out.z


def unicycle_step(spec: FormationSpec, p: np.ndarray, theta: np.ndarray, z: np.ndarray | float,
                  dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    One explicit-Euler step of unicycles driven through their hand points: :func:`step`.

    :param p: ``(..., 4, 2)`` robot centres [m; world]; theta: ``(..., 4)`` headings [rad].

    :returns: ``(p_next, theta_next, z_next)``.
    """
    out = step(spec, p, theta, z, dt)
    return out.robots, out.theta, out.z


@dataclass
class SimResult:
    """Outcome of :func:`simulate` (single run, not batched)."""

    converged: bool
    steps: int
    positions: np.ndarray          # (4, 2) final controlled points [m; world frame]
    virtual_z: float               # final z [m]
    distance_errors: np.ndarray    # (6,) signed ||p_i - p_j|| - d_ij [m] (controlled points)
    trajectory: np.ndarray | None  # (steps + 1, 14): points (8), z, headings (4), law
    diverged: bool = False
    headings: np.ndarray | None = None         # (4,) final [rad]
    robot_positions: np.ndarray | None = None  # (4, 2) robot centres [m] (= positions, SI)
    #: Hybrid, lifted law: the first step of the final gradient phase (None: never switched).
    switched_at_step: int | None = None
    #: Lifted law: the first step of the virtual phase (None: never lifted).
    lifted_at_step: int | None = None
    #: The summary's safety keys (:meth:`.safety.SafetyRecord.summary`): closest approach,
    #: the filter's activity, the deadlock (None without one).
    safety: dict | None = None

    @property
    def deadlock(self) -> dict | None:
        """Return the deadlock ``{step, pairs}`` the run ended in, or None."""
        return (self.safety or {}).get('deadlock')

    @property
    def max_abs_distance_error(self) -> float:
        """max_ij |d_ij(p) - d_ij| [m]."""
        return float(np.max(np.abs(self.distance_errors)))


def simulate(spec: FormationSpec, p0: np.ndarray, z0: float, dt: float, max_steps: int,
             tolerance: float = 0.0, record: bool = False,
             headings: np.ndarray | None = None) -> SimResult:
    """
    Run the centralised model from ``(p0, z0)`` until converged or ``max_steps``.

    ``p0`` ``(4, 2)`` are the robots' positions [m; world] and ``headings`` ``(4,)`` their
    headings [rad] (default 0; they change only for unicycles, whose controlled points are
    the hand points).  Converged means max |d_ij(h) - d_ij| <= ``tolerance`` on the
    controlled points h (checked before each step; a zero tolerance disables the early
    stop).  A run whose state (z included) turns non-finite or grows beyond 1e6 times the
    formation's size stops with ``diverged=True``; one that the safety filter holds in a deadlock
    (:class:`.safety.DeadlockWatch`) stops there, with ``deadlock`` set, unless an escape of
    ``deadlock_then`` is left: then the commands from that step on take it.

    With ``loop_delay_steps`` d > 0 each step is :func:`delayed_step`: the command answering
    step k is integrated at step k + d (the lockstep run of the nodes does the same).

    The hybrid law runs the virtual law until the gradient potential of step k's controlled
    points falls below :attr:`FormationSpec.switch_potential`, and the gradient law from step
    k + 1 on (the distributed agents decide with the same one-step delay: the edge errors of
    step k reach the virtual agent with the commands of step k); ``switched_at_step`` is that
    k + 1, and the trajectory's last column the law in force at each step.  The lifted law
    runs the gradient law first and is lifted to the virtual law (z from ``z0`` again) when it
    stalls above that level (:class:`.schedule.LawSchedule`, ``lifted_at_step``).
    """
    robots = np.array(p0, dtype=float).reshape(4, 2)
    theta = np.zeros(4) if headings is None else np.array(headings, dtype=float).reshape(4)
    z = float(z0)
    unicycle = spec.unicycle

    def points() -> np.ndarray:
        return controlled_points(robots, theta, spec.kinematics, spec.hand_offset)

    p = points()
    gradient = spec.with_law(ControlLaw.GRADIENT)
    schedule = (LawSchedule(spec.lifted, spec.switch_potential,
                            window_steps(spec.lift_window, dt)) if spec.switching else None)

    def law_at(k: int) -> FormationSpec:
        if schedule is not None:
            return gradient if schedule.gradient_at(k) else spec
        return spec

    def row(k: int) -> np.ndarray:
        return np.concatenate([p.ravel(), [z], theta, [law_code(law_at(k))]])

    limit = 1e6 * spec.scale
    steps, converged, diverged, traj = 0, False, False, []
    record_safety = SafetyRecord(spec.safety_distance, tolerance, spec.deadlock_then)
    base, stage = spec, 0            # deadlock_then: the escapes taken so far
    record_safety.observe(0, p, robots if unicycle else None)   # SI: robots are the points
    watching = spec.safe             # the deadlock watch (no filter: nothing to judge)
    queue: deque = deque()           # the delayed loop's commands not yet integrated
    mirror = None                    # the aligned law: each agent chooses its image afresh
    # lifted: no lift with a pair this close (the barrier's); nothing to check otherwise
    reach = spec.filter_reach if spec.lifted else None
    while True:
        err = distance_errors(p, spec.d2)
        if tolerance > 0 and np.max(np.abs(err)) <= tolerance:
            converged = True
            break
        lift = None
        if schedule is not None and not schedule.final:
            # decided on p(k), in force from step k + 1; a lift starts z again
            lift = schedule.decide(steps, float(gradient_potential(p, spec.d2)),
                                   reach is not None and bool(near_barrier(p, reach))
                                   ) == 'lift'
        if record:
            traj.append(row(steps))
        if steps >= max_steps:
            break
        if spec.loop_delay_steps > 0:
            out = delayed_step(law_at(steps), robots, theta, z, dt, queue, mirror)
        else:
            out = step(law_at(steps), robots, theta if unicycle else np.zeros(4), z, dt, mirror)
        mirror = out.mirror              # the aligned law's images (None for the others)
        before, z_before = p, z
        robots, z = out.robots, float(out.z)
        if lift:
            z = z0                                    # the virtual phase starts from z0
        if unicycle:
            theta = out.theta
        p = points()
        steps += 1
        if (not (np.all(np.isfinite(p)) and np.isfinite(z))
                or max(np.max(np.abs(p)), abs(z)) > limit):
            diverged = True
            break
        record_safety.observe(steps, p, robots if unicycle else None)
        record_safety.filtered(bool(out.active), bool(out.infeasible))
        if watching and record_safety.watch.update(
                steps, moved_shape(before, p, z - z_before, dt), float(out.nominal_rate),
                float(np.max(np.abs(err))), out.held):
            break
        if watching and record_safety.watch.stage != stage:   # the next escape, from now on
            stage = record_safety.watch.stage
            spec = base.after_deadlocks(stage)
            gradient = spec.with_law(ControlLaw.GRADIENT)
    if record and (converged or diverged or record_safety.watch.deadlock):
        traj.append(row(steps))
    return SimResult(converged, steps, p, z, distance_errors(p, spec.d2),
                     np.array(traj) if record else None, diverged,
                     headings=theta.copy(), robot_positions=robots.copy(),
                     switched_at_step=None if schedule is None else schedule.switched_at,
                     lifted_at_step=None if schedule is None else schedule.lifted_at,
                     safety=record_safety.summary(spec.unicycle))


def hybrid_summary(spec: FormationSpec, switched_at_step: int | None,
                   lifted_at_step: int | None = None) -> dict:
    """
    Return the summary keys of a hybrid or lifted run (none for the other laws).

    ``switched_at_step`` (the first step of the final gradient phase, None if it never
    switched), ``switch_level`` (the c* used [m^4]) and ``switch_margin``; lifted also
    ``lifted_at_step`` (the first virtual-law step, None if it never stalled).
    """
    if not spec.switching:
        return {}
    out = {'switched_at_step': switched_at_step, 'switch_level': spec.critical_value,
           'switch_margin': spec.switch_margin}
    if spec.lifted:
        out['lifted_at_step'] = lifted_at_step
    return out


def law_code(spec: FormationSpec) -> float:
    """Return the trajectory's ``law`` value: 0 virtual (hybrid before the switch), 1 gradient."""
    return 1.0 if spec.virtual_index is None else 0.0
