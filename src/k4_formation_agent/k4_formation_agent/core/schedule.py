"""
Which law runs at each step: the switching laws' schedule, decided on v(p(k)) (pure Python).

Two laws switch between the paper's virtual law and the gradient law, on the gradient
potential v(p(k)) of step k (the four agents' shares), for step k + 1:

* ``hybrid``: the virtual law until v < ``switch_margin`` x c*, then the gradient law for
  good (below c* the gradient law has no incorrect critical point to stall at);
* ``lifted``: the gradient law first (the fastest); if it stalls above that level -- v has
  not fallen by :data:`LIFT_DROP` over ``lift_window`` -- it is lifted to the virtual law
  (z starts again from ``initial_virtual_z``) until v < ``switch_margin`` x c*, then the
  gradient law for good.  At most one lift: the virtual law's almost global convergence
  brings v below the level, after which the gradient law cannot stall.  A first gradient
  phase that reaches the level itself is final at once.  No lift while a pair of controlled
  points is within the safety filter's reach (:attr:`.spec.FormationSpec.filter_reach`, with
  a speed limit): a stall the barrier makes is not a saddle of the law, and lifted there the
  virtual law starves z against the same barrier (measured in the arrival table,
  docs/safety.md); the window then starts again.

The stall is judged against a reference: at step k_ref the potential was v_ref; once k is
``lift_window`` steps past k_ref, the law is lifted if v(k) > (1 - LIFT_DROP) v_ref and no
pair is near the barrier, and otherwise (k, v(k)) becomes the reference.  O(1) memory, and
the same rule for the agents, the centralised model and the basin study (which applies it at
its checks).

What is proven (the paper, and the switch below c*) and what is only measured (the lift's
window and drop, and the rule near the barrier) is in docs/safety.md.
"""

from __future__ import annotations

__all__ = ['LIFT_DROP', 'LawSchedule', 'window_steps']

#: A first gradient phase whose v has fallen by less than this fraction over a lift window
#: is stalled (a saddle's plateau, or a pair the safety filter holds).
LIFT_DROP = 0.01


def window_steps(lift_window: float, dt: float) -> int:
    """Return the lift window [steps] of ``lift_window`` [s] at the step ``dt`` [s] (>= 1)."""
    return max(int(round(lift_window / dt)), 1)


class LawSchedule:
    """
    The law of each step of a switching law, from v of the step before.

    :param lifted: the ``lifted`` law (gradient first); False: ``hybrid`` (virtual first).
    :param level: the switch level ``switch_margin`` x c* [m^4].
    :param window: the lift window [steps] (:func:`window_steps`).
    """

    def __init__(self, lifted: bool, level: float, window: int) -> None:
        self.lifted, self.level, self.window = lifted, level, max(int(window), 1)
        self.reset()

    def reset(self) -> None:
        """Start again (a new run)."""
        self.gradient = self.lifted      # the law in force: the gradient law?
        self.final = False               # no switch can come any more
        self.lifted_at: int | None = None     # the first step of the virtual phase (lifted)
        self.switched_at: int | None = None   # the first step of the final gradient phase
        self._ref: tuple[int, float] | None = None

    def decide(self, k: int, v: float | None, near: bool = False) -> str | None:
        """
        Take v(p(k)) [m^4] (None: unknown, nothing changes); set the law of step k + 1.

        ``near``: a pair of step k is within the filter's reach (no lift on this step).

        Returns what happened: ``'lift'`` (the virtual law from k + 1, z from its start),
        ``'switch'`` (the gradient law for good from k + 1), or None.
        """
        if self.final or v is None:
            return None
        if v < self.level:
            self.final, self.gradient = True, True
            if self.lifted and self.lifted_at is None:
                return None              # the first gradient phase got there on its own
            self.switched_at = k + 1
            return 'switch'
        if not self.lifted or not self.gradient:
            return None                  # virtual until below the level
        if self._ref is None:
            self._ref = (k, v)
        elif k - self._ref[0] >= self.window:
            if v > (1.0 - LIFT_DROP) * self._ref[1] and not near:
                self.gradient, self.lifted_at = False, k + 1
                return 'lift'
            self._ref = (k, v)
        return None

    def gradient_at(self, k: int) -> bool:
        """Tell whether step ``k`` (already decided) runs the gradient law."""
        if self.switched_at is not None and k >= self.switched_at:
            return True
        if self.lifted_at is not None and k >= self.lifted_at:
            return False
        return self.lifted
