"""
The deadlock watch on one agent's own measurements (numpy, no ROS).

With the safety filter on, the simulator stops a run the filter holds
(:class:`.separation.DeadlockWatch`); on real robots (motion capture through the pose bridge)
there is no simulator, and a held formation may not stand still: measured in the arrival
study (docs/safety.md), its deadlocks are *convoys*, all four robots at their top speed in one
direction, one of them going round a held neighbour exactly as fast as that neighbour runs
away, the shape frozen, until something stops them.  Every agent of K4 sees the whole shape
in its own measurements (its three distances and the three between its neighbours), so the
virtual agent, which also knows z and the law in force, can run the simulator's watch on
what it measures: :class:`MeasuredWatch` gives the same figures as the centralised model's
watch at the same steps (the shape's change since the last measurement, the rate the law asks
at the last measurement, the pairs the barrier holds there), frame-invariant, so the
agent's frame (a unicycle's turns with it) does not matter.
"""

from __future__ import annotations

import numpy as np

from .geometry import distance_errors
from .laws import ControlLaw
from .model import asked
from .separation import DeadlockWatch, moved_shape
from .spec import FormationSpec

__all__ = ['MeasuredWatch', 'own_points']


def own_points(index: int, rel: np.ndarray) -> np.ndarray:
    """
    Return the four controlled points ``(4, 2)`` [m] in agent ``index``'s (0-based) frame.

    ``rel`` ``(3, 2)`` are its measurements (neighbours in ascending order); it is the origin.
    """
    return np.insert(np.asarray(rel, dtype=float), index, 0.0, axis=0)


class MeasuredWatch:
    """
    :class:`.separation.DeadlockWatch` fed from one agent's measurements, step by step.

    A formation at its target is never declared: there no pair is held (tolerance 0: the
    agents do not know the simulator's ``convergence_tolerance``, and need not).

    :param spec: the formation (its gains, limits and safety filter as the agents run them).
    """

    def __init__(self, spec: FormationSpec) -> None:
        self.spec = spec
        self.watch = DeadlockWatch(spec.safety_distance, 0.0, spec.deadlock_then)
        self._last: tuple[int, np.ndarray, float, bool] | None = None

    @property
    def deadlock(self) -> dict | None:
        """Return the deadlock once declared: ``{step, pairs}`` (agents 1-4), else None."""
        return self.watch.deadlock

    @property
    def stage(self) -> int:
        """Return how many escapes of ``deadlock_then`` the watch took (this run)."""
        return self.watch.stage

    @property
    def switches(self) -> list[dict]:
        """Return each escape taken: ``{step, pairs, escape}``."""
        return self.watch.switches

    def reset(self) -> None:
        """Forget everything (a new run)."""
        self.watch = DeadlockWatch(self.spec.safety_distance, 0.0, self.spec.deadlock_then)
        self._last = None

    def update(self, step: int, points: np.ndarray, z: float, gradient: bool,
               dt: float) -> dict | None:
        """
        Take the measurements of step ``step``; return the deadlock once declared.

        :param points: the four controlled points ``(4, 2)`` [m] in the agent's frame
            (:func:`own_points`).
        :param z: z at that step [m]; ``gradient``: the gradient law is in force there (a
            switching law's gradient phase: the law ignores z, its change still counts, as
            in the model).
        :param dt: the step [s]; measurements some steps apart count as one update.
        """
        last, self._last = self._last, (step, np.array(points, dtype=float), float(z),
                                        bool(gradient))
        if last is None or step <= last[0]:
            return self.watch.deadlock
        k0, p0, z0, grad0 = last
        spec = self.spec.with_law(ControlLaw.GRADIENT) if grad0 else self.spec
        nominal, held = asked(spec, p0, z0)
        rate = moved_shape(p0, points, float(z) - z0, (step - k0) * dt)
        error = float(np.max(np.abs(distance_errors(p0, self.spec.d2))))
        return self.watch.update(step, rate, float(nominal), error, held)
