"""
Robot kinematics and limits: what turns the law's velocity into a robot's command (numpy only).

Two kinematics share one law.  The law gives each agent a velocity u_i [m/s] for its
*controlled point* (body frame of that agent):

* ``single_integrator`` (the paper): the controlled point is the robot; it takes
  ``u_i`` as ``twist.linear.x/y``.
* ``unicycle`` (a differential-drive base): the controlled point is the *hand point*
  ``h_i = p_i + l (cos theta_i, sin theta_i)`` at ``hand_offset`` l > 0 ahead of the robot
  centre p_i.  In continuous time it is an exact single integrator,
  ``dh_i/dt = R(theta_i) (v, l omega)``, so the command ``v = u_x``, ``omega = u_y / l``
  (``twist.linear.x`` and ``twist.angular.z``) moves it with velocity u_i.

Speed limits.  Every command is scaled by one positive factor that keeps its direction:
``s = min(1, max_speed/|u|)`` for a single integrator and
``s = min(1, max_speed/|v|, max_turn_rate/|omega|)`` for a unicycle (a limit of 0 is off).
The controlled point then moves with ``s_i u_i``: a positive, state-dependent factor per
agent.  The virtual agent v applies its own factor ``s_v`` to its whole state, its planar
velocity and the rate of its virtual coordinate z alike (z itself is not limited).  This
keeps every equilibrium (``s_i u_i = 0`` iff ``u_i = 0``), keeps the potential
non-increasing (``dV/dt = -sum_i s_i k_i |grad_i V|^2 - s_v k_z |grad_z V|^2``) and, because
``u`` is continuous and zero at an equilibrium, the limit is inactive in a neighbourhood of
it: there the limited system *is* the unlimited one, with the same linearisation and
stability type.

Why z takes the virtual agent's factor (measured): with z left at full rate while the robots
crawl at 0.5 m/s, z collapses towards 0 far from the target (to 1e-254 from random starts on
the paper's example) and the run stalls near the gradient law's saddles: 14 of 30 random
starts converged within 30,000 steps.  With z scaled by ``s_v``, 30 of 30 converged (median
1,146 steps).
"""

from __future__ import annotations

from enum import Enum

import numpy as np

__all__ = ['Kinematics', 'hand_points', 'limit_factor', 'limit_speed', 'speed_factor',
           'unicycle_command', 'unicycle_euler', 'unicycle_factor', 'unicycle_limited']


class Kinematics(str, Enum):
    """How a robot takes its command."""

    SINGLE_INTEGRATOR = 'single_integrator'
    UNICYCLE = 'unicycle'


def limit_factor(limit: float, magnitude: np.ndarray) -> np.ndarray:
    """Return min(1, limit/magnitude) elementwise; 1 where the limit is off (0)."""
    m = np.asarray(magnitude, dtype=float)
    if limit <= 0:
        return np.ones_like(m)
    return np.where(m > limit, limit / np.maximum(m, limit), 1.0)


def speed_factor(u: np.ndarray, max_speed: float) -> np.ndarray:
    """
    Factor ``min(1, max_speed/|u|)`` ``(...)`` of velocities ``u`` ``(..., 2)`` [m/s].

    ``max_speed`` [m/s]; 0 means unlimited (factor 1).
    """
    u = np.asarray(u, dtype=float)
    # sqrt(x^2 + y^2), not hypot: the scalar tier's figure to the bit (math.hypot and numpy's
    # differ in the last bit; both of these are correctly rounded operations)
    return limit_factor(max_speed, np.sqrt(u[..., 0] * u[..., 0] + u[..., 1] * u[..., 1]))


def limit_speed(u: np.ndarray, max_speed: float) -> np.ndarray:
    """Velocities ``u`` ``(..., 2)`` [m/s] scaled to at most ``max_speed`` (0: unchanged)."""
    u = np.asarray(u, dtype=float)
    if max_speed <= 0:
        return u
    return u * speed_factor(u, max_speed)[..., None]


def unicycle_command(u_body: np.ndarray, hand_offset: float, max_speed: float = 0.0,
                     max_turn_rate: float = 0.0) -> np.ndarray:
    """
    Unicycle command ``(..., 2)`` = (v [m/s], omega [rad/s]) moving the hand point with u.

    :param u_body: ``(..., 2)`` hand-point velocity [m/s; robot body frame].
    :param hand_offset: l [m] > 0, the hand point's distance ahead of the robot centre.
    :param max_speed: limit on |v| [m/s]; 0 = unlimited.
    :param max_turn_rate: limit on |omega| [rad/s]; 0 = unlimited.

    :returns: ``(v, omega) * s`` with the one factor
        ``s = min(1, max_speed/|v|, max_turn_rate/|omega|)``.
    """
    return unicycle_limited(u_body, hand_offset, max_speed, max_turn_rate)[0]


def unicycle_factor(u_body: np.ndarray, hand_offset: float, max_speed: float = 0.0,
                    max_turn_rate: float = 0.0) -> np.ndarray:
    """Return the one factor ``(...)`` of :func:`unicycle_command` (1 when no limit binds)."""
    return unicycle_limited(u_body, hand_offset, max_speed, max_turn_rate)[1]


def unicycle_limited(u_body: np.ndarray, hand_offset: float, max_speed: float = 0.0,
                     max_turn_rate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(command (..., 2), factor (...))`` of :func:`unicycle_command` at once."""
    u = np.asarray(u_body, dtype=float)
    v = u[..., 0]
    w = u[..., 1] / hand_offset
    s = np.minimum(limit_factor(max_speed, np.abs(v)), limit_factor(max_turn_rate, np.abs(w)))
    return np.stack([s * v, s * w], axis=-1), s


def hand_points(p: np.ndarray, theta: np.ndarray, hand_offset: float) -> np.ndarray:
    """Hand points ``p + l (cos theta, sin theta)`` ``(..., 4, 2)`` [m; world frame]."""
    t = np.asarray(theta, dtype=float)
    return np.asarray(p, dtype=float) + hand_offset * np.stack([np.cos(t), np.sin(t)], -1)


def unicycle_euler(p: np.ndarray, theta: np.ndarray, command: np.ndarray,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """
    One explicit-Euler zero-order-hold step of unicycles, all from the state of step k.

    ``x += dt v cos theta``, ``y += dt v sin theta``, ``theta += dt omega``.

    :param p: ``(..., 4, 2)`` robot centres [m; world]; theta: ``(..., 4)`` headings [rad].
    :param command: ``(..., 4, 2)`` (v [m/s], omega [rad/s]).
    :param dt: step [s].

    :returns: ``(p_next, theta_next)``.
    """
    c = np.asarray(command, dtype=float)
    t = np.asarray(theta, dtype=float)
    v, w = c[..., 0], c[..., 1]
    step = np.stack([v * np.cos(t), v * np.sin(t)], axis=-1)
    return np.asarray(p, dtype=float) + dt * step, t + dt * w
