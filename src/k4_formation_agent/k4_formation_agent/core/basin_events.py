"""
The basin study's decisions at its checks: the law schedule and the deadlock watch (numpy).

:func:`.basin.classify` integrates thousands of samples in chunks and decides, at the end of
each chunk, what the robots decide at every step: a switching law's lift and switch
(:class:`.schedule.LawSchedule`) and a deadlock (:class:`.separation.DeadlockWatch`).  The
rules are theirs, vectorised over samples (a copy kept on purpose: the node path decides for
one formation a step, the study for 10,000 at a check), and with ``chunk`` 1 and the
deadlock judged every step over :data:`.separation.DEADLOCK_STEPS` judgements they decide
at the same steps as the model (``tests/test_basin_events.py``):

* a decision taken on p(k) is in force from step k + 1, one step later (the model's and the
  agents': the virtual agent hears step k's shares with step k's commands); a lift sets z
  back to its start z0 after that step;
* the lifted law's stall reference is step 0; its window is :func:`.schedule.window_steps`
  steps of the robots' dt (with a fixed step; otherwise ``lift_window`` seconds);
* a deadlock judgement compares the shape's change since the last judgement with the rate
  the law asked at the start of the last step, the pairs the barrier held and the errors
  there (:func:`.separation.stalled`).

The basin's own default judges every 50 steps, at 8 judgements in a row (:mod:`.basin`): a
formation that chatters in place changes its shape every step but not over 50.
"""

from __future__ import annotations

import numpy as np

from .critical import gradient_potential
from .geometry import distance_errors
from .model import asked
from .schedule import LIFT_DROP, window_steps
from .separation import near_barrier, pair_distances, stalled
from .spec import FormationSpec

__all__ = ['Checks']

_GRADIENT, _VIRTUAL = 1, -1


class Checks:
    """
    Each sample's schedule and deadlock state between the basin's checks (arrays ``(B,)``).

    :param spec: the formation and law; ``gradient``: its gradient law (switching laws) or None.
    :param p: ``(B, 4, 2)`` start [m]; ``z``: ``(B,)``; ``dt``: the robots' step [s] (fixed
        step) or None (``lift_window`` in seconds of the continuous flow).
    """

    def __init__(self, spec: FormationSpec, gradient: FormationSpec | None, p: np.ndarray,
                 z: np.ndarray, dt: float | None) -> None:
        b = p.shape[0]
        self.spec, self.gradient = spec, gradient
        self.window = (spec.lift_window if dt is None
                       else window_steps(spec.lift_window, dt) * dt)
        self.pending = np.zeros(b, dtype=np.int8)     # a decision in force after one step
        self.final = np.zeros(b, dtype=bool)          # no switch can come any more
        self.lifted = np.zeros(b, dtype=bool)
        self.lifted_at = np.full(b, -1)               # the first virtual step (lifted law)
        self.switched_at = np.full(b, -1)             # the first step of the final gradient
        self.ref_v, self.ref_t = np.full(b, np.nan), np.zeros(b)
        self.count = np.zeros(b, dtype=int)           # judgements in a row held
        self.stage = np.zeros(b, dtype=int)           # deadlock_then: the escapes taken
        self.shape = np.concatenate([pair_distances(p), np.reshape(z, (b, 1))], axis=1)
        self.shape_t = np.zeros(b)
        self.nominal, self.error = np.zeros(b), np.zeros(b)
        self.held = np.zeros((b, 6), dtype=bool)

    def due(self, active: np.ndarray) -> bool:
        """Tell whether a decision of the last check waits for the next step."""
        return bool(np.any(self.pending[active]))

    def apply(self, active: np.ndarray, switched: np.ndarray, z: np.ndarray,
              z0: np.ndarray) -> None:
        """Put the last check's decisions in force (one step after it; in place)."""
        go = active[self.pending[active] == _GRADIENT]
        switched[go] = True
        up = active[self.pending[active] == _VIRTUAL]
        switched[up], z[up] = False, z0[up]
        self.pending[active] = 0

    def start(self, groups, p: np.ndarray, z: np.ndarray) -> None:
        """
        Keep what the watch judges of the coming step: the asked rate, held pairs, errors.

        ``groups``: :func:`.basin._law_groups` of the active samples.
        """
        for law_spec, idx in groups:
            self.nominal[idx], self.held[idx] = asked(law_spec, p[idx], z[idx])
            self.error[idx] = np.max(np.abs(distance_errors(p[idx], self.spec.d2)), axis=-1)

    def judge(self, active: np.ndarray, p: np.ndarray, z: np.ndarray, t: np.ndarray,
              tolerance: float, held_checks: int) -> np.ndarray:
        """
        Judge the stretch since the last judgement; return the samples now in a deadlock.

        ``t`` ``(B,)``: unit-gain time; the shape's rate is its change since the last
        judgement over the time between.  A sample with an escape of ``deadlock_then``
        left takes it instead (its stage goes up, its count starts again), from the next
        step on, as :class:`.separation.DeadlockWatch` does.
        """
        now = np.concatenate([pair_distances(p[active]), z[active, None]], axis=1)
        span = (t[active] - self.shape_t[active]) / self.spec.gain
        moved = (np.sqrt(np.sum((now - self.shape[active]) ** 2, axis=1))
                 / np.where(span > 0, span, np.inf))
        self.shape[active], self.shape_t[active] = now, t[active]
        held = stalled(moved, self.nominal[active], self.error[active], self.held[active],
                       tolerance)
        self.count[active] = np.where(held, self.count[active] + 1, 0)
        dead = active[self.count[active] >= held_checks]
        left = self.stage[dead] < len(self.spec.deadlock_then)
        go_on = dead[left]
        self.stage[go_on] += 1
        self.count[go_on] = 0
        return dead[~left]

    def decide(self, k: int, active: np.ndarray, p: np.ndarray, t: np.ndarray,
               switched: np.ndarray) -> None:
        """Decide each active sample's law on p(k), in force from step k + 1 (in place)."""
        spec = self.spec
        cand = active[~self.final[active]]
        if self.gradient is None or not cand.size:
            return
        v = gradient_potential(p[cand], spec.d2)
        below = v < spec.switch_potential
        done = cand[below]
        self.final[done] = True
        # a virtual phase ends (hybrid, or lifted after its lift); a first gradient phase
        # that got there on its own is final as it is
        ends = done[~switched[done]]
        self.pending[ends], self.switched_at[ends] = _GRADIENT, k + 1
        if not spec.lifted:
            return
        first = ~below & switched[cand] & ~self.lifted[cand]
        idx, vi = cand[first], v[first]
        fresh = np.isnan(self.ref_v[idx])
        self.ref_v[idx[fresh]], self.ref_t[idx[fresh]] = vi[fresh], t[idx[fresh]]
        waited = (t[idx] - self.ref_t[idx]) / spec.gain >= self.window * (1.0 - 1e-9)
        due = ~fresh & waited
        stall = due & (vi > (1.0 - LIFT_DROP) * self.ref_v[idx])
        stall[stall] = ~near_barrier(p[idx[stall]], spec.filter_reach)   # the barrier's
        go = idx[stall]
        self.lifted[go], self.pending[go], self.lifted_at[go] = True, _VIRTUAL, k + 1
        again = due & ~stall
        self.ref_v[idx[again]], self.ref_t[idx[again]] = vi[again], t[idx[again]]
