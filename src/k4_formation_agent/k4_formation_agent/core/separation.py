"""
What a run records about safety: pair distances, the closest approach, deadlocks (numpy only).

The model (:func:`.model.simulate`), the simulator's run and the basin study use the same
records: :func:`pair_distances`; :class:`SafetyRecord` (the closest approach of the
controlled points, and of the robot centres for unicycles; how many steps the safety layer
changed a command or had no solution); :class:`DeadlockWatch` (a formation the barrier holds
while its law pushes, judged on the shape: :func:`shape_rate`, :func:`held_pairs`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ['DEADLOCK_RATIO', 'DEADLOCK_STEPS', 'DeadlockWatch', 'SafetyRecord', 'held_pairs',
           'moved_shape', 'near_barrier', 'pair_distances', 'pairs_text', 'shape_rate',
           'stalled']

#: A deadlock: the formation moves at less than this fraction of the speed its law asks for...
DEADLOCK_RATIO = 1e-3
#: ... for this many consecutive steps, with the distance errors above tolerance and the
#: barrier holding a pair (:func:`held_pairs`).
DEADLOCK_STEPS = 100
_I = np.array([0, 0, 0, 1, 1, 2])
_J = np.array([1, 2, 3, 2, 3, 3])


def pairs_text(pairs: list[list[int]]) -> str:
    """Return held pairs ``[[i, j], ...]`` (agents 1-4) as the logs write them: ``1-4, 2-3``."""
    return ', '.join(f'{i}-{j}' for i, j in pairs)


def stalled(rate: np.ndarray | float, nominal: np.ndarray | float, max_error: np.ndarray | float,
            held: np.ndarray, tolerance: float) -> np.ndarray:
    """
    Tell whether a formation was held over a stretch of the run ``(...)``: the deadlock test.

    ``rate`` [m/s]: how fast the shape changed over the stretch; ``nominal`` [m/s], the rate
    the law asked at its start, ``max_error`` [m] the largest distance error there and ``held``
    ``(..., 6)`` the pairs the barrier held there.  Held: the shape moved at less than
    :data:`DEADLOCK_RATIO` of the asked rate, the errors above ``tolerance``, some pair held.
    :class:`DeadlockWatch` tests every step; the basin study every 50 steps (its ``chunk``).
    """
    return ((np.asarray(rate) < DEADLOCK_RATIO * np.asarray(nominal))
            & (np.asarray(max_error) > tolerance) & np.any(held, axis=-1))


def shape_rate(points: np.ndarray, vel: np.ndarray, z_rate: np.ndarray | float = 0.0
               ) -> np.ndarray:
    """
    Return how fast velocities ``vel`` change the shape ``(...)`` [m/s].

    ``sqrt(sum_ij ((v_j - v_i) . r_ij / |r_ij|)^2 + z_rate^2)`` over the six edges, for points
    ``(..., 4, 2)`` [m] and velocities ``(..., 4, 2)`` [m/s] in one frame: rigid motions
    (translation, rotation) change no distance and count zero; ``z_rate`` [m/s] is the
    virtual coordinate's rate.
    """
    p = np.asarray(points, dtype=float)
    v = np.asarray(vel, dtype=float)
    r = p[..., _J, :] - p[..., _I, :]
    dv = v[..., _J, :] - v[..., _I, :]
    n = np.sqrt(np.maximum(np.einsum('...kd,...kd->...k', r, r), 1e-300))
    rate = np.einsum('...kd,...kd->...k', dv, r) / n
    return np.sqrt(np.sum(rate * rate, axis=-1) + np.asarray(z_rate, dtype=float) ** 2)


def held_pairs(points: np.ndarray, vel: np.ndarray, safety_distance: float,
               safety_gain: float) -> np.ndarray:
    """
    Tell which pairs ``(..., 6)`` (edge order) the barrier holds for nominal velocities ``vel``.

    A pair is held when either of its agents pushes towards the other faster than its half
    of the barrier allows (``r_ij . v_i > (gamma / 4) (|r_ij|^2 - D^2)``): the safety layer
    changes that agent's command because of that neighbour.
    """
    p = np.asarray(points, dtype=float)
    v = np.asarray(vel, dtype=float)
    r = p[..., _J, :] - p[..., _I, :]                      # from i to j
    bound = 0.25 * safety_gain * (np.einsum('...kd,...kd->...k', r, r) - safety_distance ** 2)
    push_i = np.einsum('...kd,...kd->...k', r, v[..., _I, :])
    push_j = -np.einsum('...kd,...kd->...k', r, v[..., _J, :])
    return (push_i > bound) | (push_j > bound)


def moved_shape(before: np.ndarray, after: np.ndarray, dz: float, dt: float) -> float:
    """Return the shape's rate of change [m/s] over one step from ``before`` to ``after``."""
    dd = pair_distances(after) - pair_distances(before)
    return math.sqrt(float(np.sum(dd * dd)) + dz * dz) / dt


def near_barrier(points: np.ndarray, reach: float | None) -> np.ndarray:
    """
    Tell whether a pair of ``points`` ``(..., 4, 2)`` [m, any one frame] is closer than ``reach``.

    ``reach`` is the filter's :attr:`.spec.FormationSpec.filter_reach` (None: never near).  An
    agent passes itself at the origin and its three measurements: the six distances are its
    three and the three between its neighbours.  Returns ``(...)`` booleans.
    """
    if reach is None:
        return np.zeros(np.shape(points)[:-2], dtype=bool)
    return pair_distances(points).min(axis=-1) < reach


