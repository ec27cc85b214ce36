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
of z): the scalar tier's :func:`.scalar.command`, in plain floats for one agent
(``tests/test_scalar.py`` checks it against the array tier, :mod:`.kinematics` and
:mod:`.barrier`).  The centralised model does the same for all agents at once
(:func:`.model.velocities` and :func:`.model.step`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import scalar
from .laws import JACOBI_DAMPING
from .safety import components, escape_cap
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
    its own, in its own frame), which the metric and the safety filter need (None: neither
    is on).
    """
    rx, ry = _NOWHERE if rel is None else components(rel)
    args = _arguments(spec)
    vx, vy, s, pre, active, infeasible = scalar.command(
        float(u[0]), float(u[1]), rx, ry, spec.gain * spec.agent_gains[agent], *args)
    if spec.unicycle:            # (v, omega) = s (u_x, u_y / l), as kinematics.unicycle_limited
        return AgentCommand(np.array([s * vx, s * (vy / spec.hand_offset)]), s * pre, active,
                            infeasible)
    return AgentCommand(np.array([s * vx, s * vy]), s * pre, active, infeasible)


_NOWHERE = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
#: :func:`_arguments` per spec (a spec holds arrays, so it cannot be a key itself); the spec is
#: kept with them, so its id is not reused while it is here.
_ARGS: dict[int, tuple[FormationSpec, tuple]] = {}


def _arguments(spec: FormationSpec) -> tuple:
    """Return the spec's settings of :func:`.scalar.command` after the gain (once a spec)."""
    hit = _ARGS.get(id(spec))
    if hit is not None and hit[0] is spec:
        return hit[1]
    if len(_ARGS) >= 16:
        _ARGS.clear()
    s2 = float(spec.scale) ** 2
    safe = bool(spec.safe)
    escape = spec.deadlock_escape if safe else 'none'
    args = (bool(spec.jacobi), s2, JACOBI_DAMPING * s2, bool(spec.limit_first),
            float(spec.safety_distance) if safe else 0.0,
            float(spec.safety_gain) if safe else 0.0, scalar.ESCAPE_CODE[escape],
            escape_cap(escape, spec.safety_distance, spec.safety_gain),
            bool(spec.unicycle), float(spec.max_speed),
            float(spec.max_turn_rate) if spec.unicycle else 0.0,
            float(spec.hand_offset) if spec.unicycle else 1.0)
    _ARGS[id(spec)] = (spec, args)
    return args
