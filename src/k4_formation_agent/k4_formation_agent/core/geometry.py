"""
Formation geometry of the K4 graph in the plane (pure numpy, no ROS).

Conventions used throughout the core:

* Agents are labelled 1..4 in configs and messages and indexed 0..3 in arrays.
* The six edges are always ordered (1,2) (1,3) (1,4) (2,3) (2,4) (3,4); see :data:`EDGES`.
* Positions are ``(..., 4, 2)`` arrays [m; world frame] with any leading batch shape.
* Squared distances are ``(..., 6)`` arrays [m^2] in edge order.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    'EDGES',
    'EDGE_LABELS',
    'TRIANGLES',
    'RealizabilityError',
    'Realizability',
    'cayley_menger_determinant',
    'check_realizable',
    'judge_fit',
    'decimals_of',
    'rounding_of',
    'classical_mds',
    'distance_errors',
    'edge_index',
    'incidence_matrix',
    'neighbours',
    'pairwise_squared_distances',
    'shape_error',
    'triangle_is_degenerate',
    'virtual_squared_distances',
]

#: The six K4 edges as 0-based index pairs, in the order used by every array and message.
EDGES: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
#: Human-readable 1-based labels of :data:`EDGES`, e.g. ``'12'``.
EDGE_LABELS: tuple[str, ...] = tuple(f'{i + 1}{j + 1}' for i, j in EDGES)
#: The four triangles of K4 (0-based vertex triples).
TRIANGLES: tuple[tuple[int, int, int], ...] = ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))

# Relative tolerance on dimensionless degeneracy measures: inputs typed by hand carry rounding
# errors around 1e-12 relative; anything within 1e-9 of degenerate is treated as degenerate.
_DEGENERACY_RTOL = 1e-9
# Relative tolerance on the normalised Cayley-Menger determinant det(C) / (mean d^2)^3.
# A tetrahedron of height h over a base of size L has a normalised determinant of order
# (h / L)^2; below 1e-8 (h/L < 1e-4) the distances are planar to working precision.
_CAYLEY_MENGER_RTOL = 1e-8
# Distances typed by hand are rounded (sqrt(10) = 3.1623): a set whose best planar fit
# (classical MDS) reproduces every distance to 1e-4 of the formation's size is accepted with a
# warning; beyond that it is reported as 3-D (det > 0) or not realisable (det < 0).
PLANAR_RESIDUAL_RTOL = 1e-4
# Distances typed with k decimals carry rounding errors up to 0.5e-k.  A least-squares planar
# fit of a planar set so rounded misses a distance by at most 2.7 rounding units (measured on
# 400 random shapes rounded to 2 decimals; 99 %: 2.1), so up to 3 units are read as rounding,
# never more than ROUNDING_MAX_RTOL of the shortest distance.
ROUNDING_SLACK = 3.0
ROUNDING_MAX_RTOL = 0.01


class RealizabilityError(ValueError):
    """The desired distances cannot be realised as a rigid planar K4 formation."""


class Realizability(NamedTuple):
    """Diagnostics of a distance set."""

    #: det(C) / (mean squared distance)^3: zero for planar shapes, > 0 for 3-D tetrahedra.
    normalized_cayley_menger: float
    #: 16 * area^2 / (a^2 + b^2 + c^2)^2 for each triangle in :data:`TRIANGLES`.
    normalized_triangle_areas: tuple[float, float, float, float]
    #: max |d_ij(MDS fit) - d_ij| [m]: how far the best planar shape is from the distances.
    planar_residual: float

    #: Distance error [m] that the rounding of the given values explains (0: exact input).
    rounding: float = 0.0
    #: True while the verdict waits for the least-squares planar fit (see :func:`judge_fit`).
    fit_needed: bool = False

    @property
    def warning(self) -> str | None:
        """Return a one-line warning for slightly inconsistent (rounded) input, else None."""
        if abs(self.normalized_cayley_menger) <= _CAYLEY_MENGER_RTOL:
            return None
        return (f'the distances are planar only to {self.planar_residual:.2g} m (rounded '
                'input): the formation settles to its best planar fit, and convergence is '
                "judged against that fit's residual")


def edge_index(i: int, j: int) -> int:
    """Return the position of edge {i, j} (0-based agents) in :data:`EDGES`."""
    a, b = (i, j) if i < j else (j, i)
    return EDGES.index((a, b))


def neighbours(i: int) -> tuple[int, int, int]:
    """Return the three neighbours of agent ``i`` (0-based) in ascending order."""
    return tuple(j for j in range(4) if j != i)  # type: ignore[return-value]


def incidence_matrix() -> np.ndarray:
    """Return the (6, 4) oriented incidence matrix: +1 at each edge's 1st vertex, -1 at its 2nd."""
    inc = np.zeros((6, 4))
    for k, (i, j) in enumerate(EDGES):
        inc[k, i] = 1.0
        inc[k, j] = -1.0
    return inc


