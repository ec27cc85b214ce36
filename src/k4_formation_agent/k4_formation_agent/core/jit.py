"""
The batch integrator compiled (numba, optional): one sample at a time, in machine code.

:func:`.batch.integrate_batch` vectorises over samples with numpy, which costs a few
hundred numpy calls a step whatever the batch: with the safety filter on, the transient
(almost every command held, measured: 13,000 of 16,000) and the basin study's tail (a few
dozen unsettled samples run every horizon extension) are bound by that overhead.  This
module runs the same step, sample by sample, compiled by numba: the law edge by edge as
:func:`.batch._velocity_by_edge` (with ``preconditioner: jacobi`` each agent's metric as
:func:`.laws.precondition`), the escape as :func:`.barrier.escape_xy`, the filter as
:func:`.barrier.filter_xy` (the single-constraint projection, the seven candidates, the
least violating command where the set is empty), the robots' limits and the step cap as
:func:`.batch._integrate_block`.  It is the same arithmetic in nearly the same order (the
incidence sums, ``k * u / k``, ``sqrt(x^2 + y^2)`` for ``hypot`` and a reciprocal for three
divisions are where rounding may differ), so the two agree to rounding
(``tests/test_jit.py``: 1e-9 of the formation's size on every law, escape and robot).
Measured on the paper's example (``bench_safety.py --throughput``): the basin study with
``orbit`` at 1e6 sample-steps/s against numpy's 1.8e5, the same outcomes.

numba is optional: without it (or with ``K4_JIT=0`` in the environment)
:func:`.batch.integrate_batch` uses numpy, and every result is the same to rounding.  The
module imports numba only when first used, so nodes never pay for it.  Compiled code is
cached next to this file (``cache=True``): the first use in a fresh install compiles
for a few seconds.
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np

from .barrier import FEASIBILITY_RTOL as _RTOL, PAIRS, PASS_LEAN
from .geometry import EDGES
from .laws import JACOBI_DAMPING
from .safety import escape_cap

__all__ = ['ENV', 'enabled', 'integrate']

#: Environment variable: ``0`` turns the compiled kernel off (numpy is used).
ENV = 'K4_JIT'
_ESCAPE_CODE = {'none': 0, 'tangent': 1, 'slide': 2, 'orbit': 2, 'pass': 3}

#: The constants the kernel reads from other modules, written here as well.  numba freezes a
#: kernel's globals into its on-disk cache and invalidates that cache only when this file
#: changes (measured: a constant changed in barrier.py left the cached kernel on its old
#: value, silently), so a change there must come here too; until it does, the import fails.
_FROZEN = (1e-9, ((0, 1), (0, 2), (1, 2)), ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)),
           0.0)
if (_RTOL, PAIRS, EDGES, PASS_LEAN) != _FROZEN:
    raise ImportError('core.jit: FEASIBILITY_RTOL, PAIRS, EDGES or PASS_LEAN changed; update '
                      '_FROZEN in core/jit.py with them (that also invalidates the compiled '
                      'cache)')


def enabled() -> bool:
    """Tell whether the compiled kernel is used (numba importable and ``K4_JIT`` not 0)."""
    if os.environ.get(ENV, '1').strip() == '0':
        return False
    return _load() is not None


@functools.cache
def _load():
    """Return the compiled kernel, or None without numba (tried once)."""
    try:
        import numba     # here, for start-up: nodes import the core and never need it (1 s)
    except ImportError:
        return None

    def compiled(fn):
        try:
            return numba.njit(cache=True, nogil=True)(fn)
        except RuntimeError:     # no writable cache location: compile on every start
            return numba.njit(nogil=True)(fn)

    # the helpers first: the kernel's globals are resolved when it compiles
    for name in _HELPERS:
        globals()[name] = compiled(globals()[name])
    return compiled(_integrate_py)


def integrate(spec, p: np.ndarray, z: np.ndarray, h: float, steps: int,
              max_move: float | None, theta: np.ndarray, separation: np.ndarray | None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    :func:`.batch.integrate_batch` compiled: the same arguments (``theta`` given) and results.

    ``p`` ``(B, 4, 2)`` [m], ``z`` ``(B,)`` [m], ``theta`` ``(B, 4)`` [rad]; ``separation``
    ``(B,)`` [m] is lowered in place (None: not tracked).  Returns ``(p, z, t, theta)``.
    """
    kernel = _load()
    b = p.shape[0]
    x = np.array(p[:, :, 0], dtype=float, order='C')
    y = np.array(p[:, :, 1], dtype=float, order='C')
    zz = np.array(z, dtype=float).reshape(b)
    th = np.array(theta, dtype=float).reshape(b, 4)
    t = np.zeros(b)
    track = separation is not None
    sep = np.array(separation, dtype=float) if track else np.full(b, np.inf)
    gains = np.asarray(spec.agent_gains, dtype=float)
    safe = bool(spec.safe)
    escape = _ESCAPE_CODE[spec.deadlock_escape] if safe else 0
    cap = (escape_cap(spec.deadlock_escape, spec.safety_distance, spec.safety_gain)
           if escape else 0.0)
    v = spec.virtual_index
    kernel(x, y, zz, th, t, sep, np.asarray(spec.target_d2, dtype=float),
           -1 if v is None else int(v), float(h), int(steps),
           -1.0 if max_move is None else float(max_move), gains, float(spec.gain),
           float(spec.virtual_gain), safe, float(spec.safety_distance) if safe else 0.0,
           float(spec.safety_gain) if safe else 0.0, escape, cap, float(spec.max_speed),
           bool(spec.unicycle), float(spec.max_turn_rate) if spec.unicycle else 0.0,
           float(spec.hand_offset) if spec.unicycle else 1.0, track, bool(spec.limit_first),
           bool(spec.jacobi), float(spec.scale) ** 2, JACOBI_DAMPING * float(spec.scale) ** 2)
    if track:
        separation[...] = sep
    return np.stack([x, y], axis=-1), zz, t, th


