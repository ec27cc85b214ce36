"""
One agent's command: the law's velocity after its gain, its safety filter, its robot's limits.

What an agent computes from its unit-gain law ``u`` (:func:`.laws.agent_control`) and its
measurements, all in its own frame: the nominal velocity ``gain * agent_gain * u`` [m/s]
(with ``preconditioner: jacobi``, ``u`` first multiplied by its block Jacobi metric,
:func:`.laws.precondition`, from the same measurements);
with the filter and a limit on, that velocity limited (the filter then sees what the robot
would do, and acts only where a collision is near: :attr:`.spec.FormationSpec.limit_first`);
then, with ``safety_distance`` > 0, the safety layer (:func:`.safety.safe_commands`: the
deadlock escape's term, then the filter); then the robot's limits (:mod:`.kinematics`: one
factor keeping the direction; a unicycle takes the result as its hand point's velocity,
``(v, omega)``; the two factors' product is what the virtual agent also applies to the rate
of z), here in plain Python floats for one agent (``tests/test_robots.py`` checks
it against :mod:`.kinematics`).  The centralised model does the same for all agents at once
(:func:`.model.velocities` and :func:`.model.step`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .laws import precondition
from .safety import safe_commands
from .spec import FormationSpec

__all__ = ['AgentCommand', 'agent_command']


class AgentCommand(NamedTuple):
    """One agent's command and what shaped it."""

    command: np.ndarray   # (2,) single integrator: (vx, vy) [m/s]; unicycle: (v, omega)
    factor: float         # the limits' factor in (0, 1] (the virtual agent slows z with it)
    active: bool          # the safety filter changed the command
    infeasible: bool      # the safety constraints had no common solution (least violating)


def agent_command(spec: FormationSpec, agent: int, u: np.ndarray,
                  rel: np.ndarray) -> AgentCommand:
    """
    Return agent ``agent``'s (0-based) command for its unit-gain law ``u`` ``(2,)``.

    ``rel`` ``(3, 2)`` [m] are its measurements (neighbours' controlled points relative to
    its own, in its own frame), which the safety filter needs.
    """
    u = np.asarray(u, dtype=float)
    if spec.jacobi:
        u = precondition(rel, u, spec.scale)
    vel = spec.gain * spec.agent_gains[agent] * u
    active = infeasible = False
    pre = 1.0
    if spec.limit_first:          # the filter sees what the robot would do: limited first
        pre = _limits(spec, float(vel[0]), float(vel[1]))
        vel = pre * vel
    if spec.safe:
        vel, active, infeasible = safe_commands(vel, rel, spec.safety_distance,
                                                spec.safety_gain, spec.deadlock_escape)
        active, infeasible = bool(active), bool(infeasible)
    vx, vy = float(vel[0]), float(vel[1])
    if spec.unicycle:            # (v, omega) = s (u_x, u_y / l), as kinematics.unicycle_limited
        v, w = vx, vy / spec.hand_offset
        s = _limits(spec, vx, vy)
        return AgentCommand(np.array([s * v, s * w]), s * pre, active, infeasible)
    if spec.max_speed <= 0:
        return AgentCommand(vel, 1.0, active, infeasible)
    s = _limits(spec, vx, vy)
    return AgentCommand(s * vel, s * pre, active, infeasible)


def _limits(spec: FormationSpec, vx: float, vy: float) -> float:
    """Return the robot's limit factor for the body-frame velocity ``(vx, vy)`` [m/s]."""
    if spec.unicycle:            # as kinematics.unicycle_limited: (v, omega) = (vx, vy / l)
        return min(_factor(spec.max_speed, abs(vx)),
                   _factor(spec.max_turn_rate, abs(vy / spec.hand_offset)))
    return _factor(spec.max_speed, float(np.hypot(vx, vy)))   # as kinematics.speed_factor


def _factor(limit: float, magnitude: float) -> float:
    """Return min(1, limit / magnitude), 1 where the limit is off: kinematics.limit_factor."""
    if limit <= 0 or magnitude <= limit:
        return 1.0
    return limit / max(magnitude, limit)