def pairwise_squared_distances(p: np.ndarray) -> np.ndarray:
    """Squared edge lengths of positions ``p`` ``(..., 4, 2)`` [m] -> ``(..., 6)`` [m^2]."""
    p = np.asarray(p, dtype=float)
    i = [e[0] for e in EDGES]
    j = [e[1] for e in EDGES]
    diff = p[..., i, :] - p[..., j, :]
    return np.einsum('...k,...k->...', diff, diff)


def distance_errors(p: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Signed distance errors ``||p_i - p_j|| - d_ij`` ``(..., 6)`` [m] in edge order."""
    return np.sqrt(pairwise_squared_distances(p)) - np.sqrt(np.asarray(d2, dtype=float))


def virtual_squared_distances(d2: np.ndarray, alpha: float, virtual_agent: int) -> np.ndarray:
    """
    Squared distances D_ij^2 of the paper's virtual tetrahedron, ``(6,)`` [m^2].

    D_ij = d_ij on edges not touching the virtual agent and D_ij^2 = d_ij^2 + alpha^2 on the
    three edges that do.  ``virtual_agent`` is 0-based (the paper's agent 4 is index 3).
    """
    out = np.array(d2, dtype=float, copy=True)
    for k, (i, j) in enumerate(EDGES):
        if virtual_agent in (i, j):
            out[k] += alpha * alpha
    return out


def cayley_menger_determinant(d2: np.ndarray) -> float:
    """
    Cayley-Menger determinant det(C) of six squared distances [m^6].

    Equals 288 V^2 for a tetrahedron of volume V: zero for planar shapes, positive for
    tetrahedra, negative for distance sets not realisable in any Euclidean space.
    """
    d2 = np.asarray(d2, dtype=float)
    m = np.zeros((5, 5))
    for k, (i, j) in enumerate(EDGES):
        m[i, j] = m[j, i] = d2[k]
    m[4, :4] = m[:4, 4] = 1.0
    return float(np.linalg.det(m))


def _normalized_triangle_area(a2: float, b2: float, c2: float) -> float:
    """16 area^2 / (a^2+b^2+c^2)^2 by Heron's formula in squared lengths (dimensionless)."""
    heron = 2.0 * (a2 * b2 + b2 * c2 + c2 * a2) - (a2 * a2 + b2 * b2 + c2 * c2)
    return heron / (a2 + b2 + c2) ** 2


def triangle_is_degenerate(d2: np.ndarray, triangle: tuple[int, int, int]) -> bool:
    """Tell whether the triangle (0-based vertex triple) of squared distances ``d2`` is flat."""
    a, b, c = (edge_index(triangle[0], triangle[1]), edge_index(triangle[0], triangle[2]),
               edge_index(triangle[1], triangle[2]))
    return abs(_normalized_triangle_area(d2[a], d2[b], d2[c])) <= _DEGENERACY_RTOL


def check_realizable(d2: np.ndarray, key: str = 'desired_squared_distances',
                     rounding: float = 0.0) -> Realizability:
    """
    Check that six squared distances describe a rigid planar K4 formation.

    Raises :class:`RealizabilityError` with a one-line message naming ``key`` when a triangle
    inequality fails, a triangle or the whole shape is degenerate (collinear), or the
    Cayley-Menger determinant says the distances need three dimensions.  All tolerances are
    relative (the tests scale shapes by 1000), so the verdict does not depend on units.

    ``rounding`` [m] is the largest distance error the rounding of the given values can
    explain (see :func:`rounding_of`).  A set whose best planar fit by classical MDS misses
    a distance, but whose digits carry rounding, is not decided here: the least-squares
    planar fit (the gradient law's limit, computed by the model) decides it, through
    :func:`judge_fit`; the result then has ``fit_needed`` set.
    """
    d2 = np.asarray(d2, dtype=float)
    areas = []
    for tri in TRIANGLES:
        a, b, c = (edge_index(tri[0], tri[1]), edge_index(tri[0], tri[2]),
                   edge_index(tri[1], tri[2]))
        areas.append(_normalized_triangle_area(d2[a], d2[b], d2[c]))
    labels = [''.join(str(v + 1) for v in tri) for tri in TRIANGLES]
    for lab, area in zip(labels, areas):
        if area < -_DEGENERACY_RTOL:
            sides = ', '.join(
                f'd{lab[x]}{lab[y]}='
                f'{np.sqrt(d2[edge_index(int(lab[x]) - 1, int(lab[y]) - 1)]):.6g}'
                for x, y in ((0, 1), (0, 2), (1, 2)))
            raise RealizabilityError(
                f'{key}: triangle {lab} violates the triangle inequality ({sides})')
    if all(abs(a) <= _DEGENERACY_RTOL for a in areas):
        raise RealizabilityError(
            f'{key}: degenerate target: all four agents are collinear, the formation is not rigid')
    scale = float(np.mean(d2))
    cm = cayley_menger_determinant(d2) / scale ** 3
    fit = classical_mds(d2)
    residual = float(np.max(np.abs(np.sqrt(pairwise_squared_distances(fit)) - np.sqrt(d2))))
    result = Realizability(cm, tuple(areas), residual, rounding)  # type: ignore[arg-type]
    if abs(cm) > _CAYLEY_MENGER_RTOL and residual > PLANAR_RESIDUAL_RTOL * np.sqrt(scale):
        if _allowed_misfit(d2, rounding) > 0:
            return result._replace(fit_needed=True)
        raise _not_planar(d2, key, result)
    return result._replace(rounding=0.0)


def _allowed_misfit(d2: np.ndarray, rounding: float) -> float:
    """Return the misfit [m] that rounding explains: 3 roundings, at most 1 % of d_min."""
    return min(ROUNDING_SLACK * rounding, ROUNDING_MAX_RTOL * float(np.sqrt(np.min(d2))))


def _not_planar(d2: np.ndarray, key: str, real: Realizability) -> RealizabilityError:
    cm, residual, rounding = real.normalized_cayley_menger, real.planar_residual, real.rounding
    d_min = float(np.sqrt(np.min(d2)))
    what = ('realisable only in 3-D, not in the plane' if cm > 0
            else 'not realisable in any dimension')
    explained = (f'rounding of the given digits explains {rounding:.2g} m, accepted up to '
                 f'{ROUNDING_SLACK:g} x that' if rounding > 0
                 else 'the values carry no rounding: integers or full precision')
    return RealizabilityError(
        f'{key}: distances are {what}: the best planar fit misses a distance by '
        f'{residual:.3g} m = {residual / d_min:.3g} of the shortest distance ({explained}; '
        f'normalised Cayley-Menger determinant {cm:.3g})')


def judge_fit(d2: np.ndarray, key: str, real: Realizability,
              fit_residual: float) -> Realizability:
    """
    Decide a rounded set that :func:`check_realizable` left to the least-squares fit.

    ``fit_residual`` [m] is the largest distance error of the least-squares planar fit.  The
    set is accepted when the better of the two fits is within ``ROUNDING_SLACK`` roundings
    (and 1 % of the shortest distance) and refused with :class:`RealizabilityError` (one line
    naming ``key``, how far from planar it is) otherwise.  A set that needed no fit is
    returned unchanged.
    """
    if not real.fit_needed:
        return real
    d2 = np.asarray(d2, dtype=float)
    judged = real._replace(planar_residual=min(real.planar_residual, float(fit_residual)),
                           fit_needed=False)
    if judged.planar_residual <= _allowed_misfit(d2, real.rounding):
        return judged
    raise _not_planar(d2, key, judged)


def decimals_of(x: float) -> int | None:
    """Digits after the point of the shortest decimal form of ``x``; None for integers."""
    for k in range(18):
        if float(f'{x:.{k}f}') == x:
            return k or None
    return 17


def rounding_of(values: np.ndarray, squared: bool) -> float:
    """
    Largest distance error [m] explained by rounding the given values to their digits.

    A value with k decimals (its shortest form) is within 0.5e-k of what was meant; an
    integer counts as exact.  ``squared``: the values are d^2, so the distance error is
    0.5e-k / (2 d).
    """
    out = 0.0
    for v in np.asarray(values, dtype=float):
        k = decimals_of(float(v))
        if k is None:
            continue
        unit = 0.5 * 10.0 ** -k
        out = max(out, unit / (2.0 * np.sqrt(v)) if squared else unit)
    return out


def classical_mds(d2: np.ndarray) -> np.ndarray:
    """
    Realise six squared distances in the plane by classical MDS (the reference).

    Returns ``(4, 2)`` positions [m] centred on the centroid; unique up to rotation and
    reflection.  Agent 1 is then moved to the origin and agent 2 onto the positive x-axis, and
    the result is reflected so that agent 3 has y >= 0, so the output is deterministic.
    """
    d2 = np.asarray(d2, dtype=float)
    sq = np.zeros((4, 4))
    for k, (i, j) in enumerate(EDGES):
        sq[i, j] = sq[j, i] = d2[k]
    centring = np.eye(4) - np.full((4, 4), 0.25)
    gram = -0.5 * centring @ sq @ centring
    w, v = np.linalg.eigh(gram)
    order = np.argsort(w)[::-1][:2]
    x = v[:, order] * np.sqrt(np.clip(w[order], 0.0, None))
    x = x - x[0]
    ang = np.arctan2(x[1, 1], x[1, 0])
    c, s = np.cos(-ang), np.sin(-ang)
    x = x @ np.array([[c, s], [-s, c]])
    if x[2, 1] < 0:
        x[:, 1] = -x[:, 1]
    return x


def shape_error(p: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """
    RMS position error [m] between ``p`` ``(..., 4, 2)`` and ``reference`` ``(4, 2)``.

    Measured after the best rigid alignment, reflections included (orthogonal Procrustes), so
    it is zero exactly when ``p`` is congruent to the reference.  Returns shape ``(...)``.
    """
    p = np.asarray(p, dtype=float)
    ref = np.asarray(reference, dtype=float)
    a = p - p.mean(axis=-2, keepdims=True)
    b = ref - ref.mean(axis=-2, keepdims=True)
    cross = np.einsum('...ki,kj->...ij', a, b)
    u, _, vt = np.linalg.svd(cross)
    rot = u @ vt
    aligned = a @ rot
    return np.sqrt(np.mean(np.sum((aligned - b) ** 2, axis=-1), axis=-1))
