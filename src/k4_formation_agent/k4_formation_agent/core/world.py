"""
The simulated world: true poses, hidden headings, body-frame measurements (numpy only).

Agent i's body frame has its x-axis at heading theta_i in the world frame, so a world vector
w reads ``R(theta_i)^T w`` in that frame and a body-frame command v moves the agent by
``R(theta_i) v`` in the world.  The simulator node owns one :class:`World`.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import distance_errors, neighbours
from .kinematics import hand_points, Kinematics, unicycle_euler

__all__ = ['World', 'body_measurements', 'controlled_points', 'rotation']

_NBR = np.array([neighbours(i) for i in range(4)])  # (4, 3)


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` for angles ``theta`` [rad]."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def controlled_points(robots: np.ndarray, headings: np.ndarray, kinematics: Kinematics,
                      hand_offset: float) -> np.ndarray:
    """Return the controlled points ``(..., 4, 2)`` [m; world]: robots or hand points."""
    if Kinematics(kinematics) is Kinematics.UNICYCLE:
        return hand_points(robots, headings, hand_offset)
    return np.asarray(robots, dtype=float)


def body_measurements(points: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """
    Every agent's measurements ``(4, 3, 2)`` [m; each agent's body frame].

    :param points: ``(4, 2)`` controlled points [m; world frame].
    :param headings: ``(4,)`` body-frame headings [rad].

    Row i holds ``R(theta_i)^T (h_j - h_i)`` for agent i's neighbours j in ascending order:
    the simulator's and the pose bridge's one contract.
    """
    p = np.asarray(points, dtype=float).reshape(4, 2)
    rel = p[_NBR] - p[:, None, :]                                  # (4, 3, 2) world frame
    return np.einsum('ikb,iba->ika', rel, rotation(headings))     # R_i^T applied to each row


class World:
    """
    Kinematics of four robots with hidden headings (single integrators or unicycles).

    :param positions: ``(4, 2)`` initial robot positions [m; world frame].
    :param headings: ``(4,)`` initial headings [rad] of the robots' body frames (constant for
        single integrators, which do not turn).
    :param d2: ``(6,)`` desired squared distances [m^2], for error reporting.
    :param kinematics: :class:`.kinematics.Kinematics` (default single integrator).
    :param hand_offset: unicycles: l [m] of the controlled hand point ahead of the centre.

    The controlled points (:attr:`points`) are the robots themselves for single integrators
    and the hand points for unicycles; measurements and errors refer to them.
    """

    def __init__(self, positions: np.ndarray, headings: np.ndarray, d2: np.ndarray,
                 kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR,
                 hand_offset: float = 0.1) -> None:
        self.robots = np.array(positions, dtype=float).reshape(4, 2)
        self.headings = np.array(headings, dtype=float).reshape(4)
        self.kinematics = Kinematics(kinematics)
        self.unicycle = self.kinematics is Kinematics.UNICYCLE
        self.hand_offset = float(hand_offset)
        self._rot = rotation(self.headings)               # (4, 2, 2) body -> world
        self.d2 = np.asarray(d2, dtype=float)
        self._update_points()

    def _update_points(self) -> None:
        self.p = controlled_points(self.robots, self.headings, self.kinematics,
                                   self.hand_offset)

    @property
    def points(self) -> np.ndarray:
        """Return the controlled points ``(4, 2)`` [m; world frame]."""
        return self.p

    def all_measurements(self) -> np.ndarray:
        """
        Return every agent's measurements ``(4, 3, 2)`` [m; each agent's body frame].

        Row i holds h_j - h_i (controlled points) for agent i's neighbours j in ascending
        order, rotated into agent i's frame.
        """
        rel = self.p[_NBR] - self.p[:, None, :]            # (4, 3, 2) world frame
        return np.einsum('ikb,iba->ika', rel, self._rot)   # R_i^T applied to each row

    def step(self, commands: np.ndarray, dt: float) -> None:
        """
        Integrate one step of ``commands`` ``(4, 2)`` (explicit Euler, zero-order hold).

        Single integrators: body-frame velocities [m/s], ``p_i += dt * R(theta_i) v_i``.
        Unicycles: ``(v [m/s], omega [rad/s])`` by :func:`.kinematics.unicycle_euler`.
        """
        c = np.asarray(commands, dtype=float).reshape(4, 2)
        if self.unicycle:
            self.robots, self.headings = unicycle_euler(self.robots, self.headings, c, dt)
            self._rot = rotation(self.headings)
        else:
            self.robots = self.robots + dt * np.einsum('iab,ib->ia', self._rot, c)
        self._update_points()

    def errors(self) -> np.ndarray:
        """Signed distance errors ``(6,)`` [m] of the controlled points in edge order."""
        return distance_errors(self.p, self.d2)

    def is_finite(self) -> bool:
        """Tell whether every coordinate is still finite."""
        # twelve floats: Python's isfinite on a list is a fifth of numpy's cost per step
        return (all(map(math.isfinite, self.robots.ravel().tolist()))
                and all(map(math.isfinite, self.headings.tolist())))

    def summary(self) -> dict:
        """Return what the run's summary adds about this world: its kind."""
        return {'world': 'kinematic'}
