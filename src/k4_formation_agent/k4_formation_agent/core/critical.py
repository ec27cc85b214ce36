"""
Critical points of the gradient potential and the hybrid law's certificate (pure numpy).

The gradient law (Krick et al.) is the flow of ``v(p) = 1/4 sum_ij (|p_i - p_j|^2 - d_ij^2)^2``
[m^4].  It can stall only at a critical point of v.  Let c* be the smallest value of v at an
*incorrect* critical point (one not congruent to the target).  Every connected piece of
``{v < c*}`` then holds no critical point but correct formations, and the flow never raises
v, so once ``v(p) < c*`` the gradient law converges to the target: the hybrid law runs the
virtual law (almost global) until ``v < switch_margin * c*`` and the gradient law (fast)
after.

The certificate is **numerical**: :func:`find_critical_points` runs Newton's method on the
gradient of v from many deterministic starts (random, collinear, the target with agents
permuted, the target with one agent reflected across the line of two others), in gauge-fixed
coordinates (agent 1 at the origin, agent 2 on the x-axis), keeps the points whose gradient
vanishes to working precision, deduplicates them up to rigid motion and reflection (their six
edge lengths) and classifies each by its Hessian's inertia.  A critical point no start
reaches would be missed: the search reports its effort (starts, distinct points) and the
result is only as good as that.

Discrete time: v keeps falling under explicit-Euler steps of size h in ``{v < c*}`` while
``h * L < 2``, L the largest Hessian eigenvalue there; :func:`sublevel_curvature` samples L.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .geometry import classical_mds, EDGES, TRIANGLES
from .laws import potential

__all__ = ['CriticalPoint', 'CriticalSearch', 'find_critical_points', 'gradient_potential',
           'potential_gradient_hessian', 'sublevel_curvature']

_I = np.array([e[0] for e in EDGES])
_J = np.array([e[1] for e in EDGES])
# A[k] (8, 2): +I2 at agent i's rows, -I2 at agent j's: grad of (p_i - p_j) w.r.t. p.
_A = np.zeros((6, 8, 2))
for _k, (_i, _j) in enumerate(EDGES):
    _A[_k, 2 * _i:2 * _i + 2] = np.eye(2)
    _A[_k, 2 * _j:2 * _j + 2] = -np.eye(2)
_M = np.einsum('kad,kbd->kab', _A, _A)              # (6, 8, 8) Hessian of e_k, halved
#: Free coordinates in the gauge (p1 = 0, p2y = 0): p2x, p3x, p3y, p4x, p4y.
_FREE = np.array([2, 4, 5, 6, 7])


def gradient_potential(p: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """v(p) [m^4] of positions ``(..., 4, 2)`` [m] for squared distances ``d2`` ``(6,)``."""
    return potential(p, 0.0, np.asarray(d2, dtype=float), None)


def potential_gradient_hessian(p: np.ndarray, d2: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return v ``(B,)`` [m^4], its gradient ``(B, 8)`` [m^3] and Hessian ``(B, 8, 8)`` [m^2].

    ``p`` is ``(B, 4, 2)`` [m]; variables are ordered p1x p1y ... p4y.
    """
    diff = p[:, _I, :] - p[:, _J, :]                            # (B, 6, 2)
    e = np.einsum('bkd,bkd->bk', diff, diff) - d2               # (B, 6)
    g_k = np.einsum('kad,bkd->bka', _A, diff)                   # (B, 6, 8): grad e_k / 2
    grad = np.einsum('bk,bka->ba', e, g_k)                      # sum e_k (grad e_k) / 2
    hess = 2.0 * np.einsum('bka,bkc->bac', g_k, g_k) + np.einsum('bk,kac->bac', e, _M)
    return 0.25 * np.sum(e * e, axis=1), grad, hess


