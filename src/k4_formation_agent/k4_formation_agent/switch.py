"""
The switching laws' switch (hybrid, lifted), as the virtual agent decides it (numpy, no ROS).

Each agent publishes its share of the gradient potential at step k, the quarter sum of its
three edges' squared errors: ``v(p(k))`` is half the sum of the four shares.  The virtual
agent holds z(k+1) until it can decide the law of step k+1 (lockstep: once the four shares
of step k are in; real time: at once, on the latest share of every agent, unless one is
older than :data:`SHARE_MAX_AGE_STEPS` steps) by the law's schedule
(:class:`.core.schedule.LawSchedule`: the hybrid law switches for good once v falls below
the level; the lifted law runs the gradient law first, is lifted to the virtual law when it
stalls above the level, and switches back for good below it), and flags the law on the z it
publishes: every agent then runs the same law at the same step, and lockstep equals the
centralised model, switch (and lift) steps included.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .core.schedule import LawSchedule
from .core.separation import near_barrier

__all__ = ['Decision', 'decision_note', 'edge_share', 'HybridSwitch', 'SHARE_MAX_AGE_STEPS',
           'seen_near']

#: Real time: the oldest share of v (in steps behind the virtual agent's own) that still
#: counts; the switch is never decided on an older picture of the formation.
SHARE_MAX_AGE_STEPS = 2


def edge_share(rel: np.ndarray, d2: np.ndarray) -> float:
    """
    Return an agent's share of v [m^4]: 1/4 sum over its edges of (|r_ij|^2 - d_ij^2)^2.

    :param rel: its measurements ``(3, 2)`` [m, its own frame]: neighbours in ascending order.
    :param d2: the desired squared distances of those three edges ``(3,)`` [m^2].
    """
    e = np.einsum('jd,jd->j', rel, rel) - d2
    return 0.25 * float(e @ e)


def seen_near(rel: np.ndarray, reach: float | None) -> bool:
    """
    Tell whether an agent's measurements put a pair within the filter's ``reach`` [m].

    :param rel: its measurements ``(3, 2)`` [m, its own frame]; with itself at the origin
        they give all six distances (:func:`.core.separation.near_barrier`).
    """
    return bool(near_barrier(np.vstack([np.zeros((1, 2)), rel]), reach))


class Decision(NamedTuple):
    """The z(k+1) to publish, with the law of step k+1."""

    stamp: int                 # step k [ns] the decision was made on
    z_next: float              # z(k+1) [m]
    gradient: bool             # step k+1 runs the gradient law
    switched: float | None     # v(p(k)) [m^4] when this decision made the switch, else None
    lifted: float | None = None    # v(p(k)) when this decision lifted the law (lifted law)


class HybridSwitch:
    """
    The switch: shares of v in, decisions out.

    :param agent_id: the virtual agent (1..4).
    :param dt_ns: the step [ns].
    :param level: the switch level ``switch_margin x c*`` [m^4].
    :param lockstep: decide on step k's four shares (True) or on the latest ones.
    :param lifted: the lifted law (gradient first); ``window``: its lift window [steps].
    """

    def __init__(self, agent_id: int, dt_ns: int, level: float, lockstep: bool,
                 lifted: bool = False, window: int = 1) -> None:
        self.agent_id, self.dt_ns, self.level, self.lockstep = agent_id, dt_ns, level, lockstep
        self.schedule = LawSchedule(lifted, level, window)
        self.reset()

    def reset(self) -> None:
        """Forget everything (the simulator restarted)."""
        self.schedule.reset()
        self._shares: dict[int, dict[int, float]] = {}            # lockstep: stamp -> id -> s
        self._latest: dict[int, tuple[int, float]] = {}           # real time: id -> (stamp, s)
        self._held: tuple[int, float, bool] | None = None         # (stamp k, z(k+1), near)

    def gradient_at(self, stamp: int) -> bool:
        """Tell whether step ``stamp`` runs the gradient law (as decided so far)."""
        return self.schedule.gradient_at(stamp // self.dt_ns)

    @property
    def final(self) -> bool:
        """Tell whether no switch (or lift) can come any more."""
        return self.schedule.final

    def own(self, stamp: int, share: float, z_next: float,
            near: bool = False) -> Decision | None:
        """
        Take the virtual agent's own share of step ``stamp`` and its z(k+1).

        ``near``: its measurements of that step put a pair within the filter's reach
        (:func:`.core.separation.near_barrier`): the lifted law does not lift on it.
        """
        self._shares.setdefault(stamp, {})[self.agent_id] = share
        self._held = (stamp, z_next, near)
        return self._try() if self.lockstep else self.decide_latest()

    def other(self, agent_id: int, stamp: int, share: float,
              current: int | None) -> Decision | None:
        """Take another agent's share; ``current`` is the virtual agent's latest step [ns]."""
        if not self.lockstep:
            self._latest[agent_id] = (stamp, share)
            return None
        if current is not None and stamp < current:
            return None                                           # an old step's share
        self._shares.setdefault(stamp, {})[agent_id] = share
        return self._try()

    def _try(self) -> Decision | None:
        """Lockstep: once step k's four shares are in, decide the law of k+1."""
        if self._held is None:
            return None
        stamp, z_next, near = self._held
        shares = self._shares.get(stamp, {})
        if len(shares) < 4:
            return None
        self._held = None
        self._shares = {t: s for t, s in self._shares.items() if t >= stamp}
        return self._decide(stamp, 0.5 * sum(shares.values()), z_next, near)

    def decide_latest(self) -> Decision:
        """Real time: decide on the latest share of every agent, if none is stale."""
        stamp, z_next, near = self._held
        self._held = None
        own = self._shares.pop(stamp)[self.agent_id]
        self._shares = {}
        fresh = [s for t, s in self._latest.values()
                 if stamp - t <= SHARE_MAX_AGE_STEPS * self.dt_ns]
        total = 0.5 * (own + sum(fresh)) if len(fresh) == 3 else None
        return self._decide(stamp, total, z_next, near)

    def _decide(self, stamp: int, potential: float | None, z_next: float,
                near: bool) -> Decision:
        what = self.schedule.decide(stamp // self.dt_ns, potential, near)
        return Decision(stamp, z_next, self.gradient_at(stamp + self.dt_ns),
                        potential if what == 'switch' else None,
                        potential if what == 'lift' else None)


def decision_note(spec, decision: Decision, z_next: float) -> str | None:
    """Return the log line of a decision that switched or lifted the law (None otherwise)."""
    t = decision.stamp * 1e-9
    if decision.switched is not None:
        return (f'{spec.law.value}: v = {decision.switched:.4g} m^4 < {spec.switch_margin:g} x '
                f'c* = {spec.switch_potential:.4g} at t = {t:.3f} s: the gradient law from the '
                'next step')
    if decision.lifted is not None:
        return (f'lifted: v = {decision.lifted:.4g} m^4 stalled above '
                f'{spec.switch_potential:.4g} at t = {t:.3f} s: the virtual law from the next '
                f'step, z = {z_next:g}')
    return None
