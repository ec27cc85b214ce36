"""
The barrier constraints on component arrays: the safety filter's exact batched solver (numpy).

The batched half of :mod:`.safety` (which holds the rule, the one-command path and the
public functions): the projection of commands onto their agents' three half-planes
``r_j . u <= (gamma / 4)(|r_j|^2 - D^2)``, the least violating command where they have no
common point, and the deadlock escapes, all on one ``(N,)`` or ``(3, N)`` array per
component (no small trailing axes: the basin study runs them on whole batches).  The exact
solution's argument is in :mod:`.safety`'s docstring.
"""

from __future__ import annotations

import numpy as np

from .scalar import FEASIBILITY_RTOL, PAIRS, PASS_LEAN

__all__ = ['escape_xy', 'FEASIBILITY_RTOL', 'filter_xy', 'holders', 'least_violation', 'PAIRS',
           'PASS_LEAN', 'solve', 'solve_single']

# The constants of the rule are the scalar tier's (one statement of each: the compiled kernel
# reads them there): FEASIBILITY_RTOL (the feasibility test's relative tolerance), PAIRS (the
# vertices of a command's three constraints), PASS_LEAN ('pass': the lean that picks a side).


def solve(ux: np.ndarray, uy: np.ndarray, ax: np.ndarray, ay: np.ndarray,
          bb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Project ``(ux, uy)`` ``(N,)`` onto ``{x: a_j . x <= b_j}``, one array per component.

    ``ax``, ``ay``, ``bb``: ``(3, N)`` each (the constraints' normals and bounds).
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
    for i, j in PAIRS:                      # the vertices: each pair of lines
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


def solve_single(ux: np.ndarray, uy: np.ndarray, ax: np.ndarray, ay: np.ndarray,
                 bb: np.ndarray, over: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Project where ``u`` violates one constraint only and its line's projection is feasible.

    ``over`` ``(3, N)`` flags the violated constraints.  Where exactly one is violated and
    the projection onto its line satisfies the other two (with :func:`solve`'s tolerance),
    that projection is the solution (KKT: feasible, ``u - x`` along that normal, with a
    positive multiplier); the flag is False elsewhere (those rows go to :func:`solve`).
    Most filtered commands are of this kind, at a third of the candidates' cost.
    """
    single = np.sum(over, axis=0) == 1
    j = np.argmax(over, axis=0)
    col = np.arange(ux.shape[0])
    bj, ajx, ajy = bb[j, col], ax[j, col], ay[j, col]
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
    for i, j in PAIRS:
        opposite = live[:, i] & live[:, j] & (
            np.einsum('nd,nd->n', unit[:, i], unit[:, j]) < -1.0 + 1e-9)
        best = np.where(opposite, np.maximum(best, -0.5 * (bh[:, i] + bh[:, j])), best)
    return best


def filter_xy(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
              safety_distance: float, safety_gain: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Filter commands on components, as :func:`.safety.filter_commands` does.

    ``ux, uy`` ``(N,)`` [m/s], ``rx, ry`` ``(3, N)`` [m].  Returns ``(x, y, moved,
    infeasible)`` ``(N,)``.  Only the commands that violate a constraint are projected.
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
    ax, ay, bb = rx[:, idx], ry[:, idx], b[:, idx]
    over = au[:, idx] > tol[:, idx]
    xi, yi, ok = solve_single(uxi, uyi, ax, ay, bb, over)
    rest = np.flatnonzero(~ok)                # several constraints: all candidates
    if rest.size:
        xr, yr, okr = solve(uxi[rest], uyi[rest], ax[:, rest], ay[:, rest], bb[:, rest])
        xi[rest], yi[rest], ok[rest] = xr, yr, okr
    if not np.all(ok):
        bad = np.flatnonzero(~ok)
        axb, ayb = ax[:, bad], ay[:, bad]
        s = least_violation(np.stack([axb.T, ayb.T], axis=-1), bb[:, bad].T)
        s = np.where(np.isfinite(s), s, 0.0)
        slack = (s + 1e-9 * np.abs(s) + 1e-300) * np.hypot(axb, ayb)     # (3, n)
        xb, yb, _ = solve(uxi[bad], uyi[bad], axb, ayb, bb[:, bad] + slack)
        xi[bad], yi[bad] = xb, yb
        infeasible[idx[bad]] = True
    x[idx], y[idx] = xi, yi
    moved[idx] = (xi - uxi) ** 2 + (yi - uyi) ** 2 > 1e-12 * (uxi * uxi + uyi * uyi) + 1e-300
    return x, y, moved, infeasible


def holders(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
            safety_distance: float, safety_gain: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(nx, ny, bound, excess)`` ``(3, N)`` each: who holds the commands ``(ux, uy)``.

    ``(nx, ny)``: the unit normals towards the neighbours; ``bound`` [m/s]: the approach
    speed each constraint allows, ``(gamma / 4)(|r|^2 - D^2) / |r|``; ``excess`` [m/s]: how
    much faster than that the command pushes into the neighbour (0 where it does not).
    """
    r2 = rx * rx
    r2 += ry * ry
    rn = np.sqrt(np.maximum(r2, 1e-300))
    nx, ny = rx / rn, ry / rn
    bound = r2 - safety_distance ** 2
    bound *= 0.25 * safety_gain
    bound /= rn
    excess = nx * ux
    excess += ny * uy
    excess -= bound
    np.maximum(excess, 0.0, out=excess)
    return nx, ny, bound, excess


def escape_xy(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
              safety_distance: float, safety_gain: float, escape: str, cap_factor: float = 1.0
              ) -> tuple[np.ndarray, np.ndarray]:
    """
    :func:`.safety.escape_nominal` on components: ``ux, uy`` ``(N,)``, ``rx, ry`` ``(3, N)``.

    ``cap_factor``: the sideways speed cap in units of ``gamma D / 4`` (``orbit``: 4).
    """
    nx, ny, bound, excess = holders(ux, uy, rx, ry, safety_distance, safety_gain)
    cap = cap_factor * 0.25 * safety_gain * safety_distance
    if escape == 'tangent':
        # at most the barrier's own speed scale gamma D / 4: far from the target the nominal
        # is large, and a sideways term that large makes explicit Euler overshoot (measured);
        # the term is the excess turned to the right (the normal turned by -90 deg)
        np.minimum(excess, cap, out=excess)
        return ux + np.sum(excess * ny, axis=0), uy - np.sum(excess * nx, axis=0)
    # 'slide', 'orbit': held by a neighbour, go around it (right) at the nominal speed, capped;
    # 'pass': around it on the side the nominal leans to (right when it does not lean)
    j = np.argmax(excess, axis=0)
    col = np.arange(ux.shape[0])
    held = excess[j, col] > 0
    njx, njy, bj = nx[j, col], ny[j, col], bound[j, col]
    norm = np.hypot(ux, uy)
    speed = np.minimum(norm, cap)
    if escape == 'pass':
        lean = ux * njy - uy * njx                  # u . t, t = (ny, -nx): the right
        speed = np.where(lean < -PASS_LEAN * norm, -speed, speed)
    return (np.where(held, bj * njx + speed * njy, ux),
            np.where(held, bj * njy - speed * njx, uy))
