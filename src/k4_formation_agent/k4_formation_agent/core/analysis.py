"""
Convergence-rate analysis and tuning of the virtual law (pure numpy).

Near the target the discrete closed loop is ``x(k+1) = (I - h H) x(k)`` with ``h = dt * gain``
and H the potential's Hessian (unit gain).  Its slowest mode contracts by ``1 - h lambda_min``
per step and Euler is stable only for ``h lambda_max < 2``.  At a fixed stability margin
``m = h lambda_max`` the steps to settle are therefore about ``kappa / m * ln(e0 / tol)``
with ``kappa = lambda_max / lambda_min``: kappa, not lambda_min, is what to minimise.
(lambda_min alone grows without bound with alpha, but lambda_max grows faster.)

The paper's "agent 4" is a label: any agent may carry the virtual coordinate, and alpha is
free.  :func:`recommend` searches both for the smallest kappa.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np

from .geometry import classical_mds, distance_errors
from .laws import ControlLaw
from .linearization import Linearization, linearize
from .spec import FormationSpec

__all__ = ['ALPHA_NEGLIGIBLE', 'GainRecommendation', 'KAPPA_WARN_ABSOLUTE', 'KAPPA_WARN_RATIO',
           'Recommendation', 'conditioning_warnings', 'format_kappa', 'kappa_of',
           'predicted_steps', 'recommend', 'recommend_gains',
           'min_enclosing_circle', 'steps_per_decade',
           'ROBOTS_ESCAPE', 'ROBOTS_MARGIN', 'RobotsLaw', 'robots_law', 'time_lower_bound',
           'time_lower_bound_opt',
           'with_gains', 'working_virtual_agents']


def _travel_time(spec: FormationSpec, distance: float) -> float:
    """
    Return the least time [s] a speed-limited robot's controlled point needs to move ``distance``.

    ``distance`` [m]: a straight-line displacement of the point.

    ``distance / v``, v its top speed (:attr:`FormationSpec.point_speed`).  A unicycle's hand
    point moves at most at ``hypot(max_speed, l max_turn_rate)`` (any speed with the turn
    rate unlimited) and at most ``2 l`` beyond the robot centre's travel at ``max_speed``;
    the larger of the two bounds.
    """
    bound = distance / spec.point_speed
    if spec.unicycle:
        bound = max(bound, (distance - 2.0 * spec.hand_offset) / spec.max_speed)
    return float(bound)


def time_lower_bound(spec: FormationSpec, points: np.ndarray) -> float:
    """
    Physical lower bound [s] on the time to the formation with speed limit ``max_speed``.

    ``T_lb`` from the controlled points ``points`` ``(4, 2)`` [m]: a distance changes by at
    most the two points' travel, so some point must move at least ``max_ij | |p_i - p_j| -
    d_ij | / 2`` (:func:`_travel_time`; a single integrator's ``max |e_ij| / (2 max_speed)``).
    0 without a limit.
    """
    if spec.max_speed <= 0:
        return 0.0
    return _travel_time(spec, float(np.max(np.abs(distance_errors(points, spec.d2)))) / 2.0)


def min_enclosing_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """
    Return the smallest circle ``(centre (2,), radius)`` holding ``points`` ``(n, 2)`` [m].

    Exact for the few points here: the circle is the diametral circle of two points or the
    circumcircle of three; the smallest candidate that holds every point is it.
    """
    origin = np.mean(np.asarray(points, dtype=float), axis=0)
    pts = np.asarray(points, dtype=float) - origin      # centred: no cancellation below
    slack = 1e-12 * max(float(np.max(np.abs(pts))), 1e-300)
    best_c, best_r = pts[0], math.inf
    n = len(pts)
    cands = [((pts[i] + pts[j]) / 2, np.linalg.norm(pts[i] - pts[j]) / 2)
             for i in range(n) for j in range(i + 1, n)]
    for i in range(n):
        for j in range(i + 1, n):
            for k in range(j + 1, n):
                a, b, c = pts[i], pts[j], pts[k]
                d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
                if abs(d) < 1e-300:
                    continue
                sa, sb, sc = a @ a, b @ b, c @ c
                centre = np.array([sa * (b[1] - c[1]) + sb * (c[1] - a[1]) + sc * (a[1] - b[1]),
                                   sa * (c[0] - b[0]) + sb * (a[0] - c[0]) + sc * (b[0] - a[0])]
                                  ) / d
                cands.append((centre, float(np.linalg.norm(a - centre))))
    for centre, r in cands:
        if r < best_r and np.all(np.linalg.norm(pts - centre, axis=1) <= r + slack):
            best_c, best_r = centre, r
    return best_c + origin, float(best_r)


def _enclosing_radii(pts: np.ndarray) -> np.ndarray:
    """Return the minimum enclosing circle's radius ``(n,)`` of each set ``pts`` ``(n, 4, 2)``."""
    pts = pts - pts.mean(axis=1, keepdims=True)
    slack = 1e-12 * np.max(np.abs(pts), axis=(1, 2)) + 1e-300
    centres, radii = [], []
    for i in range(4):
        for j in range(i + 1, 4):
            centres.append(0.5 * (pts[:, i] + pts[:, j]))
            radii.append(0.5 * np.linalg.norm(pts[:, i] - pts[:, j], axis=-1))
    for i, j, k in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        a, b, c = pts[:, i], pts[:, j], pts[:, k]
        d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1])
                 + c[:, 0] * (a[:, 1] - b[:, 1]))
        ok = np.abs(d) > 1e-300
        d = np.where(ok, d, 1.0)
        sa, sb, sc = (np.einsum('nd,nd->n', v, v) for v in (a, b, c))
        cx = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
        cy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
        centre = np.stack([cx, cy], axis=-1)
        centres.append(centre)
        radii.append(np.where(ok, np.linalg.norm(a - centre, axis=-1), np.inf))
    c = np.stack(centres, axis=1)                            # (n, 10, 2)
    r = np.stack(radii, axis=1)                              # (n, 10)
    reach = np.max(np.linalg.norm(pts[:, None, :, :] - c[:, :, None, :], axis=-1), axis=-1)
    r = np.where(reach <= r + slack[:, None], r, np.inf)     # the candidates holding all four
    return np.min(r, axis=1)


