"""
One agent's step in plain floats: the only implementation of its decision (no numpy, no numba).

Everything here takes and returns floats, bools and tuples of three floats, so the same
function objects serve two callers:

* the agent nodes (and the one-process emulation) call them as Python
  (:func:`.laws.agent_control`, :func:`.command.agent_command`, the one-command paths of
  :mod:`.safety`): a few microseconds a call, no numpy temporaries;
* :mod:`.jit` compiles them with numba (``numba.njit`` of these very functions, and of
  :func:`integrate_samples`, the basin kernel's loop over samples that calls them), so the
  compiled kernel has no formula of its own.

The array tier (:mod:`.laws`' centralised form, :mod:`.barrier`, :mod:`.kinematics`,
:mod:`.batch`, :mod:`.model`) is the independent cross-check, vectorised over agents and
samples; ``tests/test_scalar.py`` compares the two tiers on random inputs.

Frames and units: ``rx, ry`` ``(3,)`` are the agent's three neighbours relative to itself,
``p_j - p_i`` [m], in ascending index order, in one frame (the agent's own in a node; the
world in the kernel); every velocity is in that same frame.  A unit-gain law ``u`` is in
[m^3] per unit gain; a command in [m/s].

Why one module over 450 lines: compiled code is cached on disk per source file, and numba
invalidates a cache only when its own file changes: a compiled caller keeps the callee it was
compiled with.  So every compiled function and every constant they read live in this one
file (the kernel loop included), and whatever else the kernel needs (the edge order, the
targets) comes in as an argument: a stale compiled constant or callee cannot happen.
"""

from __future__ import annotations

import math

__all__ = ['ALIGN_KEEP', 'ESCAPE_CODE', 'FEASIBILITY_RTOL', 'INLINED', 'PAIRS', 'PASS_LEAN',
           'agent_step', 'aligned', 'command', 'constraints', 'escape', 'integrate_samples',
           'jacobi', 'law', 'least_slack', 'limit', 'robot_factor', 'safe', 'safe_filter']

#: Relative tolerance of the feasibility test (the constraints are assembled from products of
#: lengths and speeds, exact to a few ulps).
FEASIBILITY_RTOL = 1e-9
#: The pairs of a command's three constraints (the vertices of their polygon).
PAIRS = ((0, 1), (0, 2), (1, 2))
_PAIR_I = (0, 0, 1)
_PAIR_J = (1, 2, 2)
#: ``pass``: the nominal leans to the left when its sideways part, to the left, exceeds this
#: fraction of its speed (the sine of its angle to the neighbour); otherwise the agent goes
#: right, like ``orbit``.
PASS_LEAN = 0.0
#: What :mod:`.jit` compiles into its callers (numba's own inlining; stated here, not in
#: jit.py, so that changing it drops the compiled cache as any change of this file does): the
#: glue that passes a dozen arguments and returns tuples.  Measured on the filter basin
#: (``bench_safety.py``): 3.1e6 -> 4.9e6 sample-steps/s with ``orbit``, the first compile
#: 4.4 s either way; inlining every function gave the same speed and a 16.6 s compile.
INLINED = ('law', 'safe', 'command', 'agent_step')
#: The aligned law takes the other image of the shape only once it fits this much better
#: (|S| of the fit, :func:`aligned`): a tie (the four points on a line) does not chatter.
ALIGN_KEEP = 1.05
#: ``deadlock_escape`` as the integer the compiled code takes (``slide`` and ``orbit`` differ
#: only in their cap, :func:`.safety.escape_cap`).
ESCAPE_CODE = {'none': 0, 'tangent': 1, 'slide': 2, 'orbit': 2, 'pass': 3}


# --- the law ---------------------------------------------------------------------------------

def law(rx, ry, d2, touch, z):
    """
    Return one agent's unit-gain law ``(ux, uy, s)`` from its three measurements.

    ``d2`` ``(3,)`` [m^2]: the target squared lengths of its three edges (D^2 on the edges of
    the virtual agent, d^2 otherwise); ``touch`` ``(3,)``: 1.0 on the edges that carry z
    (those of the virtual agent; all 0.0 for the gradient law); ``z`` [m].  ``(ux, uy) =
    sum_j r_j e_j`` with ``e_j = |r_j|^2 - d2_j (+ z^2 where touched)``; ``s`` sums the
    touched ``e_j``, so the virtual agent's ``u_z = -z s``.
    """
    zz = z * z
    ux = 0.0
    uy = 0.0
    s = 0.0
    for j in range(3):
        e = rx[j] * rx[j] + ry[j] * ry[j] - d2[j]
        if touch[j] != 0.0:
            e += zz
            s += e
        ux += rx[j] * e
        uy += ry[j] * e
    return ux, uy, s