# --- the kernel (plain Python, compiled by numba; it also runs uncompiled, slowly) ----------

_EDGE_I = tuple(i for i, _ in EDGES)           # constants to numba
_EDGE_J = tuple(j for _, j in EDGES)
_PAIR_I = tuple(i for i, _ in PAIRS)
_PAIR_J = tuple(j for _, j in PAIRS)
_HELPERS = ('_edge', '_limit', '_factor', '_feasible', '_project', '_least_slack', '_safe')


def _edge(x, y, n, k):
    """Edge ``k`` of sample ``n``: ``(i, j, dx, dy, |p_i - p_j|^2)``, ``d = p_i - p_j``."""
    i, j = _EDGE_I[k], _EDGE_J[k]
    dx = x[n, i] - x[n, j]
    dy = y[n, i] - y[n, j]
    return i, j, dx, dy, dx * dx + dy * dy


def _limit(limit, magnitude):
    if limit > 0 and magnitude > limit:
        return limit / max(magnitude, limit)
    return 1.0


def _factor(unicycle, theta, ux, uy, ki, max_speed, max_turn, hand):
    """Return the one limit factor of velocity (ux, uy) x ki and its across component."""
    if unicycle:
        c, s_ = math.cos(theta), math.sin(theta)
        along = c * ux + s_ * uy
        across = c * uy - s_ * ux
        return min(_limit(max_speed, abs(ki * along)),
                   _limit(max_turn, abs(ki * across / hand))), across
    return _limit(max_speed, ki * math.sqrt(ux * ux + uy * uy)), 0.0


def _feasible(ax, ay, bb, nrm, cx, cy, speed, skip):
    size = math.sqrt(cx * cx + cy * cy) + speed
    for j in range(3):
        if j == skip:
            continue
        lhs = ax[j] * cx + ay[j] * cy - _RTOL * nrm[j] * size
        if lhs > bb[j] + _RTOL * abs(bb[j]) + 1e-300:
            return False
    return True


def _project(ux, uy, ax, ay, bb, nrm):
    """barrier.solve for one command: the closest feasible candidate, or (ux, uy, False)."""
    speed = math.sqrt(ux * ux + uy * uy)
    best_d = math.inf
    bx, by = ux, uy
    if _feasible(ax, ay, bb, nrm, ux, uy, speed, -1):
        return ux, uy, True
    for j in range(3):
        n2 = ax[j] * ax[j] + ay[j] * ay[j]
        if n2 > 0:
            s = (ax[j] * ux + ay[j] * uy - bb[j]) / n2
            cx, cy = ux - s * ax[j], uy - s * ay[j]
            d = (cx - ux) ** 2 + (cy - uy) ** 2
            if d < best_d and _feasible(ax, ay, bb, nrm, cx, cy, speed, -1):
                best_d, bx, by = d, cx, cy
    for q in range(3):
        i, j = _PAIR_I[q], _PAIR_J[q]
        det = ax[i] * ay[j] - ay[i] * ax[j]
        if abs(det) > 1e-12 * nrm[i] * nrm[j]:
            cx = (bb[i] * ay[j] - ay[i] * bb[j]) / det
            cy = (ax[i] * bb[j] - bb[i] * ax[j]) / det
            d = (cx - ux) ** 2 + (cy - uy) ** 2
            if d < best_d and _feasible(ax, ay, bb, nrm, cx, cy, speed, -1):
                best_d, bx, by = d, cx, cy
    return bx, by, best_d < math.inf