def time_lower_bound_opt(spec: FormationSpec, points: np.ndarray, grid: int = 720) -> float:
    """
    Lower bound T_opt [s] on the time to the formation: every robot must reach its place.

    ``T_opt = min over rigid placements (rotation, reflection, translation) of the target of
    max_i |p_i - q_i| / v_max`` from the controlled points ``points`` ``(4, 2)`` [m].  For a
    fixed rotation the best translation is the centre of the minimum enclosing circle of the
    points ``p_i - R q_i`` (:func:`min_enclosing_circle`), so the placement is a search over
    the rotation and the reflection: ``grid`` angles, then twice a finer grid around the
    best (the angle to 2e-5 rad); the time is :func:`_travel_time` of that distance (for
    unicycles it counts the hand point's turn).  0 without a speed limit.
    """
    if spec.max_speed <= 0:
        return 0.0
    p = np.asarray(points, dtype=float).reshape(4, 2)
    q = classical_mds(spec.d2)

    def radii(theta: np.ndarray, flip: float) -> np.ndarray:
        c, s_ = np.cos(theta), np.sin(theta)
        qx, qy = q[:, 0], flip * q[:, 1]
        rq = np.stack([qx[None] * c[:, None] - qy[None] * s_[:, None],
                       qx[None] * s_[:, None] + qy[None] * c[:, None]], axis=-1)
        return _enclosing_radii(p[None] - rq)

    best = math.inf
    for flip in (1.0, -1.0):
        theta = np.arange(grid) * (2 * math.pi / grid)
        width = 2 * math.pi / grid
        for _ in range(3):
            r = radii(theta, flip)
            k = int(np.argmin(r))
            best = min(best, float(r[k]))
            theta = theta[k] + np.linspace(-width, width, 33)
            width /= 16
    return _travel_time(spec, best)