def aligned(rx, ry, index, ax, ay, mirror, keep):
    """
    Return one agent's aligned law ``(ux, uy, mirror)``: towards its place in the best fit.

    The coordinate-free law of Aranda et al. (Automatica 2015) for the complete graph:
    the agent (0-based ``index``, at the origin of its frame) fits the desired shape to the
    four points it sees by the rotation about the centroids that aligns them best (least
    squares), and moves to its own point of that fit: ``u = q_bar + R a_index`` [m per unit
    gain, 1/s], the negative half-gradient of the fit's residual.  ``ax, ay`` ``(4,)`` [m]:
    the desired shape about its centroid (any frame); the image used is ``ax, mirror * ay``.
    ``mirror``: the image of the last step (+1, -1; 0: none yet, the better one); the other
    image is taken only once it fits better by the factor ``keep`` (> 1: the hysteresis that
    keeps a tie from chattering: :data:`ALIGN_KEEP`).
    """
    mx = 0.25 * (rx[0] + rx[1] + rx[2])
    my = 0.25 * (ry[0] + ry[1] + ry[2])
    cp = sp = cm = sm = 0.0
    for k in range(4):
        bx = -mx                                 # the agent itself, at the origin
        by = -my
        if k != index:
            j = k - 1 if k > index else k        # its neighbours in ascending order
            bx += rx[j]
            by += ry[j]
        cp += ax[k] * bx + ay[k] * by           # the image as it is
        sp += ax[k] * by - ay[k] * bx
        cm += ax[k] * bx - ay[k] * by           # its mirror image (ay -> -ay)
        sm += ax[k] * by + ay[k] * bx
    fit_p = math.sqrt(cp * cp + sp * sp)
    fit_m = math.sqrt(cm * cm + sm * sm)
    if mirror > 0:
        use = -1 if fit_m > keep * fit_p else 1
    elif mirror < 0:
        use = 1 if fit_p > keep * fit_m else -1
    else:
        use = -1 if fit_m > fit_p else 1
    c, sn, fit = (cp, sp, fit_p) if use > 0 else (cm, sm, fit_m)
    if fit > 0.0:
        c /= fit
        sn /= fit
    else:
        c, sn = 1.0, 0.0                     # every point at one place: any rotation fits
    gx = ax[index]
    gy = use * ay[index]
    return mx + c * gx - sn * gy, my + sn * gx + c * gy, use


def jacobi(rx, ry, ux, uy, s2, damp):
    """
    Apply the agent's block Jacobi metric: ``s^2 (G + eps s^2 I)^-1 u``, G = 2 sum r r^T.

    ``s2`` = s^2 [m^2] (s the formation's size), ``damp`` = eps s^2 [m^2]
    (:data:`.laws.JACOBI_DAMPING`); the result is in ``u``'s frame and units.
    """
    a = 0.0
    b = 0.0
    c = 0.0
    for j in range(3):
        a += rx[j] * rx[j]
        b += rx[j] * ry[j]
        c += ry[j] * ry[j]
    a = 2.0 * a + damp
    b = 2.0 * b
    c = 2.0 * c + damp
    k = s2 / (a * c - b * b)
    return k * (c * ux - b * uy), k * (a * uy - b * ux)


# --- the robot's limits ----------------------------------------------------------------------

def limit(bound, magnitude):
    """Return min(1, bound / magnitude); 1 where the bound is off (<= 0)."""
    if bound > 0 and magnitude > bound:
        return bound / magnitude
    return 1.0


def robot_factor(unicycle, vx, vy, max_speed, max_turn, hand):
    """
    Return the robot's one limit factor in (0, 1] for the velocity ``(vx, vy)`` [m/s].

    A single integrator limits its speed; a unicycle takes ``(vx, vy)`` in its body frame as
    its hand point's velocity, ``(v, omega) = (vx, vy / hand)``, each limited.
    """
    if unicycle:
        return min(limit(max_speed, abs(vx)), limit(max_turn, abs(vy / hand)))
    if max_speed <= 0:
        return 1.0                           # no limit: no square root
    return limit(max_speed, math.sqrt(vx * vx + vy * vy))


