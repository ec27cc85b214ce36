"""
One agent's command: the law's velocity after its gain, its safety filter, its robot's limits.

What an agent computes from its unit-gain law ``u`` (:func:`.laws.agent_control`) and its
measurements, all in its own frame: the nominal velocity ``gain * agent_gain * u`` [m/s];
then, with ``safety_distance`` > 0, the safety layer (:func:`.safety.safe_commands`: the
deadlock escape's term, then the filter); then the robot's limits (:mod:`.kinematics`: one
factor keeping the direction; a unicycle takes the result as its hand point's velocity,
``(v, omega)``), here in plain Python floats for one agent (``tests/test_robots.py`` checks
it against :mod:`.kinematics`).  The centralised model does the same for all agents at once
(:func:`.model.velocities` and :func:`.model.step`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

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
    vel = spec.gain * spec.agent_gains[agent] * np.asarray(u, dtype=float)
    active = infeasible = False
    if spec.safe:
        vel, active, infeasible = safe_commands(vel, rel, spec.safety_distance,
                                                spec.safety_gain, spec.deadlock_escape)
        active, infeasible = bool(active), bool(infeasible)
    vx, vy = float(vel[0]), float(vel[1])
    if spec.unicycle:            # (v, omega) = s (u_x, u_y / l), as kinematics.unicycle_limited
        v, w = vx, vy / spec.hand_offset
        s = min(_factor(spec.max_speed, abs(v)), _factor(spec.max_turn_rate, abs(w)))
        return AgentCommand(np.array([s * v, s * w]), s, active, infeasible)
    if spec.max_speed <= 0:
        return AgentCommand(vel, 1.0, active, infeasible)
    s = _factor(spec.max_speed, float(np.hypot(vx, vy)))   # as kinematics.speed_factor
    return AgentCommand(s * vel, s, active, infeasible)


def _factor(limit: float, magnitude: float) -> float:
    """Return min(1, limit / magnitude), 1 where the limit is off: kinematics.limit_factor."""
    if limit <= 0 or magnitude <= limit:
        return 1.0
    return limit / max(magnitude, limit)
