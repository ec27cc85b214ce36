"""
The simulated world: true positions, hidden headings, body-frame measurements (numpy only).

Agent i's body frame has its x-axis at heading theta_i in the world frame, so a world vector
w reads ``R(theta_i)^T w`` in that frame and a body-frame command v moves the agent by
``R(theta_i) v`` in the world.  The simulator node owns one :class:`World`.
"""

from __future__ import annotations

import numpy as np

from .geometry import distance_errors, neighbours

__all__ = ['World', 'rotation']


def rotation(theta: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` for angles ``theta`` [rad]."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


class World:
    """
    Single-integrator kinematics of four agents with hidden headings.

    :param positions: ``(4, 2)`` initial positions [m; world frame].
    :param headings: ``(4,)`` body-frame headings [rad] (constant: the agents do not turn).
    :param d2: ``(6,)`` desired squared distances [m^2], for error reporting.
    """

    def __init__(self, positions: np.ndarray, headings: np.ndarray, d2: np.ndarray) -> None:
        self.p = np.array(positions, dtype=float).reshape(4, 2)
        self.headings = np.array(headings, dtype=float).reshape(4)
        self._rot = rotation(self.headings)               # (4, 2, 2) body -> world
        self.d2 = np.asarray(d2, dtype=float)
        self._nbr = np.array([neighbours(i) for i in range(4)])  # (4, 3)

    def all_measurements(self) -> np.ndarray:
        """
        Return every agent's measurements ``(4, 3, 2)`` [m; each agent's body frame].

        Row i holds p_j - p_i for agent i's neighbours j in ascending order, rotated into
        agent i's frame.
        """
        rel = self.p[self._nbr] - self.p[:, None, :]       # (4, 3, 2) world frame
        return np.einsum('ikb,iba->ika', rel, self._rot)   # R_i^T applied to each row

    def step(self, velocities_body: np.ndarray, dt: float) -> None:
        """Integrate ``p_i += dt * R(theta_i) v_i`` for ``velocities_body`` ``(4, 2)`` [m/s]."""
        v = np.asarray(velocities_body, dtype=float).reshape(4, 2)
        self.p += dt * np.einsum('iab,ib->ia', self._rot, v)

    def errors(self) -> np.ndarray:
        """Signed distance errors ``(6,)`` [m] in edge order."""
        return distance_errors(self.p, self.d2)

    def is_finite(self) -> bool:
        """Tell whether every coordinate is still finite."""
        return bool(np.all(np.isfinite(self.p)))