# --- the safety layer ------------------------------------------------------------------------

def _bounds(rx, ry, dist, gamma):
    """Return the constraints' bounds ``(gamma / 4)(|r_j|^2 - D^2)`` [m^2/s] and |r_j|^2."""
    q = 0.25 * gamma
    d2 = dist * dist
    r0 = rx[0] * rx[0] + ry[0] * ry[0]
    r1 = rx[1] * rx[1] + ry[1] * ry[1]
    r2 = rx[2] * rx[2] + ry[2] * ry[2]
    return ((r0 - d2) * q, (r1 - d2) * q, (r2 - d2) * q), (r0, r1, r2)


def _norms(r2):
    """Return ``|r_j|`` [m] from ``|r_j|^2``."""
    return math.sqrt(r2[0]), math.sqrt(r2[1]), math.sqrt(r2[2])


def constraints(rx, ry, dist, gamma):
    """Return the constraints' bounds [m^2/s] and their normals' lengths ``|r_j|`` [m]."""
    bb, r2 = _bounds(rx, ry, dist, gamma)
    return bb, _norms(r2)


def _feasible(ax, ay, bb, nrm, cx, cy, speed, skip):
    """Tell whether ``(cx, cy)`` keeps every constraint but ``skip`` (rounding allowed)."""
    size = math.sqrt(cx * cx + cy * cy) + speed
    for j in range(3):
        if j == skip:
            continue
        lhs = ax[j] * cx + ay[j] * cy - FEASIBILITY_RTOL * nrm[j] * size
        if lhs > bb[j] + FEASIBILITY_RTOL * abs(bb[j]) + 1e-300:
            return False
    return True


def _project(ux, uy, ax, ay, bb, nrm):
    """Project ``u`` onto ``{x: a_j . x <= b_j}``: ``(x, y, True)``, or ``(ux, uy, False)``."""
    speed = math.sqrt(ux * ux + uy * uy)
    if _feasible(ax, ay, bb, nrm, ux, uy, speed, -1):
        return ux, uy, True
    best_d = math.inf
    bx = ux
    by = uy
    for j in range(3):                       # the projections onto each line
        n2 = ax[j] * ax[j] + ay[j] * ay[j]
        if n2 > 0:
            t = (ax[j] * ux + ay[j] * uy - bb[j]) / n2
            cx = ux - t * ax[j]
            cy = uy - t * ay[j]
            d = (cx - ux) ** 2 + (cy - uy) ** 2
            if d < best_d and _feasible(ax, ay, bb, nrm, cx, cy, speed, -1):
                best_d, bx, by = d, cx, cy
    for q in range(3):                       # the vertices: each pair of lines
        i, j = _PAIR_I[q], _PAIR_J[q]
        det = ax[i] * ay[j] - ay[i] * ax[j]
        if abs(det) > 1e-12 * nrm[i] * nrm[j]:
            cx = (bb[i] * ay[j] - ay[i] * bb[j]) / det
            cy = (ax[i] * bb[j] - bb[i] * ax[j]) / det
            d = (cx - ux) ** 2 + (cy - uy) ** 2
            if d < best_d and _feasible(ax, ay, bb, nrm, cx, cy, speed, -1):
                best_d, bx, by = d, cx, cy
    return bx, by, best_d < math.inf


def least_slack(ax, ay, bb, nrm):
    """
    Return the smallest common slack s* [m/s] making ``a_j . x <= b_j + s |a_j|`` feasible.

    ``-inf`` where the set is feasible already (``nrm`` = ``|a_j|``).  By LP duality
    ``s* = max -sum_j w_j b_j / |a_j|`` over ``w >= 0``, ``sum w = 1``, ``sum_j w_j a_j / |a_j|
    = 0``: the barycentric weights of the three unit normals (when they positively span the
    plane, by Cramer's rule) or ``(1/2, 1/2)`` on two opposite ones.
    """
    live = nrm[0] > 0 and nrm[1] > 0 and nrm[2] > 0
    i0 = 1.0 / nrm[0] if nrm[0] > 0 else 1.0
    i1 = 1.0 / nrm[1] if nrm[1] > 0 else 1.0
    i2 = 1.0 / nrm[2] if nrm[2] > 0 else 1.0
    nx = (ax[0] * i0, ax[1] * i1, ax[2] * i2)
    ny = (ay[0] * i0, ay[1] * i1, ay[2] * i2)
    bh = (bb[0] * i0, bb[1] * i1, bb[2] * i2)
    best = -math.inf
    det = nx[0] * (ny[1] - ny[2]) - nx[1] * (ny[0] - ny[2]) + nx[2] * (ny[0] - ny[1])
    if live and abs(det) > 1e-12:            # [n1 n2 n3; 1 1 1] w = (0, 0, 1)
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