def predicted_steps(lin: Linearization, h: float, initial_error: float,
                    tolerance: float) -> float:
    """
    Count the steps for a distance error of ``initial_error`` [m] to decay to ``tolerance``.

    Linear prediction: ``ln(initial_error / tolerance) / -ln(rho)``, with the rate from
    :meth:`Linearization.decay_rate` (no rounding of rho to 1).  Returns ``inf`` only when the
    step is unstable (``h lambda_max >= 2``), ``nan`` when there is no linear prediction (a
    degenerate target: lambda_min at rounding level) and 0 when already within tolerance.
    """
    if h * lin.lambda_max >= 2.0:
        return math.inf
    if initial_error <= tolerance:
        return 0.0
    if lin.degenerate:
        return math.nan
    return math.log(initial_error / tolerance) / lin.decay_rate(h)


def steps_per_decade(lin: Linearization, h: float) -> float:
    """Count the steps for the slowest mode to shrink tenfold (no start needed); inf/nan alike."""
    return lin.steps_per_decade(h)


def kappa_of(spec: FormationSpec, virtual_agent: int, alpha: float) -> float:
    """
    Compute kappa of the virtual law with ``virtual_agent`` (0-based) and ``alpha`` [m].

    ``inf`` when that virtual tetrahedron is degenerate (lambda_min at rounding level).
    """
    return _virtual_lin(spec, virtual_agent, alpha).kappa


def _virtual_lin(spec: FormationSpec, virtual_agent: int, alpha: float) -> Linearization:
    return linearize(replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=virtual_agent,
                             alpha=alpha, input_warning=None,
                             agent_gains=(1.0, 1.0, 1.0, 1.0), virtual_gain=1.0))


def working_virtual_agents(spec: FormationSpec) -> tuple[list[int], dict[int, float]]:
    """
    Find the agents (0-based) that can carry the virtual coordinate of this formation.

    An agent cannot when its three partners are collinear to within rounding: its virtual
    tetrahedron is then flat for any alpha (measured at alpha = the formation's size, where
    no alpha effect masks it).  Returns the working agents and, for every agent, the ratio
    lambda_min / lambda_max found there.
    """
    lins = {v: _virtual_lin(spec, v, spec.scale) for v in range(4)}
    return ([v for v, lin in lins.items() if not lin.degenerate],
            {v: lin.lambda_min / lin.lambda_max for v, lin in lins.items()})


def format_kappa(kappa: float) -> str:
    """Print kappa, or say why there is none (never a negative or non-finite number)."""
    return f'{kappa:.4g}' if math.isfinite(kappa) and kappa > 0 else 'none (degenerate)'


@dataclass(frozen=True)
class Recommendation:
    """The virtual agent (0-based) and alpha that minimise kappa."""

    virtual_agent: int
    alpha: float
    kappa: float
    lambda_min: float
    lambda_max: float
    #: kappa of every agent at its own best alpha, index = agent (0-based).
    kappa_by_agent: tuple[float, float, float, float]
    alpha_by_agent: tuple[float, float, float, float]


def _golden(f, a: float, b: float, iters: int = 40) -> tuple[float, float]:
    """Minimise f on [a, b] in log-space by golden-section search; return (x, f(x))."""
    la, lb = math.log(a), math.log(b)
    g = (math.sqrt(5) - 1) / 2
    c, d = lb - g * (lb - la), la + g * (lb - la)
    fc, fd = f(math.exp(c)), f(math.exp(d))
    for _ in range(iters):
        if fc < fd:
            lb, d, fd = d, c, fc
            c = lb - g * (lb - la)
            fc = f(math.exp(c))
        else:
            la, c, fc = c, d, fd
            d = la + g * (lb - la)
            fd = f(math.exp(d))
    x = math.exp((la + lb) / 2)
    return x, f(x)


