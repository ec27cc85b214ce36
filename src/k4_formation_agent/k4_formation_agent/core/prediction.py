"""
Each agent's own motion over the loop's delay: the prediction behind ``delay_compensation``.

A measurement describes the world at its stamp t; the command an agent computes from it
acts later still.  With a whole-loop delay D (measurement age plus command latency), the
world at t has not yet integrated the agent's commands of the last D before t (they act in
the world over [t, t + D)), and the new command takes effect at t + D.  Under a constant
delay the command in force in the world at t + s is the one the agent sent for t + s - D,
so its own motion from the measured state to the moment its new command acts is

    Delta = integral over [t - D, t) of c(tau) d tau,

``c(tau)`` the agent's latest command stamped at or before tau (zero before its first),
integrated as the world integrates it.  ``own_motion`` compensation takes its neighbours'
relative positions against that predicted own point (and, for a unicycle, in its predicted
frame, since its heading turns too); neighbours are used as measured.  With D = 0 the
window is empty and nothing changes.

Everything is in the agent's own frame: a single integrator's body frame does not turn, so
the prediction is a sum of its body-frame commands; a unicycle's is the explicit-Euler
integration of its (v, omega) from its hand point, heading 0, centre at (-l, 0).
:func:`predict_points` is the same prediction for every agent of a batch in the world
frame (the centralised model).  Numpy only.
"""

from __future__ import annotations

from bisect import bisect_right
import math

import numpy as np

from .kinematics import hand_points, unicycle_euler

__all__ = ['CommandLog', 'compensate', 'predict_points']


class CommandLog:
    """
    One agent's commands by the stamp of the step each answers [ns], for the prediction.

    :param horizon_ns: how far back a window may reach [ns]; older entries are dropped
        (the last one before the horizon is kept: it may still be in force).
    """

    def __init__(self, horizon_ns: int) -> None:
        self.horizon_ns = int(horizon_ns)
        self._stamps: list[int] = []
        self._commands: list[np.ndarray] = []

    def __len__(self) -> int:
        """Count the commands held."""
        return len(self._stamps)

    def clear(self) -> None:
        """Forget every command (a new run, or the simulator went back in time)."""
        self._stamps.clear()
        self._commands.clear()

    def add(self, stamp_ns: int, command: np.ndarray) -> None:
        """
        Record the command ``(2,)`` sent for ``stamp_ns`` (the world's units: m/s or v, omega).

        A command for a stamp already held replaces it (the zero an agent sends when it
        stops is stamped as its last answer, and the world then holds the zero).
        """
        c = np.array(command, dtype=float).reshape(2)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            k = bisect_right(self._stamps, stamp_ns)
            if k and self._stamps[k - 1] == stamp_ns:
                self._commands[k - 1] = c
                return
            self._stamps.insert(k, stamp_ns)
            self._commands.insert(k, c)
        else:
            self._stamps.append(stamp_ns)
            self._commands.append(c)
        cut = bisect_right(self._stamps, stamp_ns - self.horizon_ns) - 1
        if cut > 0:                       # keep the one in force at the horizon
            del self._stamps[:cut]
            del self._commands[:cut]

    def window(self, t_ns: int, delay_ns: int, dt_ns: int = 0, dt: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the commands in force over ``[t - D, t)`` and how long each: ``(c (n, 2), h (n,))``.

        ``h`` [s]; a duration of exactly ``dt_ns`` is given as ``dt`` itself (the simulator
        integrates ``dt``, not its nanosecond rounding).  Before the first command nothing
        moves (no entry).
        """
        start, end = t_ns - delay_ns, t_ns
        if delay_ns <= 0 or not self._stamps:
            return np.zeros((0, 2)), np.zeros(0)
        k = max(bisect_right(self._stamps, start) - 1, 0)
        cmds, durations = [], []
        for n in range(k, len(self._stamps)):
            s = self._stamps[n]
            if s >= end:
                break
            a = max(s, start)
            b = min(self._stamps[n + 1], end) if n + 1 < len(self._stamps) else end
            if b <= a:
                continue
            cmds.append(self._commands[n])
            durations.append(dt if dt_ns and b - a == dt_ns else (b - a) * 1e-9)
        if not cmds:
            return np.zeros((0, 2)), np.zeros(0)
        return np.array(cmds), np.array(durations)


def _unicycle_motion(commands: np.ndarray, durations: np.ndarray, hand_offset: float
                     ) -> tuple[np.ndarray, float]:
    """Return the hand point ``(2,)`` and heading [rad] after the commands, from (0, 0), 0."""
    x, y, phi = -hand_offset, 0.0, 0.0          # the robot centre, in the hand point's frame
    for (v, w), h in zip(commands, durations):
        x, y, phi = x + h * v * math.cos(phi), y + h * v * math.sin(phi), phi + h * w
    return np.array([x + hand_offset * math.cos(phi), y + hand_offset * math.sin(phi)]), phi


def compensate(rel: np.ndarray, commands: np.ndarray, durations: np.ndarray,
               unicycle: bool = False, hand_offset: float = 0.1) -> np.ndarray:
    """
    Return the measurements ``(3, 2)`` taken against the agent's predicted own point.

    :param rel: ``(3, 2)`` [m; the agent's body frame at the measurement's stamp]: its
        neighbours' controlled points relative to its own.
    :param commands: ``(n, 2)`` its commands in force over the window, oldest first
        (:meth:`CommandLog.window`): body-frame velocities [m/s] of a single integrator, or a
        unicycle's (v [m/s], omega [rad/s]).
    :param durations: ``(n,)`` how long each acts [s].
    :param unicycle: the agent is a unicycle (its hand point is controlled, it turns).
    :param hand_offset: l [m] of a unicycle's hand point.

    :returns: the same array when the window is empty; otherwise the neighbours relative to
        the predicted own point, in the predicted body frame (a unicycle's turns with it).
    """
    if len(durations) == 0:
        return rel
    r = np.asarray(rel, dtype=float)
    if not unicycle:
        moved = np.zeros(2)
        for c, h in zip(commands, durations):
            moved = moved + h * c
        return r - moved
    hand, phi = _unicycle_motion(commands, durations, hand_offset)
    c, s = math.cos(phi), math.sin(phi)
    d = r - hand
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)


def predict_points(robots: np.ndarray, theta: np.ndarray, pending: list[np.ndarray], dt: float,
                   unicycle: bool, hand_offset: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Every agent's predicted controlled point and heading after its pending commands (world).

    :param robots: ``(..., 4, 2)`` robot positions [m; world]; theta ``(..., 4)`` [rad].
    :param pending: the commands not yet integrated, oldest first, each ``(..., 4, 2)``: a
        single integrator's world-frame velocity [m/s] (its frame does not turn), a
        unicycle's (v, omega); each acts for ``dt``.
    :returns: ``(points (..., 4, 2), theta (..., 4))``: where each agent's controlled point
        and heading will be when its next command takes effect, if nothing else moved.
    """
    p = np.asarray(robots, dtype=float)
    th = np.asarray(theta, dtype=float)
    if unicycle:
        for c in pending:
            p, th = unicycle_euler(p, th, c, dt)
        return hand_points(p, th, hand_offset), th
    for c in pending:
        p = p + dt * c
    return p, th