def _screened(ux, uy, rx, ry, bb):
    """Tell whether a constraint may hold ``u`` (no square root: most commands are free)."""
    for j in range(3):
        dot = rx[j] * ux + ry[j] * uy
        if dot - bb[j] > -1e-9 * (abs(dot) + abs(bb[j])):
            return True
    return False


def escape(ux, uy, rx, ry, bb, nrm, code, cap):
    """
    Return the nominal ``u`` [m/s] with the deadlock escape's term (``code``: ESCAPE_CODE).

    ``tangent`` (1) adds, for each neighbour whose constraint ``u`` exceeds, the excess (at
    most ``cap``) turned to the right; ``slide`` / ``orbit`` (2) and ``pass`` (3) drop the
    nominal where the most exceeded neighbour holds it and go around that neighbour at the
    nominal speed (at most ``cap``), approaching at exactly the allowed rate: to its right,
    or (``pass``) on the side the nominal leans to by more than :data:`PASS_LEAN`.  A command
    no constraint holds comes back unchanged.
    """
    if code == 0:
        return ux, uy
    ex = 0.0
    ey = 0.0
    top = 0.0
    tnx = 0.0
    tny = 0.0
    tb = 0.0
    for j in range(3):
        inv = 1.0 / max(nrm[j], 1e-150)          # 1 / sqrt(max(r2, 1e-300))
        nx = rx[j] * inv
        ny = ry[j] * inv
        bound = bb[j] * inv
        excess = max(nx * ux + ny * uy - bound, 0.0)
        if code == 1:
            slide = min(excess, cap)
            ex += slide * ny
            ey -= slide * nx
        elif excess > top:
            top, tnx, tny, tb = excess, nx, ny, bound
    if code == 1:
        return ux + ex, uy + ey
    if top <= 0:
        return ux, uy
    norm = math.sqrt(ux * ux + uy * uy)
    speed = min(norm, cap)
    if code == 3 and ux * tny - uy * tnx < -PASS_LEAN * norm:
        speed = -speed                           # the nominal leans left: the other side
    return tb * tnx + speed * tny, tb * tny - speed * tnx


def safe_filter(ux, uy, rx, ry, bb, nrm):
    """
    Project ``u`` [m/s] onto the agent's three half-planes ``r_j . x <= bb_j``: ``(x, y, inf)``.

    The closest feasible point (u itself, a projection onto one line, or a vertex); where
    the set is empty (``inf`` True), the least violating command: the projection onto the
    constraints relaxed by :func:`least_slack`.
    """
    speed = math.sqrt(ux * ux + uy * uy)
    over = 0
    last = -1
    for j in range(3):
        tol = FEASIBILITY_RTOL * (nrm[j] * speed + abs(bb[j]))
        if rx[j] * ux + ry[j] * uy - bb[j] > tol:
            over += 1
            last = j
    if over == 0:
        return ux, uy, False
    if over == 1:                                # one constraint: its line, if that is all
        n2 = rx[last] * rx[last] + ry[last] * ry[last]
        if n2 > 0:
            t = (rx[last] * ux + ry[last] * uy - bb[last]) / n2
            cx = ux - t * rx[last]
            cy = uy - t * ry[last]
            if _feasible(rx, ry, bb, nrm, cx, cy, speed, last):
                return cx, cy, False
    cx, cy, ok = _project(ux, uy, rx, ry, bb, nrm)
    if ok:
        return cx, cy, False
    sl = least_slack(rx, ry, bb, nrm)
    if not math.isfinite(sl):
        sl = 0.0
    sl = sl + 1e-9 * abs(sl) + 1e-300
    relaxed = (bb[0] + sl * nrm[0], bb[1] + sl * nrm[1], bb[2] + sl * nrm[2])
    cx, cy, _ = _project(ux, uy, rx, ry, relaxed, nrm)
    return cx, cy, True


