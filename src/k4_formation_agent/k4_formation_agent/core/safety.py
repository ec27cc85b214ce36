"""
The safety filter: decentralised barrier certificates in each agent's own frame (numpy only).

Agent i has its nominal command u (after its gains, before the speed limit) and the relative
positions r_j = p_j - p_i of its three neighbours, both in its own frame.  With
h_j = |r_j|^2 - D^2 (D the safety distance) it applies

    u* = argmin |u' - u|^2   subject to   r_j . u' <= (gamma / 4) h_j   for each neighbour j,

taking half of each pair's responsibility (the other agent of the pair takes the other
half).  The rule uses only lengths and dot products, so it is rotation invariant: the
agent's own frame gives the same world velocity as any other frame.

**Exact solution.**  Two variables, three half-planes: the projection of u onto the
polygon is u itself, or its projection onto one constraint's line, or a vertex (two lines'
intersection), whichever is feasible and closest (the projection onto a convex set is
unique, and it is one of these candidates).  :func:`filter_commands` evaluates the seven
candidates for a whole batch at once and keeps the closest feasible one, so the KKT
conditions hold to rounding (``tests/test_safety.py`` checks them, and the solution against
``quadprog`` on 10,000 random instances).

**Infeasible sets** (a pair already closer than D, say from noise, with neighbours on both
sides) never fail: the command is then the *least violating* one, the projection of u onto
the constraints relaxed by the smallest common slack s* that makes them feasible,

    s* = min_u max_j (r_j . u - (gamma / 4) h_j) / |r_j|,

computed exactly from the LP dual (the barycentric weights of the normals that positively
span the plane, or the two opposite ones).  It moves the agent as far from every violated
constraint as the geometry allows; the flag ``infeasible`` says it happened.

**Why it keeps pairs apart** (single integrators, explicit Euler, docs/safety.md): summing
the two agents' constraints, ``r_ij . (u_i - u_j) <= (gamma / 2) h_ij``; then
``h(k+1) = h(k) + 2 dt r.(u_j - u_i) + dt^2 |u_j - u_i|^2 >= (1 - gamma dt) h(k) >= 0``
for ``gamma dt <= 1``.  A speed limit's factor in (0, 1] keeps each constraint while
``h >= 0``.

**Why the laws still descend**: u* is the projection of u onto a convex set holding 0 (all
``h >= 0``), so ``u . u* >= |u*|^2 >= 0`` and each law's potential never increases.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ['ESCAPES', 'ESCAPE_TEXT', 'SafetyResult', 'barrier_bounds', 'escape_nominal',
           'filter_command', 'filter_commands', 'least_violation', 'safe_commands',
           'safe_rows']

#: The deadlock escapes (``deadlock_escape``), and their one-line description.
ESCAPES: tuple[str, ...] = ('none', 'tangent', 'slide')
ESCAPE_TEXT = ("'slide' (an agent the barrier holds goes around that neighbour, to its right; "
               "the best measured), 'tangent' (a sideways term added), 'none' (the filter alone)")
#: Relative tolerance of the feasibility test (the constraints are assembled from products of
#: lengths and speeds, exact to a few ulps).
FEASIBILITY_RTOL = 1e-9
_PAIRS = ((0, 1), (0, 2), (1, 2))


class SafetyResult(NamedTuple):
    """What the filter did, batch-shaped ``(...)`` like its input."""

    command: np.ndarray       # (..., 2) the filtered command, in the frame of the input
    active: np.ndarray        # (...) bool: the filter changed the command
    infeasible: np.ndarray    # (...) bool: the constraints had no common point


def barrier_bounds(rel: np.ndarray, safety_distance: float, safety_gain: float) -> np.ndarray:
    """Return ``(gamma / 4) (|r_j|^2 - D^2)`` ``(..., 3)`` [m^2/s] for ``rel`` ``(..., 3, 2)``."""
    rel = np.asarray(rel, dtype=float)
    h = np.einsum('...jd,...jd->...j', rel, rel) - safety_distance ** 2
    return 0.25 * safety_gain * h


def _solve(ux: np.ndarray, uy: np.ndarray, ax: list[np.ndarray], ay: list[np.ndarray],
           bb: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Project ``(ux, uy)`` ``(N,)`` onto ``{x: a_j . x <= b_j}``, one array per component.

    ``ax``, ``ay``, ``bb``: three ``(N,)`` arrays each (the constraints' normals and bounds).
    Returns ``(x, y, feasible)`` ``(N,)``; where infeasible, ``(x, y)`` is ``u``.  No small
    trailing axes: it runs on whole batches.
    """
    n2 = [ax[j] * ax[j] + ay[j] * ay[j] for j in range(3)]
    norm = [np.sqrt(x) for x in n2]
    speed = np.hypot(ux, uy)
    cands: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = [(ux, uy, None)]
    for j in range(3):                       # the projections onto each line
        live = n2[j] > 0
        t = (ax[j] * ux + ay[j] * uy - bb[j]) / np.where(live, n2[j], 1.0)
        cands.append((ux - t * ax[j], uy - t * ay[j], live))
    for i, j in _PAIRS:                      # the vertices: each pair of lines
        det = ax[i] * ay[j] - ay[i] * ax[j]
        live = np.abs(det) > 1e-12 * norm[i] * norm[j]
        d = np.where(live, det, 1.0)
        cands.append(((bb[i] * ay[j] - ay[i] * bb[j]) / d,
                      (ax[i] * bb[j] - bb[i] * ax[j]) / d, live))
    best_d = np.full(ux.shape[0], np.inf)
    x, y = ux.copy(), uy.copy()
    # rounding in a . c scales with |c| and with |u| (each candidate is computed from u)
    tol_n = [FEASIBILITY_RTOL * nj for nj in norm]
    bound = [bj + FEASIBILITY_RTOL * np.abs(bj) + 1e-300 for bj in bb]
    for cx, cy, live in cands:
        size = np.hypot(cx, cy)
        size += speed
        ok = np.ones(ux.shape[0], dtype=bool) if live is None else live.copy()
        for j in range(3):
            lhs = ax[j] * cx
            lhs += ay[j] * cy
            lhs -= tol_n[j] * size
            ok &= lhs <= bound[j]
        d = (cx - ux) ** 2
        d += (cy - uy) ** 2
        better = ok & (d < best_d)
        best_d[better] = d[better]
        x[better] = cx[better]
        y[better] = cy[better]
    return x, y, np.isfinite(best_d)


