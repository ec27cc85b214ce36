"""
Basin-of-attraction study: many initial conditions integrated at once (pure numpy).

Samples are integrated by the structure-of-arrays kernel of :mod:`.batch`, the same law as
:func:`laws.centralized_velocity`.

Step size.  ``h = margin / lambda_max`` (unit gain) with the linearisation at the target, and
per sample the step is shortened so that no agent moves more than ``max_move`` times the
formation's size in one step.  Far from the target the curvature is larger than at the
target and a fixed Euler step would blow up there; shortening the step per sample is a time
reparametrisation of the same gradient-flow path, so the basins found are those of the
continuous law.  Time is tracked per sample (in unit-gain seconds divided by the gain).

Classification after the horizon (which follows from lambda_min, not a fixed time):

* converged: max |d_ij(p) - d_ij| <= tolerance;
* incorrect: the gradient is negligible, the error is not, and the Hessian there has no
  negative eigenvalue (a local minimum other than the target);
* deadlock (safety filter on): held by the filter, as :class:`.safety.DeadlockWatch`
  defines it (the shape changing at less than ``DEADLOCK_RATIO`` of the rate the law asks,
  errors above tolerance, the barrier holding a pair) at ``HELD_CHECKS`` (8) judgements
  in a row (``DEADLOCK_STEPS`` steps apart: 400 steps; with 2, 11 of 100 samples of a thin
  shape were called deadlocks that escape later and converge).  The shape's change is
  measured over the steps since the last judgement (the distances and z then and now)
  against the rate asked at the start of the last step (:mod:`.basin_events`, where the
  schedule of the switching laws is decided as well): a formation that chatters in place (an
  escape that pushes one way and back, or turns a held pair on the spot, step after step)
  changes its shape at every step but not over 50, and is held just the same
  (measured: 29 of 2000 paper-example samples with ``slide`` at D = 0.75 d_min, counted
  unsettled when the instantaneous rate was used);
* unsettled: anything else, including samples lingering near a saddle (the virtual law's
  incorrect equilibria are all saddles).  The horizon is extended (doubling) while unsettled
  samples remain, up to ``max_extensions``, and what is left is reported as such, never
  counted as incorrect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Callable

import numpy as np

from .basin_events import Checks
from .batch import gradient_norm, integrate_batch
from .geometry import EDGES
from .laws import ControlLaw, potential
from .linearization import hessian, linearize, state_gradient
from .separation import pair_distances
from .spec import FormationSpec

__all__ = ['BasinResult', 'CONVERGED', 'DEADLOCK', 'DEFAULT_MARGIN', 'DEFAULT_MAX_HORIZON_STEPS',
           'DIVERGED', 'INCORRECT', 'OUTCOME_NAMES', 'UNSETTLED',
           'Equilibrium', 'HorizonError', 'classify',
           'horizon_steps_needed', 'integrate_batch', 'wilson_interval']

CONVERGED, INCORRECT, UNSETTLED, DEADLOCK, DIVERGED = 0, 1, 2, 3, 4
#: A sample is a deadlock when held at this many convergence checks in a row (measured on
#: random shape 18 of ``bench_safety.py``, virtual law, ``slide``, D = 0.75 d_min: with 2
#: checks 87 % converged and 13 % were called deadlocks; with 8 or 32, 98 % and 2 %).
HELD_CHECKS = 8
#: The motion a deadlock is judged on is the shape's change over this many steps (the
#: default chunk; a finer chunk checks convergence more often, not the deadlock).
DEADLOCK_STEPS = 50
#: ``diverged`` only the delayed loop's study gives (:mod:`.basin_delay`): the undelayed
#: one integrates the continuous law with shortened steps, which cannot blow up.
OUTCOME_NAMES = ('converged', 'incorrect', 'unsettled', 'deadlock', 'diverged')


def _max_abs_error(spec: FormationSpec, p: np.ndarray) -> np.ndarray:
    i = [e[0] for e in EDGES]
    j = [e[1] for e in EDGES]
    d = np.linalg.norm(p[:, i, :] - p[:, j, :], axis=-1)
    return np.max(np.abs(d - np.sqrt(spec.d2)), axis=-1)


@dataclass
class Equilibrium:
    """A distinct incorrect equilibrium found."""

    distances: list[float]        # the six edge lengths [m] there
    potential: float              # [m^4]
    inertia: tuple[int, int, int]  # Hessian eigenvalues (negative, zero, positive)
    count: int


@dataclass
class BasinResult:
    """Outcome of :func:`classify` for one law."""

    outcome: np.ndarray           # (B,) CONVERGED / INCORRECT / UNSETTLED / DEADLOCK / DIVERGED
    settling_time: np.ndarray     # (B,) [s] (nan unless converged)
    horizon_time: float           # [s] final horizon reached
    extensions: int
    equilibria: list[Equilibrium] = field(default_factory=list)
    sample_steps: int = 0
    #: True when an extension would have passed ``max_horizon_steps`` (unsettled remain).
    budget_reached: bool = False
    #: Hybrid law: ``(B,)`` True where the sample switched to the gradient law.
    switched: np.ndarray | None = None
    #: ``(B,)`` each sample's smallest pair distance [m] over its whole integration.
    min_separation: np.ndarray | None = None
    #: ``(B,)`` the step a sample was found converged or in a deadlock (-1: neither).
    decided_at: np.ndarray | None = None
    #: Lifted law: ``(B,)`` the first step of the virtual phase (-1: never lifted).
    lifted_at: np.ndarray | None = None
    #: Switching laws: ``(B,)`` the first step of the final gradient phase (-1: none).
    switched_at: np.ndarray | None = None
    #: ``deadlock_then``: ``(B,)`` how many of its escapes each sample took.
    escapes_taken: np.ndarray | None = None

    def fraction(self, kind: int) -> float:
        """Fraction of samples with outcome ``kind``."""
        return float(np.mean(self.outcome == kind))


def wilson_interval(k: int, n: int, zq: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    phat = k / n
    den = 1 + zq * zq / n
    centre = (phat + zq * zq / (2 * n)) / den
    half = zq * math.sqrt(phat * (1 - phat) / n + zq * zq / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


#: Default stability margin h * lambda_max of :func:`classify`.
DEFAULT_MARGIN = 0.5
#: Default budget of explicit-Euler steps per sample (about a minute for 10,000 samples).
DEFAULT_MAX_HORIZON_STEPS = 1_000_000


class HorizonError(ValueError):
    """The horizon the classification needs exceeds the step budget (or does not exist)."""

    def __init__(self, needed: float, budget: float, kappa: float) -> None:
        self.needed, self.budget, self.kappa = needed, budget, kappa
        what = (f'{needed:.3g} steps per sample' if math.isfinite(needed)
                else 'an unbounded horizon')
        cause = (f'kappa {kappa:.3g}' if math.isfinite(kappa)
                 else 'lambda_min at rounding level (no linear rate)')
        super().__init__(f'the slowest mode needs {what}, beyond the budget of {budget:.3g} '
                         f'({cause})')


def _step_of(spec: FormationSpec, margin: float):
    """
    Return the linearisation that sets the horizon, and the unit-gain step h.

    ``h = margin / lambda_max``.  The hybrid law ends in the gradient law, whose slowest mode
    sets its horizon (the virtual phase only has to reach the switch level; extensions
    cover samples that linger there); h takes the larger lambda_max of its two phases.
    """
    lin = linearize(spec)
    # the safety filter's discrete-time guarantee needs steps of at most 1 / safety_gain [s]
    cap = spec.gain / spec.safety_gain if spec.safe else math.inf
    if not spec.switching:
        return lin, min(margin / lin.lambda_max, cap)
    final = linearize(spec.with_law(ControlLaw.GRADIENT))
    return final, min(margin / max(lin.lambda_max, final.lambda_max), cap)


def horizon_steps_needed(spec: FormationSpec, e0: float, tolerance: float, margin: float,
                         horizon_factor: float = 3.0,
                         horizon_steps: int | None = None) -> float:
    """
    Return the initial horizon [steps] of :func:`classify`: ``horizon_factor`` settling times.

    From the largest initial error ``e0`` [m] to ``tolerance`` [m] at the slowest mode's rate
    with ``h = margin / lambda_max``, plus the speed limit's travel time; ``inf`` when the
    target is degenerate (lambda_min at rounding level).  A given ``horizon_steps`` is the
    horizon as it is (a sweep fixes each cell's whole horizon up front).
    """
    lin, h = _step_of(spec, margin)
    if horizon_steps is not None:
        return float(horizon_steps)
    if lin.degenerate:
        return math.inf
    else:
        base = horizon_factor * math.log(max(e0, 10 * tolerance) / tolerance) / lin.decay_rate(h)
    if spec.max_speed > 0:
        # a distance changes at most 2 max_speed: the physical lower bound, in unit-gain steps
        base += horizon_factor * e0 / (2 * spec.max_speed) * spec.gain / h
    return base


def classify(spec: FormationSpec, p0: np.ndarray, z0: np.ndarray, tolerance: float,
             margin: float = DEFAULT_MARGIN, max_move: float = 0.02, horizon_factor: float = 3.0,
             max_extensions: int = 4, chunk: int = 50,
             progress: Callable[[float], None] | None = None,
             horizon_steps: int | None = None,
             theta0: np.ndarray | None = None,
             max_horizon_steps: float = DEFAULT_MAX_HORIZON_STEPS,
             step: float | None = None, deadlock_every: int = DEADLOCK_STEPS,
             held_checks: int = HELD_CHECKS) -> BasinResult:
    """
    Integrate every sample and classify it (see the module docstring).

    :param spec: formation and law.
    :param p0: ``(B, 4, 2)`` initial positions [m]; z0: ``(B,)`` initial virtual z [m].
    :param tolerance: convergence tolerance on max |d_ij(p) - d_ij| [m].
    :param margin: h * lambda_max at the target (< 2).
    :param max_move: displacement cap per step as a fraction of the formation's size; None:
        no cap (every sample steps ``step`` or ``margin / lambda_max`` throughout).
    :param horizon_factor: the horizon is this many times the linear settling time of the slowest
        mode from the largest initial error.
    :param max_extensions: how many times the horizon may double while samples are unsettled
        (a switching law's, without ``step``: as many as ``max_horizon_steps`` allows).
    :param chunk: steps between convergence checks (settling times are resolved to it).
    :param progress: called with the fraction done (0..1).
    :param horizon_steps: initial horizon in steps, instead of the one derived from lambda_min
        (needed when the target is not a rigid planar shape and lambda_min means nothing).
    :param theta0: ``(B, 4)`` initial headings [rad] of unicycles (default 0).
    :param max_horizon_steps: budget of steps per sample, extensions included: a horizon
        beyond it raises :class:`HorizonError` before anything runs, and an extension that
        would pass it is not made (``budget_reached``).
    :param step: the unit-gain step ``dt * gain`` to run at instead of ``margin /
        lambda_max``: with ``max_move`` None the samples are the discrete system as the
        robots run it (settling times in its seconds).
    :param deadlock_every: steps between deadlock judgements (at the first check after);
        ``held_checks``: judgements in a row held that make a deadlock.  ``chunk`` 1, 1 and
        :data:`.separation.DEADLOCK_STEPS` are the model's watch (:mod:`.basin_events`).

    The robots' limits of ``spec`` apply (see :func:`integrate_batch`); near the target they
    are inactive, so the horizon from the linearisation still describes the last phase.
    """
    lin, h = _step_of(spec, margin)
    if step is not None:
        h = float(step)
    scale = spec.scale
    b = p0.shape[0]
    p = np.array(p0, dtype=float)
    z = np.array(z0, dtype=float)
    z0 = np.array(z0, dtype=float).reshape(b)
    th = np.zeros((b, 4)) if theta0 is None else np.array(theta0, dtype=float).reshape(b, 4)
    t = np.zeros(b)
    outcome = np.full(b, UNSETTLED)
    settle = np.full(b, np.nan)
    e0 = float(np.max(_max_abs_error(spec, p))) if b else 1.0
    base_steps = horizon_steps_needed(spec, e0, tolerance, margin, horizon_factor,
                                      horizon_steps)
    if base_steps > max_horizon_steps:
        raise HorizonError(base_steps, max_horizon_steps, lin.kappa)
    total_steps = int(math.ceil(base_steps / chunk)) * chunk
    if spec.switching and step is None:
        # the horizon follows the gradient law, where a switching law ends; a virtual phase
        # that is slower (on thin shapes hundreds of times) is followed to the step budget,
        # not cut off after max_extensions doublings as unsettled while still on its way
        max_extensions = max(max_extensions, int(math.ceil(math.log2(
            max(max_horizon_steps / max(total_steps, 1), 1.0)))))
    active = np.arange(b)
    # switching laws: the law of each sample decided at each check as the model decides it at
    # every step (core/schedule.py's rule; core/basin_events.py), in force one step later
    gradient = spec.with_law(ControlLaw.GRADIENT) if spec.switching else None
    switched = np.full(b, spec.lifted)                 # running the gradient law
    checks = Checks(spec, gradient, p, z, None if step is None else h / spec.gain)
    budget_reached = False
    done_steps = 0
    judged = 0                         # the step of the last deadlock judgement
    extensions = 0
    sample_steps = 0
    grad_tol = 1e-9 * scale ** 3       # |grad V| [m^3] that counts as an equilibrium
    separation = pair_distances(p).min(axis=-1)
    decided_at = np.full(b, -1)
    cap = None if max_move is None else max_move * scale

    mirror = np.zeros((b, 4)) if spec.aligned else None   # the aligned law: each agent's image

    # deadlock_then: each sample runs the escape of its stage (the watch takes the next)
    stages = [(spec.after_deadlocks(n), None if gradient is None
               else gradient.after_deadlocks(n)) for n in range(len(spec.deadlock_then) + 1)]

    def groups():
        if len(stages) == 1:
            return _law_groups(spec, gradient, active, switched)
        return [g for n, (s, grad) in enumerate(stages)
                for g in _law_groups(s, grad, active[checks.stage[active] == n], switched)
                if g[1].size]

    def advance(n: int) -> None:
        for law_spec, idx in groups():
            sep, m = separation[idx], (mirror[idx] if spec.aligned else None)
            pi, zi, ti, thi = integrate_batch(law_spec, p[idx], z[idx], h, n, cap, th[idx], sep,
                                              m)
            p[idx], z[idx], th[idx], separation[idx] = pi, zi, thi, sep
            if m is not None:
                mirror[idx] = m
            t[idx] += ti

    checks.decide(0, active, p, t, switched)
    while active.size:
        while done_steps < total_steps and active.size:
            # a chunk, cut after its first step (the last check's decisions come in force)
            # and before its last (the watch's asked rate is that step's)
            judge = spec.safe and done_steps + chunk - judged >= deadlock_every
            pend = checks.due(active)
            cuts = sorted({0, chunk} | ({1} if pend else set())
                          | ({chunk - 1} if judge else set()))
            for n, x in enumerate(cuts):
                if pend and x == 1:
                    checks.apply(active, switched, z, z0)
                if judge and x == chunk - 1:
                    checks.start(_law_groups(spec, gradient, active, switched), p, z)
                if n + 1 < len(cuts):
                    advance(cuts[n + 1] - x)
            sample_steps += chunk * active.size
            done_steps += chunk
            # the model's order at a step: the watch, convergence, the schedule
            if judge:
                judged = done_steps
                dead = checks.judge(active, p, z, t, tolerance, held_checks)
                outcome[dead], decided_at[dead] = DEADLOCK, done_steps
                active = active[outcome[active] == UNSETTLED]
            conv = _max_abs_error(spec, p[active]) <= tolerance
            idx = active[conv]
            outcome[idx], decided_at[idx] = CONVERGED, done_steps
            settle[idx] = t[idx] / spec.gain
            active = active[~conv]
            checks.decide(done_steps, active, p, t, switched)
            if progress is not None:
                total = total_steps * (2 ** (max_extensions - extensions))
                progress(min(1.0, 1.0 - active.size / max(b, 1) * (1 - done_steps / total)))
        if not active.size:
            break
        # Stalled samples: negligible gradient, error not small.  Local minima are incorrect
        # equilibria; saddles are left to escape during an extension.
        g = np.empty(active.size)
        for law_spec, idx in _law_groups(spec, gradient, active, switched):
            g[np.isin(active, idx)] = gradient_norm(law_spec, p[idx], z[idx])
        stalled = active[g < grad_tol] if not spec.aligned else active[:0]   # no potential of d
        for s in stalled:
            law_spec = gradient if switched[s] else spec
            eq = _equilibrium_near(law_spec, p[s], float(z[s]))
            if eq is None or _max_abs_error(spec, eq[0][None])[0] <= tolerance:
                continue             # a slow valley, or the target itself: not incorrect
            w = np.linalg.eigvalsh(hessian(law_spec, *eq))
            tol_w = 1e-7 * lin.lambda_max
            if np.sum(w < -tol_w) == 0:
                outcome[s] = INCORRECT
        active = active[outcome[active] == UNSETTLED]
        if not active.size or extensions >= max_extensions:
            break
        if 2 * total_steps > max_horizon_steps:
            budget_reached = True
            break
        extensions += 1
        total_steps *= 2
    equilibria = _distinct_equilibria(spec, p, z, outcome, lin.lambda_max)
    if progress is not None:
        progress(1.0)
    switching = gradient is not None
    return BasinResult(outcome, settle, total_steps * h / spec.gain, extensions, equilibria,
                       sample_steps, budget_reached, switched if switching else None,
                       separation, decided_at, checks.lifted_at if spec.lifted else None,
                       checks.switched_at if switching else None,
                       checks.stage if spec.deadlock_then else None)


def _equilibrium_near(spec: FormationSpec, p: np.ndarray, z: float,
                      iterations: int = 30) -> tuple[np.ndarray, float] | None:
    """
    Return the equilibrium ``(p (4, 2), z)`` Newton's method finds next to a stalled sample.

    A small gradient alone does not make an equilibrium: on a very slow mode (kappa 1e8 and
    more) the flow crawls with a gradient below any fixed threshold.  An equilibrium is only
    claimed when Newton's method converges (gradient at rounding level) within 1e-3 of the
    formation's size of the sample; None otherwise.
    """
    virtual = spec.virtual_index is not None
    x0 = np.append(np.ravel(p), z) if virtual else np.ravel(p).copy()
    x = x0.copy()
    scale = spec.scale
    for _ in range(iterations):
        q, zq, grad = state_gradient(spec, x)
        if np.linalg.norm(grad) <= 1e-12 * scale ** 3:
            return q, zq
        x = x - np.linalg.pinv(hessian(spec, q, zq), rcond=1e-12) @ grad
        if np.max(np.abs(x - x0)) > 1e-3 * scale:
            return None
    return None


def _law_groups(spec: FormationSpec, gradient: FormationSpec | None, active: np.ndarray,
                switched: np.ndarray) -> list[tuple[FormationSpec, np.ndarray]]:
    """Split the active samples by the law they run (one group unless hybrid)."""
    if gradient is None:
        return [(spec, active)]
    return [(law, idx) for law, idx in ((spec, active[~switched[active]]),
                                        (gradient, active[switched[active]])) if idx.size]


def _distinct_equilibria(spec: FormationSpec, p: np.ndarray, z: np.ndarray, outcome: np.ndarray,
                         lambda_max: float) -> list[Equilibrium]:
    """Group incorrect equilibria by their six edge lengths (relative tolerance 1e-3)."""
    groups: list[tuple[np.ndarray, list[int]]] = []
    scale = spec.scale
    for s in np.flatnonzero(outcome == INCORRECT):
        d = np.sqrt(np.sum((p[s, [e[0] for e in EDGES]] - p[s, [e[1] for e in EDGES]]) ** 2,
                           axis=-1))
        for key, members in groups:
            if np.max(np.abs(key - d)) < 1e-3 * scale:
                members.append(int(s))
                break
        else:
            groups.append((d, [int(s)]))
    out = []
    for d, members in groups:
        s = members[0]
        zs = z[s] if spec.virtual_index is not None else 0.0
        w = np.linalg.eigvalsh(hessian(spec, p[s], zs))
        tol_w = 1e-7 * lambda_max
        inertia = (int(np.sum(w < -tol_w)), int(np.sum(np.abs(w) <= tol_w)),
                   int(np.sum(w > tol_w)))
        out.append(Equilibrium([float(x) for x in d],
                               float(potential(p[s], zs, spec.target_d2, spec.virtual_index)),
                               inertia, len(members)))
    return out