def safe(ux, uy, rx, ry, dist, gamma, code, cap):
    """
    Apply the whole safety layer to one command ``u`` [m/s]: the escape, then the filter.

    ``dist`` D [m] (> 0), ``gamma`` [1/s], ``code`` / ``cap`` [m/s] the escape
    (:data:`ESCAPE_CODE`, :func:`.safety.escape_cap`).  Returns ``(x, y, infeasible)``;
    a command no constraint can hold comes back unchanged without a square root.
    """
    bb, r2 = _bounds(rx, ry, dist, gamma)
    if not _screened(ux, uy, rx, ry, bb):
        return ux, uy, False
    nrm = _norms(r2)
    ux, uy = escape(ux, uy, rx, ry, bb, nrm, code, cap)
    return safe_filter(ux, uy, rx, ry, bb, nrm)


# --- one agent's command, and its whole step -------------------------------------------------

def command(ux, uy, rx, ry, k, jac, s2, damp, first, dist, gamma, code, cap, unicycle,
            max_speed, max_turn, hand):
    """
    Return one agent's command from its unit-gain law ``(ux, uy)`` and its measurements.

    The metric (``jac``: :func:`jacobi`, ``s2``, ``damp``), the gain ``k`` [1/(m^2 s)], then
    (``first``: limit first) the robot's factor, the safety layer (``dist`` > 0: :func:`safe`)
    and the robot's factor again.  Returns ``(vx, vy, s, pre, active, infeasible)``: the
    velocity [m/s] after the safety layer and before the last factor ``s``; ``pre`` the
    first factor (1 unless ``first``); ``active``: the safety layer changed the command.
    The robot moves at ``s (vx, vy)`` (a unicycle: ``v = s vx``,
    ``omega = s vy / hand`` in its body frame) and the virtual agent slows z by ``s pre``.
    """
    if jac:
        ux, uy = jacobi(rx, ry, ux, uy, s2, damp)
    vx = k * ux
    vy = k * uy
    pre = 1.0
    if first:
        pre = robot_factor(unicycle, vx, vy, max_speed, max_turn, hand)
        vx *= pre
        vy *= pre
    infeasible = False
    active = False
    if dist > 0:
        wx, wy, infeasible = safe(vx, vy, rx, ry, dist, gamma, code, cap)
        active = wx != vx or wy != vy
        vx, vy = wx, wy
    s = robot_factor(unicycle, vx, vy, max_speed, max_turn, hand)
    return vx, vy, s, pre, active, infeasible


def agent_step(rx, ry, z, d2, touch, k, jac, s2, damp, first, dist, gamma, code, cap,
               unicycle, max_speed, max_turn, hand):
    """
    Take one agent's whole decision: :func:`law`, then :func:`command` (their arguments).

    Returns ``(vx, vy, s, pre, active, infeasible, lz)`` with ``lz`` the unit-gain ``u_z = -z s_z``
    of the law (meaningful for the virtual agent only, which moves z at ``s pre lz``).
    """
    ux, uy, sz = law(rx, ry, d2, touch, z)
    vx, vy, s, pre, active, infeasible = command(ux, uy, rx, ry, k, jac, s2, damp, first,
                                                 dist, gamma, code, cap, unicycle, max_speed,
                                                 max_turn, hand)
    return vx, vy, s, pre, active, infeasible, -z * sz


# --- the basin kernel's loop (compiled by :mod:`.jit`; here for the cache, see above) -------