def _solve_single(ux: np.ndarray, uy: np.ndarray, ax: list[np.ndarray], ay: list[np.ndarray],
                  bb: list[np.ndarray], over: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Project where ``u`` violates one constraint only and its line's projection is feasible.

    ``over`` ``(3, N)`` flags the violated constraints.  Where exactly one is violated and
    the projection onto its line satisfies the other two (with :func:`_solve`'s tolerance),
    that projection is the solution (KKT: feasible, ``u - x`` along that normal, with a
    positive multiplier); the flag is False elsewhere (those rows go to :func:`_solve`).
    Most filtered commands are of this kind, at a third of the candidates' cost.
    """
    single = np.sum(over, axis=0) == 1
    j = np.argmax(over, axis=0)
    col = np.arange(ux.shape[0])
    a_x, a_y = np.stack(ax), np.stack(ay)
    bj, ajx, ajy = np.stack(bb)[j, col], a_x[j, col], a_y[j, col]
    n2 = ajx * ajx + ajy * ajy
    single &= n2 > 0
    t = (ajx * ux + ajy * uy - bj) / np.where(single, n2, 1.0)
    x, y = ux - t * ajx, uy - t * ajy
    size = np.hypot(x, y)
    size += np.hypot(ux, uy)
    for k in range(3):
        lhs = ax[k] * x
        lhs += ay[k] * y
        lhs -= FEASIBILITY_RTOL * np.sqrt(ax[k] * ax[k] + ay[k] * ay[k]) * size
        single &= (lhs <= bb[k] + FEASIBILITY_RTOL * np.abs(bb[k]) + 1e-300) | (j == k)
    return np.where(single, x, ux), np.where(single, y, uy), single


def least_violation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Return the smallest common slack ``s*`` ``(N,)`` [m/s] that makes the constraints hold.

    That is: ``a_j . x <= b_j + s |a_j|`` feasible (``a`` ``(N, 3, 2)``, ``b`` ``(N, 3)``);
    ``-inf`` where the set is feasible already.  By LP duality
    ``s* = max -sum_j w_j b_j / |a_j|`` over weights ``w >= 0``, ``sum w = 1``, with
    ``sum_j w_j a_j / |a_j| = 0``: the barycentric weights of the three unit normals (when
    they positively span the plane) or ``(1/2, 1/2)`` on two opposite ones.
    """
    norms = np.sqrt(np.einsum('njd,njd->nj', a, a))
    live = norms > 0
    unit = a / np.where(live, norms, 1.0)[..., None]
    bh = b / np.where(live, norms, 1.0)
    best = np.full(a.shape[0], -np.inf)
    # three normals: solve [n1 n2 n3; 1 1 1] w = [0 0 1]
    m = np.concatenate([np.swapaxes(unit, 1, 2), np.ones((a.shape[0], 1, 3))], axis=1)
    det = np.linalg.det(m)
    ok3 = np.all(live, axis=1) & (np.abs(det) > 1e-12)
    rhs = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (a.shape[0], 3))[..., None]
    w = np.linalg.solve(np.where(ok3[:, None, None], m, np.eye(3)), rhs)[..., 0]
    ok3 &= np.all(w >= -1e-12, axis=1)
    best = np.where(ok3, np.maximum(best, -np.sum(w * bh, axis=1)), best)
    for i, j in _PAIRS:
        opposite = live[:, i] & live[:, j] & (
            np.einsum('nd,nd->n', unit[:, i], unit[:, j]) < -1.0 + 1e-9)
        best = np.where(opposite, np.maximum(best, -0.5 * (bh[:, i] + bh[:, j])), best)
    return best


def filter_commands(u: np.ndarray, rel: np.ndarray, safety_distance: float,
                    safety_gain: float) -> SafetyResult:
    """
    Filter nominal commands ``u`` ``(..., 2)`` [m/s] given ``rel`` ``(..., 3, 2)`` [m].

    ``u`` and ``rel`` are in the same frame (any: the agent's own in the agents, the world in
    the model); the result is in that frame.  ``safety_distance`` 0 returns ``u`` unchanged.
    Only the commands that violate a constraint are projected (most are not), and a handful
    of commands is filtered one by one (:func:`filter_command`, the same solution without
    numpy's per-call overhead).
    """
    u = np.asarray(u, dtype=float)
    shape = u.shape[:-1]
    if safety_distance <= 0:
        zero = np.zeros(shape, dtype=bool)
        return SafetyResult(u, zero, zero)
    uf = u.reshape(-1, 2)
    a = np.asarray(rel, dtype=float).reshape(-1, 3, 2)
    if uf.shape[0] <= _ONE_BY_ONE:
        out = [filter_command(uf[n], a[n], safety_distance, safety_gain)
               for n in range(uf.shape[0])]
        return SafetyResult(np.array([o[0] for o in out]).reshape(u.shape),
                            np.array([o[1] for o in out]).reshape(shape),
                            np.array([o[2] for o in out]).reshape(shape))
    x, y, moved, infeasible = _filter_xy(uf[:, 0], uf[:, 1], a[..., 0].T, a[..., 1].T,
                                         safety_distance, safety_gain)
    return SafetyResult(np.stack([x, y], axis=-1).reshape(u.shape), moved.reshape(shape),
                        infeasible.reshape(shape))


def _filter_xy(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
               safety_distance: float, safety_gain: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    :func:`filter_commands` on components: ``ux, uy`` ``(N,)`` [m/s], ``rx, ry`` ``(3, N)`` [m].

    Returns ``(x, y, moved, infeasible)`` ``(N,)``.  Only the commands that violate a
    constraint are projected.
    """
    r2 = rx * rx
    r2 += ry * ry
    b = r2 - safety_distance ** 2
    b *= 0.25 * safety_gain                                  # (3, N) [m^2/s]
    au = rx * ux
    au += ry * uy
    tol = np.sqrt(r2)
    tol *= np.hypot(ux, uy)
    tol += np.abs(b)
    tol *= FEASIBILITY_RTOL
    au -= b
    x, y = ux.copy(), uy.copy()
    moved = np.zeros(ux.shape[0], dtype=bool)
    infeasible = np.zeros(ux.shape[0], dtype=bool)
    idx = np.flatnonzero(np.any(au > tol, axis=0))         # the commands the filter changes
    if not idx.size:
        return x, y, moved, infeasible
    uxi, uyi = ux[idx], uy[idx]
    ax, ay, bb = list(rx[:, idx]), list(ry[:, idx]), list(b[:, idx])
    over = au[:, idx] > tol[:, idx]
    xi, yi, ok = _solve_single(uxi, uyi, ax, ay, bb, over)
    rest = np.flatnonzero(~ok)                # several constraints: all candidates
    if rest.size:
        xr, yr, okr = _solve(uxi[rest], uyi[rest], [c[rest] for c in ax],
                             [c[rest] for c in ay], [c[rest] for c in bb])
        xi[rest], yi[rest], ok[rest] = xr, yr, okr
    if not np.all(ok):
        bad = np.flatnonzero(~ok)
        ai = np.stack([rx[:, idx[bad]].T, ry[:, idx[bad]].T], axis=-1)      # (n, 3, 2)
        bi = b[:, idx[bad]].T
        s = least_violation(ai, bi)
        s = np.where(np.isfinite(s), s, 0.0)
        slack = (s + 1e-9 * np.abs(s) + 1e-300)[:, None] * np.sqrt(
            np.einsum('njd,njd->nj', ai, ai))
        relaxed = bi + slack
        xb, yb, _ = _solve(uxi[bad], uyi[bad], [ai[:, j, 0] for j in range(3)],
                           [ai[:, j, 1] for j in range(3)], [relaxed[:, j] for j in range(3)])
        xi[bad], yi[bad] = xb, yb
        infeasible[idx[bad]] = True
    x[idx], y[idx] = xi, yi
    moved[idx] = (xi - uxi) ** 2 + (yi - uyi) ** 2 > 1e-12 * (uxi * uxi + uyi * uyi) + 1e-300
    return x, y, moved, infeasible


#: Up to this many commands are filtered one by one in plain Python (faster than numpy here).
_ONE_BY_ONE = 8


def _solve_one(ux: float, uy: float, a: list[tuple[float, float]],
               b: list[float]) -> tuple[float, float] | None:
    """Project (ux, uy) onto ``{x: a_j . x <= b_j}``, or None if empty (pure Python)."""
    speed = math.hypot(ux, uy)

    def feasible(x: float, y: float) -> bool:
        r = math.hypot(x, y) + speed        # rounding scales with |x| and |u| (x is from u)
        for (ax, ay), bj in zip(a, b):
            if ax * x + ay * y > bj + FEASIBILITY_RTOL * (math.hypot(ax, ay) * r + abs(bj)):
                return False
        return True

    if feasible(ux, uy):
        return ux, uy
    best, best_d = None, math.inf
    for (ax, ay), bj in zip(a, b):
        n2 = ax * ax + ay * ay
        if n2 > 0:
            t = (ax * ux + ay * uy - bj) / n2
            x, y = ux - t * ax, uy - t * ay
            d = (x - ux) ** 2 + (y - uy) ** 2
            if d < best_d and feasible(x, y):
                best, best_d = (x, y), d
    for i, j in _PAIRS:
        (aix, aiy), (ajx, ajy) = a[i], a[j]
        det = aix * ajy - aiy * ajx
        if abs(det) <= 1e-12 * math.hypot(aix, aiy) * math.hypot(ajx, ajy):
            continue
        x = (b[i] * ajy - aiy * b[j]) / det
        y = (aix * b[j] - b[i] * ajx) / det
        d = (x - ux) ** 2 + (y - uy) ** 2
        if d < best_d and feasible(x, y):
            best, best_d = (x, y), d
    return best


def filter_command(u: np.ndarray, rel: np.ndarray, safety_distance: float,
                   safety_gain: float) -> tuple[np.ndarray, bool, bool]:
    """
    Filter one agent's command ``u`` ``(2,)`` [m/s] given ``rel`` ``(3, 2)`` [m], same frame.

    The same solution as :func:`filter_commands` (a test checks both against quadprog),
    computed in plain Python floats: about 10 us a call, where numpy's per-call overhead
    makes the batched form cost about 1 ms for one agent.  Returns ``(command, active,
    infeasible)``.
    """
    ux, uy = float(u[0]), float(u[1])
    if safety_distance <= 0:
        return np.array([ux, uy]), False, False
    a = [(float(r[0]), float(r[1])) for r in rel]
    quarter = 0.25 * safety_gain
    b = [quarter * (ax * ax + ay * ay - safety_distance ** 2) for ax, ay in a]
    x = _solve_one(ux, uy, a, b)
    if x is None:                      # infeasible: the least violating command
        aa, bb = np.array([a]), np.array([b])
        s = float(least_violation(aa, bb)[0])
        s = s if math.isfinite(s) else 0.0
        slack = (s + 1e-9 * abs(s) + 1e-300)
        x = _solve_one(ux, uy, a, [bj + slack * math.hypot(ax, ay)
                                   for (ax, ay), bj in zip(a, b)]) or (ux, uy)
        return np.array(x), True, True
    active = (x[0] - ux) ** 2 + (x[1] - uy) ** 2 > 1e-12 * (ux * ux + uy * uy) + 1e-300
    return np.array(x), active, False


def escape_nominal(u: np.ndarray, rel: np.ndarray, safety_distance: float, safety_gain: float,
                   escape: str) -> np.ndarray:
    """
    Return the nominal commands ``u`` ``(..., 2)`` [m/s] with the deadlock escape's term.

    ``rel`` ``(..., 3, 2)`` [m] are the neighbours' relative positions in ``u``'s frame.
    ``'none'`` returns ``u``.  ``'slide'``: an agent that its nominal pushes into a
    neighbour faster than that neighbour's constraint allows (the most, of its three) drops
    the rest of its nominal and goes around that neighbour, to its right, at its nominal
    speed (at most ``gamma D / 4``, the barrier's own speed scale), approaching at exactly
    the allowed rate.  ``'tangent'`` keeps the nominal and adds, for each such neighbour,
    the excess speed (at most ``gamma D / 4``) turned to the right.  Both turn every agent
    the same way (frame invariant: the frames are rotations of each other) and change no
    command the barrier does not hold.
    """
    if escape == 'none' or safety_distance <= 0:
        return u
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        return _escape_one(u, rel, safety_distance, safety_gain, escape)
    rel = np.asarray(rel, dtype=float)
    uf = u.reshape(-1, 2)
    a = rel.reshape(-1, 3, 2)
    x, y = _escape_xy(uf[:, 0], uf[:, 1], a[..., 0].T, a[..., 1].T, safety_distance,
                      safety_gain, escape)
    return np.stack([x, y], axis=-1).reshape(u.shape)


def _escape_xy(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
               safety_distance: float, safety_gain: float, escape: str
               ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`escape_nominal` on components: ``ux, uy`` ``(N,)``, ``rx, ry`` ``(3, N)``."""
    r2 = rx * rx
    r2 += ry * ry
    rn = np.sqrt(np.maximum(r2, 1e-300))
    nx, ny = rx / rn, ry / rn                                   # (3, N) unit normals
    bound = r2 - safety_distance ** 2
    bound *= 0.25 * safety_gain
    bound /= rn
    excess = nx * ux
    excess += ny * uy
    excess -= bound
    np.maximum(excess, 0.0, out=excess)
    cap = 0.25 * safety_gain * safety_distance
    if escape == 'tangent':
        # at most the barrier's own speed scale gamma D / 4: far from the target the nominal
        # is large, and a sideways term that large makes explicit Euler overshoot (measured);
        # the term is the excess turned to the right (the normal turned by -90 deg)
        np.minimum(excess, cap, out=excess)
        return ux + np.sum(excess * ny, axis=0), uy - np.sum(excess * nx, axis=0)
    # 'slide': held by a neighbour, go around it (right) at the nominal speed, capped
    j = np.argmax(excess, axis=0)
    col = np.arange(ux.shape[0])
    held = excess[j, col] > 0
    njx, njy, bj = nx[j, col], ny[j, col], bound[j, col]
    speed = np.minimum(np.hypot(ux, uy), cap)
    return (np.where(held, bj * njx + speed * njy, ux),
            np.where(held, bj * njy - speed * njx, uy))


def _escape_one(u: np.ndarray, rel: np.ndarray, safety_distance: float, safety_gain: float,
                escape: str) -> np.ndarray:
    """:func:`escape_nominal` for one command ``(2,)``, in plain Python floats (no numpy)."""
    ux, uy = float(u[0]), float(u[1])
    cap = 0.25 * safety_gain * safety_distance
    terms = []
    for r in rel:
        rx, ry = float(r[0]), float(r[1])
        rn = math.sqrt(max(rx * rx + ry * ry, 1e-300))
        nx, ny = rx / rn, ry / rn
        bound = 0.25 * safety_gain * (rx * rx + ry * ry - safety_distance ** 2) / rn
        excess = nx * ux + ny * uy - bound
        if excess > 0:
            terms.append((excess, nx, ny, bound))
    if not terms:
        return u
    if escape == 'tangent':
        for excess, nx, ny, _ in terms:
            slide = min(excess, cap)
            ux, uy = ux + slide * ny, uy - slide * nx
        return np.array([ux, uy])
    _, nx, ny, bound = max(terms, key=lambda t: t[0])
    speed = min(math.hypot(float(u[0]), float(u[1])), cap)
    return np.array([bound * nx + speed * ny, bound * ny - speed * nx])


def safe_rows(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
              safety_distance: float, safety_gain: float, escape: str = 'none'
              ) -> tuple[np.ndarray, np.ndarray]:
    """
    :func:`safe_commands` on components, for batches: the safe commands ``(x, y)`` ``(N,)``.

    ``ux, uy`` ``(N,)`` [m/s] are the nominal commands, ``rx, ry`` ``(3, N)`` [m] the three
    neighbours' relative positions, all in one frame (``safety_distance`` > 0).
    """
    if escape != 'none':
        ux, uy = _escape_xy(ux, uy, rx, ry, safety_distance, safety_gain, escape)
    return _filter_xy(ux, uy, rx, ry, safety_distance, safety_gain)[:2]


def safe_commands(u: np.ndarray, rel: np.ndarray, safety_distance: float, safety_gain: float,
                  escape: str = 'none') -> SafetyResult:
    """
    Apply the whole safety layer to nominal commands ``u`` ``(..., 2)``: escape, then filter.

    ``active`` says the result differs from ``u`` (the escape's term or the filter changed
    it).  One command (``u`` of shape ``(2,)``) goes through the plain-Python solver.
    """
    u = np.asarray(u, dtype=float)
    if safety_distance <= 0:
        off = np.zeros(u.shape[:-1], dtype=bool)
        return SafetyResult(u, off, off)
    v = escape_nominal(u, rel, safety_distance, safety_gain, escape)
    if u.ndim == 1:
        cmd, active, infeasible = filter_command(v, rel, safety_distance, safety_gain)
        changed = bool(active) or escape != 'none' and bool(np.any(v != u))
        return SafetyResult(cmd, np.bool_(changed), np.bool_(infeasible))
    res = filter_commands(v, rel, safety_distance, safety_gain)
    if escape == 'none':
        return res
    moved = np.sum((res.command - u) ** 2, axis=-1) > 1e-24 * np.sum(u * u, axis=-1) + 1e-300
    return SafetyResult(res.command, moved, res.infeasible)
