"""
The simulated worlds behind one interface: ideal kinematics, or MuJoCo physics (no ROS).

A world holds four robots and answers the simulator what it needs, nothing more:

* ``robots`` ``(4, 2)`` [m; world] centres, ``headings`` ``(4,)`` [rad], ``p`` ``(4, 2)``
  the controlled points (the robots themselves, or their hand points);
* ``step(commands, dt)``: hold ``(4, 2)`` commands for one control period ``dt`` [s]
  (body-frame velocities for single integrators, ``(v, omega)`` for differential drive);
* ``all_measurements()`` ``(4, 3, 2)``: each agent's neighbours in its own frame (the
  simulator's contract), ``errors()`` ``(6,)`` [m], ``is_finite()``;
* ``summary()``: what the run's summary adds about the world (its kind, MuJoCo's contacts).

``world: kinematic`` (the default) is :class:`k4_formation_agent.core.world.World`, today's
explicit-Euler integrator; ``world: mujoco`` is :class:`.mujoco_world.MujocoWorld`.  A third
world (a bridge to real robots, another engine) is one more class with these members and
one more branch in :func:`make_world`.
"""

from __future__ import annotations

from typing import Any, Protocol

from k4_formation_agent.core.settings import FormationConfig
from k4_formation_agent.core.world import World
import numpy as np

from .mujoco_world import MujocoWorld

__all__ = ['SimWorld', 'make_world']


class SimWorld(Protocol):
    """What the simulator asks of a world (see the module docstring)."""

    robots: np.ndarray
    headings: np.ndarray
    p: np.ndarray

    def step(self, commands: np.ndarray, dt: float) -> None: ...
    def all_measurements(self) -> np.ndarray: ...
    def errors(self) -> np.ndarray: ...
    def is_finite(self) -> bool: ...
    def summary(self) -> dict[str, Any]: ...


def make_world(cfg: FormationConfig) -> SimWorld:
    """Build the world the scenario names (``world``), at its initial positions."""
    spec, sim = cfg.spec, cfg.sim
    if cfg.world.kind == 'mujoco':
        return MujocoWorld(cfg.world, sim.initial_positions, sim.headings, spec.d2,
                           spec.hand_offset, sim.dt)
    return World(sim.initial_positions, sim.headings, spec.d2, spec.kinematics,
                 spec.hand_offset)