def recommend(spec: FormationSpec, grid: int = 60) -> Recommendation:
    """
    Search every virtual agent and alpha in [0.01, 30] x the formation's size.

    A log-spaced grid brackets the minimum of kappa(alpha) for each agent and a golden-section
    search refines it.  A degenerate choice (kappa ``inf``: lambda_min at rounding level) is
    never recommended; ValueError when every agent is degenerate.  Cost: about
    4 * (grid + 40) eigen-decompositions of a 9x9 matrix.
    """
    scale = spec.scale
    alphas = np.geomspace(0.01 * scale, 30.0 * scale, grid)
    best_k, best_a = [], []
    for v in range(4):
        ks = [kappa_of(spec, v, a) for a in alphas]
        i = int(np.argmin(ks))
        lo, hi = alphas[max(i - 1, 0)], alphas[min(i + 1, grid - 1)]
        a, k = _golden(lambda x: kappa_of(spec, v, x), lo, hi)
        if ks[i] < k:
            a, k = float(alphas[i]), float(ks[i])
        best_k.append(float(k))
        best_a.append(float(a))
    if not any(math.isfinite(k) for k in best_k):
        raise ValueError('no agent can carry the virtual coordinate: every virtual tetrahedron '
                         'is flat to working precision (the formation is nearly collinear)')
    v = int(np.argmin(best_k))
    lin = linearize(replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=v, alpha=best_a[v],
                            input_warning=None, agent_gains=(1.0, 1.0, 1.0, 1.0),
                            virtual_gain=1.0))
    return Recommendation(v, best_a[v], best_k[v], lin.lambda_min, lin.lambda_max,
                          tuple(best_k), tuple(best_a))  # type: ignore[arg-type]


def with_gains(spec: FormationSpec, gains: np.ndarray) -> FormationSpec:
    """``spec`` with multipliers ``gains`` = 4 agent gains, then the z gain if virtual."""
    g = [float(x) for x in gains]
    return replace(spec, agent_gains=tuple(g[:4]),
                   virtual_gain=g[4] if len(g) > 4 else spec.virtual_gain, input_warning=None)


@dataclass(frozen=True)
class GainRecommendation:
    """Per-agent gain multipliers (largest = 1) minimising kappa for a given law and alpha."""

    agent_gains: tuple[float, float, float, float]
    virtual_gain: float
    kappa: float


#: Smallest gain multiplier :func:`recommend_gains` proposes, relative to the largest: an agent
#: that barely moves would turn the formation into a leader-follower one in practice.
MIN_GAIN_RATIO = 0.05


def recommend_gains(spec: FormationSpec, sweeps: int = 6) -> GainRecommendation:
    """
    Minimise kappa of ``-gain G H`` over the diagonal G, one log-gain at a time.

    Each agent applies only its own multiplier (and the virtual agent the one on z), so the
    law stays local; G is a metric on the gradient flow, so equilibria and their stability
    types do not change (Sylvester's law of inertia).  Deterministic: golden-section searches
    over ``[MIN_GAIN_RATIO, 1]`` per coordinate, ``sweeps`` passes.  The result is scaled so
    that the largest multiplier is 1 (no agent is asked to move faster than before).
    """
    n = 5 if spec.virtual_index is not None else 4
    g = np.ones(n)

    def k_of(x: np.ndarray) -> float:
        return linearize(with_gains(spec, x)).kappa

    best = k_of(g)
    for _ in range(sweeps):
        for c in range(n):
            def f(v: float, c: int = c) -> float:
                x = g.copy()
                x[c] = v
                return k_of(x)
            v, k = _golden(f, MIN_GAIN_RATIO, 1.0, iters=30)
            if k < best:
                g[c], best = v, k
    g = g / np.max(g)
    return GainRecommendation(tuple(float(x) for x in g[:4]),  # type: ignore[arg-type]
                              float(g[4]) if n > 4 else 1.0, float(k_of(g)))


#: The stability margin ``dt * gain * lambda_max`` of :func:`robots_law`: the aligned law's
#: lambda_max is 1, so ``dt * gain = 1`` (near the target the error goes in one step).
ROBOTS_MARGIN = 1.0
#: The robots' law's ``deadlock_escape`` by robot kind: the escapes with the shortest tails
#: of the aligned law's sweeps at D = 0.75 d_min (docs/results/aligned.md).
ROBOTS_ESCAPE = {'single_integrator': 'pass', 'unicycle': 'tangent'}
#: ... and its ``deadlock_then``: what broke the lifted law's last convoys (docs/safety.md).
ROBOTS_THEN = ('orbit', 'none')


@dataclass(frozen=True)
class RobotsLaw:
    """The robots' law for a shape: the aligned law at ``dt * gain = 1``, its escapes."""

    gain: float             # [1/s] the gain at ROBOTS_MARGIN for the given dt
    deadlock_escape: str
    deadlock_then: tuple[str, ...] = ROBOTS_THEN
    control_law: str = 'aligned'

    def applied(self, spec: FormationSpec) -> FormationSpec:
        """Return ``spec`` under this law: its law, gain and escapes, equal gains, no metric."""
        return replace(spec, law=ControlLaw(self.control_law), gain=self.gain,
                       agent_gains=(1.0,) * 4, preconditioner='none',
                       deadlock_escape=self.deadlock_escape, deadlock_then=self.deadlock_then,
                       input_warning=None)