def integrate_samples(x, y, z, th, t, sep, nb, d2, touch, virtual, h, steps, max_move, gains,
                      gain, virtual_gain, dist, gamma, code, cap, max_speed, unicycle,
                      max_turn, hand, track, first, jac, s2, damp, vel, align, ax, ay, mirror):
    """
    Integrate every sample in place: ``x, y, th`` ``(B, 4)``, ``z, t, sep`` ``(B,)``.

    ``align``: the aligned law (:func:`aligned`) on the shape ``ax, ay`` ``(4,)`` [m] about
    its centroid, each agent's image in ``mirror`` ``(B, 4)`` (in place), instead of
    :func:`law`.

    :func:`.batch.integrate_batch`'s step, sample by sample: each agent's
    :func:`agent_step` on its neighbours (``nb`` ``(4, 3)``, ascending) with its edges'
    ``d2`` / ``touch`` ``(4, 3)``, in its body frame (``th``: a unicycle's heading; the
    single integrator's is any frame, the world's), then the step cap ``max_move`` [m]
    (< 0: none) on the unit-gain step ``h``; ``vel`` ``(4, 3)`` is scratch.  A unicycle moves
    as the continuous flow of its hand point, as in :mod:`.batch` (kept on purpose: the
    basin is the continuous law's; the model's :func:`.model.step` moves the robot itself).
    """
    b = x.shape[0]
    # nothing but the law (the paper's case): command() would only multiply by the gain and
    # divide it out again, so the law's velocity is taken as it is
    plain = not (jac or first or dist > 0 or max_speed > 0 or unicycle)
    sx = (ax[0], ax[1], ax[2], ax[3])
    sy = (ay[0], ay[1], ay[2], ay[3])
    for n in range(b):
        min_d2 = sep[n] * sep[n] if track else math.inf
        zn = z[n]
        tn = 0.0
        for _ in range(steps):
            uz = 0.0
            for i in range(4):
                a0, a1, a2 = nb[i, 0], nb[i, 1], nb[i, 2]
                xi, yi = x[n, i], y[n, i]
                rx = (x[n, a0] - xi, x[n, a1] - xi, x[n, a2] - xi)
                ry = (y[n, a0] - yi, y[n, a1] - yi, y[n, a2] - yi)
                if track:
                    for j in range(3):
                        min_d2 = min(min_d2, rx[j] * rx[j] + ry[j] * ry[j])
                if plain and align:
                    vel[i, 0], vel[i, 1], mirror[n, i] = aligned(rx, ry, i, sx, sy,
                                                                 mirror[n, i], ALIGN_KEEP)
                    continue
                if plain:
                    vel[i, 0], vel[i, 1], sz = law(rx, ry, (d2[i, 0], d2[i, 1], d2[i, 2]),
                                                   (touch[i, 0], touch[i, 1], touch[i, 2]), zn)
                    if i == virtual:
                        uz = -zn * sz
                    continue
                c = 1.0
                sn = 0.0
                if unicycle:                     # the agent's body frame
                    c, sn = math.cos(th[n, i]), math.sin(th[n, i])
                    rx, ry = ((c * rx[0] + sn * ry[0], c * rx[1] + sn * ry[1],
                               c * rx[2] + sn * ry[2]),
                              (c * ry[0] - sn * rx[0], c * ry[1] - sn * rx[1],
                               c * ry[2] - sn * rx[2]))
                ki = gain * gains[i]
                if align:
                    ux, uy, mirror[n, i] = aligned(rx, ry, i, sx, sy, mirror[n, i], ALIGN_KEEP)
                    vx, vy, s, pre, _, _ = command(ux, uy, rx, ry, ki, jac, s2, damp, first,
                                                   dist, gamma, code, cap, unicycle, max_speed,
                                                   max_turn, hand)
                    lz = 0.0
                else:
                    vx, vy, s, pre, _, _, lz = agent_step(
                        rx, ry, zn, (d2[i, 0], d2[i, 1], d2[i, 2]),
                        (touch[i, 0], touch[i, 1], touch[i, 2]), ki, jac, s2, damp, first,
                        dist, gamma, code, cap, unicycle, max_speed, max_turn, hand)
                back = s / ki                    # back to unit gain, in the world
                vx *= back
                vy *= back
                if unicycle:
                    vel[i, 2] = vy / hand
                    vx, vy = c * vx - sn * vy, sn * vx + c * vy
                vel[i, 0] = vx
                vel[i, 1] = vy
                if i == virtual:
                    uz = lz * s * pre
            hb = h
            if max_move >= 0:
                top = 0.0
                for i in range(4):
                    top = max(top, abs(vel[i, 0]) + abs(vel[i, 1]))
                hb = max_move / max(top, max_move / h)
            for i in range(4):
                hi = hb * gains[i]
                x[n, i] += vel[i, 0] * hi
                y[n, i] += vel[i, 1] * hi
                if unicycle:
                    th[n, i] += vel[i, 2] * hi
            if virtual >= 0:
                zn += uz * hb * virtual_gain
            tn += hb
        if track:
            for i in range(4):
                for j in range(i + 1, 4):
                    dx = x[n, i] - x[n, j]
                    dy = y[n, i] - y[n, j]
                    min_d2 = min(min_d2, dx * dx + dy * dy)
            sep[n] = math.sqrt(min_d2)
        z[n] = zn
        t[n] = tn