def pair_distances(points: np.ndarray) -> np.ndarray:
    """Return the six pair distances ``(..., 6)`` [m] of ``points`` ``(..., 4, 2)``, edge order."""
    p = np.asarray(points, dtype=float)
    d = p[..., _I, :] - p[..., _J, :]
    return np.sqrt(np.einsum('...kd,...kd->...k', d, d))


class DeadlockWatch:
    """
    Detect a filter-induced deadlock from the motion a run makes and the motion its law asks.

    A deadlock is declared at the step where, for :data:`DEADLOCK_STEPS` consecutive steps,
    the formation's shape changed (its distances and the virtual coordinate,
    :func:`shape_rate`) at less than :data:`DEADLOCK_RATIO` times the rate its law asks for
    (after the gains, within the robots' speed, before the filter), the largest distance
    error stayed above the tolerance, and the barrier held some pair (:func:`held_pairs`).
    The shape, not the positions: a formation that turns on the spot (an escape's sideways
    push can turn the whole of it) is held just the same.

    With escapes to go on with (``deadlock_then``), a declaration that has one left is not
    the run's end: it is kept in :attr:`switches` (``{step, pairs, escape}``, the escape taken
    from the next step's command on), the count starts again, and :attr:`stage` tells how
    many were taken (:meth:`.spec.FormationSpec.after_deadlocks`).

    :param safety_distance: D [m] (0: never a deadlock).
    :param tolerance: the convergence tolerance [m].
    :param then: the escapes to go on with, in turn, one per declared deadlock.
    """

    def __init__(self, safety_distance: float, tolerance: float,
                 then: tuple[str, ...] = ()) -> None:
        self.safety_distance = safety_distance
        self.tolerance = tolerance
        self.then = tuple(then)
        self._count = 0
        self.deadlock: dict | None = None
        self.switches: list[dict] = []

    @property
    def stage(self) -> int:
        """Return how many escapes of ``then`` were taken so far."""
        return len(self.switches)

    def update(self, step: int, rate: float, nominal_rate: float, max_error: float,
               held: np.ndarray) -> dict | None:
        """
        Take step ``step``'s shape rate and nominal one [m/s]; return the deadlock once declared.

        ``held`` ``(6,)`` are the pairs the barrier holds (:func:`held_pairs`).  The returned
        dict is the summary's ``deadlock``: ``{step, pairs: [[i, j], ...]}`` (agents 1-4).
        """
        if self.deadlock is not None or self.safety_distance <= 0:
            return self.deadlock
        held = np.asarray(held, dtype=bool)
        self._count = (self._count + 1
                       if stalled(rate, nominal_rate, max_error, held, self.tolerance) else 0)
        if self._count >= DEADLOCK_STEPS:
            found = {'step': int(step),
                     'pairs': [[int(_I[k]) + 1, int(_J[k]) + 1] for k in np.flatnonzero(held)]}
            if self.stage < len(self.then):
                self.switches.append({**found, 'escape': self.then[self.stage]})
                self._count = 0
            else:
                self.deadlock = found
        return self.deadlock


class SafetyRecord:
    """
    What a run reports about safety: closest approach, the filter's activity, deadlocks.

    :param safety_distance: D [m]; :param tolerance: the convergence tolerance [m]; ``then``:
        the escapes after each deadlock (:class:`DeadlockWatch`).
    """

    def __init__(self, safety_distance: float, tolerance: float,
                 then: tuple[str, ...] = ()) -> None:
        self.min_separation = np.inf
        self.min_separation_at: dict | None = None
        self.min_robot_separation = np.inf
        self.active_steps = 0
        self.infeasible_steps = 0
        self.watch = DeadlockWatch(safety_distance, tolerance, then)

    def observe(self, step: int, points: np.ndarray, robots: np.ndarray | None = None) -> None:
        """Take the controlled points (and robot centres) ``(4, 2)`` [m] of ``step``."""
        d = pair_distances(points)
        k = int(np.argmin(d))
        if d[k] < self.min_separation:
            self.min_separation = float(d[k])
            self.min_separation_at = {'step': int(step), 'pair': [int(_I[k]) + 1,
                                                                  int(_J[k]) + 1]}
        if robots is not None:
            self.min_robot_separation = min(self.min_robot_separation,
                                            float(np.min(pair_distances(robots))))

    def filtered(self, active: bool, infeasible: bool) -> None:
        """Count one step's filter activity (some agent's command changed / infeasible)."""
        self.active_steps += bool(active)
        self.infeasible_steps += bool(infeasible)

    def summary(self, unicycle: bool) -> dict:
        """Return the summary keys (``deadlock`` None when there was none)."""
        out = {'min_separation': self.min_separation, 'min_separation_at': self.min_separation_at,
               'safety_active_steps': self.active_steps,
               'safety_infeasible_steps': self.infeasible_steps,
               'deadlock': self.watch.deadlock}
        if self.watch.then:
            out['deadlock_switches'] = self.watch.switches
        if unicycle:
            out['min_robot_separation'] = self.min_robot_separation
        return out
