"""
One agent's command: the law's velocity after its gain, its safety filter, its robot's limits.

What an agent computes from its unit-gain law ``u`` (:func:`.laws.agent_control`) and its
measurements, all in its own frame: the nominal velocity ``gain * agent_gain * u`` [m/s];
then, with ``safety_distance`` > 0, the safety layer (:func:`.safety.safe_commands`: the
deadlock escape's term, then the filter);
then the robot's limits (:mod:`.kinematics`: one factor keeping the direction; a unicycle
takes the result as its hand point's velocity, ``(v, omega)``).  The centralised model does
the same for all agents at once (:func:`.model.velocities` and :func:`.model.step`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .kinematics import speed_factor, unicycle_limited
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
    if spec.unicycle:
        cmd, s = unicycle_limited(vel, spec.hand_offset, spec.max_speed, spec.max_turn_rate)
        return AgentCommand(cmd, float(s), active, infeasible)
    if spec.max_speed <= 0:
        return AgentCommand(vel, 1.0, active, infeasible)
    s = float(speed_factor(vel, spec.max_speed))
    return AgentCommand(s * vel, s, active, infeasible)