def _least_slack(ax, ay, bb, nrm):
    """barrier.least_violation for one command (-inf where feasible, as there); nrm = |a_j|."""
    nx = np.empty(3)
    ny = np.empty(3)
    bh = np.empty(3)
    live = True
    for j in range(3):
        n = nrm[j]
        if n > 0:
            nx[j], ny[j], bh[j] = ax[j] / n, ay[j] / n, bb[j] / n
        else:
            nx[j], ny[j], bh[j] = ax[j], ay[j], bb[j]
            live = False
    best = -math.inf
    # [n1 n2 n3; 1 1 1] w = (0, 0, 1), by Cramer's rule
    det = (nx[0] * (ny[1] - ny[2]) - nx[1] * (ny[0] - ny[2]) + nx[2] * (ny[0] - ny[1]))
    if live and abs(det) > 1e-12:
        w0 = (nx[1] * ny[2] - nx[2] * ny[1]) / det
        w1 = (nx[2] * ny[0] - nx[0] * ny[2]) / det
        w2 = (nx[0] * ny[1] - nx[1] * ny[0]) / det
        if w0 >= -1e-12 and w1 >= -1e-12 and w2 >= -1e-12:
            best = max(best, -(w0 * bh[0] + w1 * bh[1] + w2 * bh[2]))
    for q in range(3):
        i, j = _PAIR_I[q], _PAIR_J[q]
        if nrm[i] > 0 and nrm[j] > 0 and nx[i] * nx[j] + ny[i] * ny[j] < -1.0 + 1e-9:
            best = max(best, -0.5 * (bh[i] + bh[j]))
    return best


def _safe(ux, uy, rx, ry, bb, nrm, dist, gamma, escape, cap):
    """
    safety.safe_rows for one command [m/s]: escape, then filter; returns (x, y, changed).

    ``rx, ry`` ``(3,)``: the neighbours' relative positions [m] (the constraints' normals);
    ``bb``, ``nrm`` ``(3,)`` receive the bounds and the normals' lengths (scratch: an
    allocation per call cost more than the arithmetic).
    """
    # a screen without square roots: a command with r . u below each bound (by more than
    # rounding) is held by no constraint, so neither the escape nor the filter changes it
    possible = False
    for j in range(3):
        r2 = rx[j] * rx[j] + ry[j] * ry[j]
        nrm[j] = r2
        bb[j] = (r2 - dist * dist) * (0.25 * gamma)
        dot = rx[j] * ux + ry[j] * uy
        if dot - bb[j] > -1e-9 * (abs(dot) + abs(bb[j])):
            possible = True
    if not possible:
        return ux, uy, False
    for j in range(3):
        nrm[j] = math.sqrt(nrm[j])
    changed = False
    if escape:
        # barrier.holders, then barrier.escape_xy
        ex, ey = 0.0, 0.0
        top, tnx, tny, tb = 0.0, 0.0, 0.0, 0.0
        for j in range(3):
            inv = 1.0 / max(nrm[j], 1e-150)     # 1 / sqrt(max(r2, 1e-300))
            nx, ny = rx[j] * inv, ry[j] * inv
            bound = bb[j] * inv
            excess = max(nx * ux + ny * uy - bound, 0.0)
            if escape == 1:
                slide = min(excess, cap)
                ex += slide * ny
                ey -= slide * nx
            elif excess > top:
                top, tnx, tny, tb = excess, nx, ny, bound
        if escape == 1:
            if ex != 0.0 or ey != 0.0:
                ux, uy, changed = ux + ex, uy + ey, True
        elif top > 0:
            norm = math.sqrt(ux * ux + uy * uy)
            speed = min(norm, cap)
            if escape == 3 and ux * tny - uy * tnx < -PASS_LEAN * norm:
                speed = -speed                  # barrier.escape_xy's 'pass': the other side
            ux, uy, changed = tb * tnx + speed * tny, tb * tny - speed * tnx, True
    # barrier.filter_xy (the constraints' normals are rx, ry)
    over = 0
    last = -1
    speed = math.sqrt(ux * ux + uy * uy)
    for j in range(3):
        tol = _RTOL * (nrm[j] * speed + abs(bb[j]))
        if rx[j] * ux + ry[j] * uy - bb[j] > tol:
            over += 1
            last = j
    if over == 0:
        return ux, uy, changed
    if over == 1:            # barrier.solve_single
        n2 = rx[last] * rx[last] + ry[last] * ry[last]
        if n2 > 0:
            s = (rx[last] * ux + ry[last] * uy - bb[last]) / n2
            cx, cy = ux - s * rx[last], uy - s * ry[last]
            if _feasible(rx, ry, bb, nrm, cx, cy, speed, last):
                return cx, cy, True
    cx, cy, ok = _project(ux, uy, rx, ry, bb, nrm)
    if ok:
        return cx, cy, True
    sl = _least_slack(rx, ry, bb, nrm)
    if not math.isfinite(sl):
        sl = 0.0
    sl = sl + 1e-9 * abs(sl) + 1e-300
    for j in range(3):
        bb[j] += sl * nrm[j]
    cx, cy, _ = _project(ux, uy, rx, ry, bb, nrm)
    return cx, cy, True