def robots_law(spec: FormationSpec, dt: float, margin: float = ROBOTS_MARGIN) -> RobotsLaw:
    """
    Recommend the robots' law at step ``dt`` [s]: ``control_law: aligned``.

    On every table measured it arrived from every start and fastest against T_opt
    (docs/safety.md); its Hessian is 1 on every mode of the shape, so the gain is
    ``margin / dt``; the escape by ``spec``'s robot kind.  Measured, not proven.
    """
    return RobotsLaw(margin / dt, ROBOTS_ESCAPE[spec.kinematics.value])


#: A virtual-law config whose kappa exceeds the recommendation's by this factor, or exceeds
#: :data:`KAPPA_WARN_ABSOLUTE`, gets a warning naming the recommended setting.
KAPPA_WARN_RATIO = 100.0
KAPPA_WARN_ABSOLUTE = 1e8
#: alpha below this fraction of the shortest desired distance makes the virtual coordinate
#: negligible: the law is then the gradient law in all but name.
ALPHA_NEGLIGIBLE = 1e-3
#: alpha above this many times the formation's size is outside the range ``recommend``
#: searches; kappa grows about as alpha^2 there.
ALPHA_LARGE = 30.0


def conditioning_warnings(spec: FormationSpec) -> list[str]:
    """
    Warnings about the virtual law's conditioning (one line each; none for the gradient law).

    * alpha negligible (< ALPHA_NEGLIGIBLE x the shortest desired distance): the
      almost-global guarantee is then nominal only;
    * alpha large (> ALPHA_LARGE x the formation's size);
    * kappa degenerate, above KAPPA_WARN_ABSOLUTE, or KAPPA_WARN_RATIO times the recommended
      setting's: names the recommended ``virtual_agent`` and ``alpha``.

    Cost: one :func:`recommend` (0.18 s of CPU), skipped where no kappa warning can be due:
    the recommended setting's kappa is at least 1, so a kappa of at most KAPPA_WARN_RATIO
    (the paper's example: 99.1) is never KAPPA_WARN_RATIO times it.
    """
    if spec.virtual_index is None:
        return []
    out = []
    d_min = spec.shortest_distance
    if spec.alpha < ALPHA_NEGLIGIBLE * d_min:
        out.append(f'alpha: {spec.alpha:.3g} m is below {ALPHA_NEGLIGIBLE:g} x the shortest '
                   f'desired distance ({d_min:.3g} m): the virtual coordinate is negligible, '
                   'the law is the gradient law in all but name and its almost-global '
                   'guarantee holds only nominally')
    if spec.alpha > ALPHA_LARGE * spec.scale:
        out.append(f'alpha: {spec.alpha:.3g} m is more than {ALPHA_LARGE:g} x the formation '
                   f'size ({spec.scale:.3g} m): kappa grows about as alpha^2 there')
    lin = linearize(spec)
    if not lin.degenerate and lin.kappa <= min(KAPPA_WARN_RATIO, KAPPA_WARN_ABSOLUTE):
        return out
    try:
        rec = recommend(spec)
    except ValueError:
        return out
    if (lin.degenerate or lin.kappa > KAPPA_WARN_ABSOLUTE
            or lin.kappa > KAPPA_WARN_RATIO * rec.kappa):
        what = (f'lambda_min is at rounding level ({lin.lambda_min / lin.lambda_max:.1g} '
                'lambda_max): no linear convergence rate' if lin.degenerate
                else f'kappa {lin.kappa:.3g} is {lin.kappa / rec.kappa:.3g} x the best')
        out.append(f'virtual_agent {spec.virtual_agent + 1}, alpha {spec.alpha:.4g}: {what}; '
                   f'recommended: virtual_agent: {rec.virtual_agent + 1}, '
                   f'alpha: {rec.alpha:.4g} (kappa {rec.kappa:.4g}; see analyze)')
    return out