@dataclass(frozen=True)
class CriticalPoint:
    """One critical point of v, up to rigid motion and reflection."""

    distances: tuple[float, ...]   # its six edge lengths [m], edge order 12 13 14 23 24 34
    value: float                   # v there [m^4]
    inertia: tuple[int, int, int]  # Hessian eigenvalues (negative, zero, positive)
    correct: bool                  # congruent to the target (v's global minimum)
    found: int                     # how many starts ended there


@dataclass(frozen=True)
class CriticalSearch:
    """The outcome of :func:`find_critical_points`."""

    starts: int
    points: tuple[CriticalPoint, ...]   # distinct, sorted by value

    @property
    def incorrect(self) -> tuple[CriticalPoint, ...]:
        """Return the critical points not congruent to the target."""
        return tuple(c for c in self.points if not c.correct)

    @property
    def critical_value(self) -> float | None:
        """Return c*: the smallest v at an incorrect critical point [m^4] (None: none found)."""
        return min((c.value for c in self.incorrect), default=None)


def _starts(d2: np.ndarray, n_random: int, rng: np.random.Generator) -> np.ndarray:
    """Deterministic Newton starts ``(S, 4, 2)``: structured ones, then random ones."""
    target = classical_mds(d2)
    scale = float(np.sqrt(np.mean(d2)))
    out = []
    for perm in np.array(np.meshgrid(*[range(4)] * 4)).T.reshape(-1, 4):
        if len(set(perm)) == 4:
            out.append(target[perm])                          # agents swapped (24)
    for tri in TRIANGLES:                                     # one agent flipped (12)
        for k in tri:
            a, b = [t for t in tri if t != k]
            q = target.copy()
            u = (q[b] - q[a]) / np.linalg.norm(q[b] - q[a])
            r = q[k] - q[a]
            q[k] = q[a] + 2 * (r @ u) * u - r
            out.append(q)
    line = rng.uniform(-1.5, 1.5, (n_random // 4, 4)) * scale   # collinear
    out += list(np.stack([line, np.zeros_like(line)], axis=-1))
    out += list(rng.uniform(-1.5, 1.5, (n_random, 4, 2)) * scale)
    return np.array(out)


def _newton(p: np.ndarray, d2: np.ndarray, iterations: int) -> np.ndarray:
    """Run damped Newton steps on grad v = 0 in the gauge (p1 = 0, p2y = 0)."""
    scale = float(np.sqrt(np.mean(d2)))
    p = p - p[:, :1]                                        # agent 1 at the origin
    ang = np.arctan2(p[:, 1, 1], p[:, 1, 0])                # agent 2 onto the x-axis
    c, s = np.cos(-ang), np.sin(-ang)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)   # (B, 2, 2)
    p = np.einsum('bij,bkj->bki', rot, p)
    x = p.reshape(-1, 8)
    for _ in range(iterations):
        _, grad, hess = potential_gradient_hessian(x.reshape(-1, 4, 2), d2)
        g = grad[:, _FREE]
        h = hess[:, _FREE][:, :, _FREE]
        step = -np.einsum('bij,bj->bi', np.linalg.pinv(h, rcond=1e-12), g)
        big = np.max(np.abs(step), axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.5 * scale / np.maximum(big, 1e-300))   # damped far away
        x[:, _FREE] += step
    return x.reshape(-1, 4, 2)


@lru_cache(maxsize=32)
def _search(d2_key: tuple[float, ...], n_random: int, seed: int,
            iterations: int) -> CriticalSearch:
    d2 = np.array(d2_key)
    scale = float(np.sqrt(np.mean(d2)))
    rng = np.random.default_rng(seed)
    starts = _starts(d2, n_random, rng)
    p = _newton(starts, d2, iterations)
    v, grad, hess = potential_gradient_hessian(p, d2)
    ok = np.all(np.isfinite(grad), axis=1) & (np.max(np.abs(p), axis=(1, 2)) < 1e3 * scale)
    ok &= np.linalg.norm(grad, axis=1) <= 1e-9 * scale ** 3
    dist = np.linalg.norm(p[:, _I] - p[:, _J], axis=-1)      # (B, 6)
    target = np.sqrt(np.maximum(d2, 0.0))
    fit = _newton(classical_mds(d2)[None], d2, iterations)[0]
    fit_d = np.linalg.norm(fit[_I] - fit[_J], axis=-1)
    groups: list[list[int]] = []
    for b in np.flatnonzero(ok):
        for g in groups:
            if np.max(np.abs(dist[g[0]] - dist[b])) <= 1e-6 * scale:
                g.append(int(b))
                break
        else:
            groups.append([int(b)])
    points = []
    for g in groups:
        b = g[0]
        w = np.linalg.eigvalsh(hess[b])
        tol = 1e-9 * max(float(np.max(np.abs(w))), 1e-300)
        inertia = (int(np.sum(w < -tol)), int(np.sum(np.abs(w) <= tol)), int(np.sum(w > tol)))
        correct = bool(np.max(np.abs(dist[b] - fit_d)) <= 1e-6 * scale
                       or np.max(np.abs(dist[b] - target)) <= 1e-6 * scale)
        points.append(CriticalPoint(tuple(float(x) for x in dist[b]), float(v[b]), inertia,
                                    correct, len(g)))
    points.sort(key=lambda c: c.value)
    return CriticalSearch(len(starts), tuple(points))


#: Random starts of the default search (plus 36 structured and starts // 4 collinear ones).
DEFAULT_STARTS = 400


def find_critical_points(d2: np.ndarray, n_random: int = DEFAULT_STARTS, seed: int = 0,
                         iterations: int = 60) -> CriticalSearch:
    """
    Search the critical points of v for squared distances ``d2`` ``(6,)`` [m^2].

    Deterministic for given arguments (and cached per process).  See the module docstring.
    """
    return _search(tuple(float(x) for x in np.asarray(d2, dtype=float)), int(n_random),
                   int(seed), int(iterations))


def sublevel_curvature(d2: np.ndarray, level: float, samples: int = 2000,
                       seed: int = 0) -> float:
    """
    Sample the largest Hessian eigenvalue L [m^2] of v over ``{v < level}``.

    Points: the target perturbed at random by up to the size of the formation (each kept only
    below ``level``), plus the whole paths of the gradient flow from random starts once they
    are below ``level``.  A lower bound on the true maximum, so the safe step ``2 / L`` it
    gives is checked with a margin (see :func:`..model.hybrid_warnings`).
    """
    d2 = np.asarray(d2, dtype=float)
    rng = np.random.default_rng(seed)
    scale = float(np.sqrt(np.mean(d2)))
    target = classical_mds(d2)
    radii = scale * np.geomspace(1e-3, 1.0, samples)[:, None, None]
    pts = target + radii * rng.normal(size=(samples, 4, 2))
    v = gradient_potential(pts, d2)
    pts = pts[v < level]
    # paths of the gradient flow, small steps, from random starts
    flow = rng.uniform(-1.5, 1.5, (samples // 4, 4, 2)) * scale
    _, _, h0 = potential_gradient_hessian(target[None], d2)
    step = 0.2 / float(np.max(np.linalg.eigvalsh(h0[0])))
    kept = [pts]
    for _ in range(200):
        _, grad, _ = potential_gradient_hessian(flow, d2)
        big = np.max(np.abs(grad), axis=1, keepdims=True) * step
        flow = flow - (grad * np.minimum(1.0, 0.02 * scale / np.maximum(big, 1e-300))
                       * step).reshape(-1, 4, 2)
        below = flow[gradient_potential(flow, d2) < level]
        kept.append(below[::4])
    allp = np.concatenate(kept)
    if not allp.size:
        return float(np.max(np.linalg.eigvalsh(h0[0])))
    _, _, hess = potential_gradient_hessian(allp, d2)
    return float(np.max(np.linalg.eigvalsh(hess)[:, -1]))