def _integrate_py(x, y, z, th, t, sep, target, virtual, h, steps, max_move, gains, gain,
                  virtual_gain, safe, dist, gamma, escape, cap, max_speed, unicycle,
                  max_turn, hand, track, first, jacobi, s2, damp):
    """Integrate every sample in place (x, y, th ``(B, 4)``; z, t, sep ``(B,)``)."""
    b = x.shape[0]
    k_of = gain * gains                    # unit gain -> [m/s], per agent
    ux = np.empty(4)
    uy = np.empty(4)
    turn = np.zeros(4)
    rx = np.empty(3)
    ry = np.empty(3)
    bb = np.empty(3)
    nrm = np.empty(3)
    unit_gains = True
    for i in range(4):
        if gains[i] != 1.0:
            unit_gains = False
    limited = max_speed > 0 or unicycle
    for n in range(b):
        min_d2 = sep[n] * sep[n] if track else math.inf
        zn = z[n]
        tn = 0.0
        for _ in range(steps):
            # the law, edge by edge (batch._velocity_by_edge)
            for i in range(4):
                ux[i] = 0.0
                uy[i] = 0.0
            uz = 0.0
            zz = zn * zn
            for k in range(6):
                i, j, dx, dy, e = _edge(x, y, n, k)
                if e < min_d2:
                    min_d2 = e
                e -= target[k]
                if virtual == i or virtual == j:
                    e += zz
                    uz -= e
                dx *= e
                dy *= e
                ux[i] -= dx
                ux[j] += dx
                uy[i] -= dy
                uy[j] += dy
            if virtual >= 0:
                uz *= zn
            if jacobi:                 # each agent's block Jacobi metric (laws.precondition)
                for i in range(4):
                    a = 0.0
                    bxy = 0.0
                    c = 0.0
                    for j in range(4):
                        if j != i:
                            dx = x[n, j] - x[n, i]
                            dy = y[n, j] - y[n, i]
                            a += dx * dx
                            bxy += dx * dy
                            c += dy * dy
                    a = 2.0 * a + damp
                    bxy = 2.0 * bxy
                    c = 2.0 * c + damp
                    kk = s2 / (a * c - bxy * bxy)
                    vx = kk * (c * ux[i] - bxy * uy[i])
                    uy[i] = kk * (a * uy[i] - bxy * ux[i])
                    ux[i] = vx
            if first:                  # limit_first: the filter sees the limited velocities
                for i in range(4):
                    fac, _ = _factor(unicycle, th[n, i], ux[i], uy[i], k_of[i], max_speed,
                                     max_turn, hand)
                    ux[i] *= fac
                    uy[i] *= fac
                    if i == virtual:
                        uz *= fac
            if safe:
                for i in range(4):
                    ki = k_of[i]
                    m = 0
                    for j in range(4):
                        if j != i:
                            rx[m] = x[n, j] - x[n, i]
                            ry[m] = y[n, j] - y[n, i]
                            m += 1
                    ox, oy, changed = _safe(ki * ux[i], ki * uy[i], rx, ry, bb, nrm, dist, gamma,
                                            escape, cap)
                    if changed:
                        ux[i] = ox / ki
                        uy[i] = oy / ki
            if limited:
                for i in range(4):
                    fac, across = _factor(unicycle, th[n, i], ux[i], uy[i], k_of[i], max_speed,
                                          max_turn, hand)
                    if unicycle:
                        turn[i] = fac * across * (1.0 / hand)
                    ux[i] *= fac
                    uy[i] *= fac
                    if i == virtual:
                        uz *= fac
            hb = h
            if max_move >= 0:
                top = 0.0
                for i in range(4):
                    top = max(top, abs(ux[i]) + abs(uy[i]))
                hb = max_move / max(top, max_move / h)
            for i in range(4):
                dxi = ux[i] * hb
                dyi = uy[i] * hb
                if not unit_gains:
                    dxi *= gains[i]
                    dyi *= gains[i]
                x[n, i] += dxi
                y[n, i] += dyi
                if unicycle:
                    tr = turn[i] * hb
                    if not unit_gains:
                        tr *= gains[i]
                    th[n, i] += tr
            if virtual >= 0:
                uz *= hb
                if virtual_gain != 1.0:
                    uz *= virtual_gain
                zn += uz
            tn += hb
        if track:
            for k in range(6):
                min_d2 = min(min_d2, _edge(x, y, n, k)[4])
            sep[n] = math.sqrt(min_d2)
        z[n] = zn
        t[n] = tn
