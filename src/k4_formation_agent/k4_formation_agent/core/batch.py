"""
The batch integrator: many samples' explicit-Euler steps at once (numpy only).

Samples are held structure-of-arrays (x and y of shape ``(4, B)``, z of shape ``(B,)``) and
updated in place, with the same law as :func:`.laws.centralized_velocity` (and, with
``preconditioner: jacobi``, :func:`.laws.precondition`) and the robots' limits of
:mod:`.kinematics`; :mod:`.basin` classifies what it integrates.

Step size.  Per sample the step is shortened so that no agent moves more than ``max_move``
in one step: far from the target the curvature is larger than at the target and a fixed
Euler step would blow up there; shortening the step per sample is a time reparametrisation
of the same gradient-flow path, so the basins found are those of the continuous law.  Time
is tracked per sample (in unit-gain seconds).
"""

from __future__ import annotations

import numpy as np

from . import jit
from .geometry import EDGES
from .kinematics import limit_factor
from .laws import precondition
from .safety import safe_rows
from .spec import FormationSpec

__all__ = ['BLOCK', 'gradient_norm', 'integrate_batch']


_NBR = np.array([[j for j in range(4) if j != i] for i in range(4)])     # (4, 3)
_EI = np.array([e[0] for e in EDGES])                                   # (6,)
_EJ = np.array([e[1] for e in EDGES])
#: Each agent's three edges, in the order of its neighbours in ``_NBR``.
_EDGES_OF = np.array([[EDGES.index((min(a, n), max(a, n))) for n in _NBR[a]]
                      for a in range(4)])
#: (4, 6): -1 where the agent is the edge's i, +1 where it is its j.
_INCIDENCE = np.array([[-1.0 if e[0] == a else 1.0 if e[1] == a else 0.0 for e in EDGES]
                       for a in range(4)])


class _Scratch:
    """
    Work arrays of one block, allocated once: ``(6, B)`` edge arrays and ``(4, B)`` agent ones.

    A temporary of a block's size (8192 samples: 256-384 kB) is above the allocator's
    threshold for fresh pages: allocating one per operation cost more in page faults than
    the arithmetic (measured: 1.4 ms against 0.1 ms for one gather and subtraction).
    """

    def __init__(self, b: int) -> None:
        self.dx, self.dy, self.e, self.tmp = np.empty((4, 6, b))
        self.r2 = np.empty((6, b))
        self.vx, self.vy, self.v2, self.a4 = np.empty((4, 4, b))
        self.near, self.near2 = np.empty((2, 6, b), dtype=bool)


def _velocity(x, y, z, target_d2, virtual, ux, uy, uz, work: _Scratch | None = None):
    """
    Unit-gain velocities into ``ux, uy`` ``(4, B)`` and ``uz`` ``(B,)`` (in place).

    All six edges at once (``(6, B)`` arrays: a few numpy calls a step whatever ``B``, so
    the batch's tail of a few samples is cheap too).  ``work`` holds the scratch arrays
    (allocated when None); its ``r2`` receives the squared pair distances [m^2] in edge
    order (the safety screen and the closest approach use them).
    """
    w = _Scratch(x.shape[1]) if work is None else work
    if x.shape[1] > _EDGEWISE:
        _velocity_by_edge(x, y, z, target_d2, virtual, ux, uy, uz, w)
        return
    dx, dy, e, tmp = w.dx, w.dy, w.e, w.tmp
    np.take(x, _EI, axis=0, out=dx)
    np.take(x, _EJ, axis=0, out=tmp)
    dx -= tmp                                            # (6, B) p_i - p_j
    np.take(y, _EI, axis=0, out=dy)
    np.take(y, _EJ, axis=0, out=tmp)
    dy -= tmp
    np.multiply(dx, dx, out=e)
    np.multiply(dy, dy, out=tmp)
    e += tmp
    w.r2[...] = e
    e -= target_d2[:, None]
    if virtual is not None:
        rows = _EDGES_OF[virtual]
        zz = z * z
        for r in rows:
            e[r] += zz
        np.add(e[rows[0]], e[rows[1]], out=uz)
        uz += e[rows[2]]
        uz *= z
        np.negative(uz, out=uz)
    else:
        uz.fill(0.0)
    dx *= e
    dy *= e
    # u_i = -sum_j e_ij (p_i - p_j): the incidence matrix sums each agent's three edges
    np.matmul(_INCIDENCE, dx, out=ux)
    np.matmul(_INCIDENCE, dy, out=uy)


#: Above this many samples :func:`_velocity` goes edge by edge: ``(B,)`` temporaries stay
#: in the cache where ``(6, B)`` ones stream through memory (measured at 8192 samples:
#: 0.8 ms edge by edge, 1.8 ms all edges at once; at 64: 160 us against 110 us).
_EDGEWISE = 2048


def _velocity_by_edge(x, y, z, target_d2, virtual, ux, uy, uz, w: _Scratch) -> None:
    """:func:`_velocity` one edge at a time (large blocks), the same sums in the same order."""
    dx, dy, e, tmp = w.dx[0], w.dy[0], w.e[0], w.tmp[0]
    ux.fill(0.0)
    uy.fill(0.0)
    uz.fill(0.0)
    zz = z * z if virtual is not None else None
    for k, (i, j) in enumerate(EDGES):
        np.subtract(x[i], x[j], out=dx)
        np.subtract(y[i], y[j], out=dy)
        np.multiply(dx, dx, out=e)
        np.multiply(dy, dy, out=tmp)
        e += tmp
        w.r2[k] = e
        e -= target_d2[k]
        if virtual is not None and virtual in (i, j):
            e += zz
            uz -= e
        dx *= e
        dy *= e
        ux[i] -= dx
        ux[j] += dx
        uy[i] -= dy
        uy[j] += dy
    if virtual is not None:
        uz *= z


#: Samples integrated together: small enough for the working set to stay in cache.
BLOCK = 8192


def integrate_batch(spec: FormationSpec, p: np.ndarray, z: np.ndarray, h: float, steps: int,
                    max_move: float | None = None, theta: np.ndarray | None = None,
                    separation: np.ndarray | None = None, mirror: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Integrate ``steps`` explicit-Euler steps of unit-gain size ``h`` for a batch.

    The aligned law runs the scalar tier's kernel (:mod:`.jit`; as Python without numba),
    each agent's image kept in ``mirror`` ``(B, 4)`` (updated in place).

    :param spec: formation and law (its gain scales time only; ``h`` is dt * gain), with the
        robots' limits (``max_speed``; for unicycles also ``max_turn_rate``).
    :param p: ``(B, 4, 2)`` controlled points [m]; z: ``(B,)`` virtual coordinates [m].
    :param h: unit-gain step dt * gain.
    :param steps: number of steps.
    :param max_move: cap on any agent's displacement per step [m] (None: no cap).
    :param theta: ``(B, 4)`` headings [rad] of unicycles (their limits depend on them);
        ignored for single integrators.
    :param separation: ``(B,)`` running minimum [m] of each sample's smallest pair distance,
        updated in place after every step (None: not tracked).

    :returns: ``(p, z, t, theta)`` after the steps; ``t`` ``(B,)`` is the unit-gain time
        travelled by each sample (``steps * h`` without the cap).

    Unicycles are integrated as the continuous flow of their hand points, an exact single
    integrator scaled by the limits' factor, with the heading turning at the commanded rate.
    With the safety filter on, each agent's velocity (after its gain) is filtered before the
    limits, as the agents do (:func:`.safety.safe_rows`), and with a limit too it is limited
    first (:attr:`.spec.FormationSpec.limit_first`); the step's length in seconds
    is ``h / gain``, which the caller keeps at or below ``1 / safety_gain``.

    Where numba is installed the same steps run compiled, sample by sample (:mod:`.jit`,
    equal to rounding; ``K4_JIT=0`` keeps numpy).
    """
    if theta is None:
        theta = np.zeros(p.shape[:2])
    if jit.enabled() or spec.aligned:
        return jit.integrate(spec, p, z, h, steps, max_move, theta, separation, mirror,
                             compiled=jit.enabled())
    if p.shape[0] > BLOCK:
        parts = []
        for s in range(0, p.shape[0], BLOCK):
            block_sep = None if separation is None else separation[s:s + BLOCK].copy()
            parts.append(_integrate_block(spec, p[s:s + BLOCK], z[s:s + BLOCK], h, steps,
                                          max_move, theta[s:s + BLOCK], block_sep))
            if separation is not None:
                separation[s:s + BLOCK] = block_sep
        return tuple(np.concatenate(a) for a in zip(*parts))  # type: ignore[return-value]
    return _integrate_block(spec, p, z, h, steps, max_move, theta, separation)


def _filter_block(spec: FormationSpec, x: np.ndarray, y: np.ndarray, ux: np.ndarray,
                  uy: np.ndarray, k: np.ndarray, w: _Scratch) -> None:
    """
    Replace the unit-gain velocities ``ux, uy`` ``(4, B)`` by the safe ones in place.

    ``w.r2`` ``(6, B)`` holds the squared pair distances [m^2] (from :func:`_velocity`).  A
    cheap screen finds the pairs whose barrier a command could touch: agent i pushes into j
    (``r . v_i > (gamma / 4) (|r|^2 - D^2)``) only if that bound is below ``|r| |v_i|``.
    Only the commands of agents in such pairs are gathered for the escape and the
    projection (:func:`.safety.safe_rows`, whose exact tests decide: a command without
    excess is left unchanged by both), few once the transient is over.
    """
    vx, vy, v2 = w.vx, w.vy, w.v2
    np.multiply(k, ux, out=vx)                           # [m/s]
    np.multiply(k, uy, out=vy)
    np.multiply(vx, vx, out=v2)
    np.multiply(vy, vy, out=w.a4)
    v2 += w.a4
    bound, reach = w.e, w.tmp                            # (the law is done with them)
    np.subtract(w.r2, spec.safety_distance ** 2, out=bound)
    bound *= 0.25 * spec.safety_gain                     # (6, B) [m^2/s]
    np.take(v2, _EI, axis=0, out=reach)
    np.maximum(reach, np.take(v2, _EJ, axis=0, out=w.dx), out=reach)
    reach *= w.r2
    reach *= 1.0 + 1e-9                                  # (a superset, rounding included)
    near = w.near
    np.less(bound, 0.0, out=near)
    bound *= bound
    np.less(bound, reach, out=w.near2)
    near |= w.near2                                      # (6, B): either agent could push
    hit = np.flatnonzero(np.any(near, axis=0))           # the samples concerned
    if not hit.size:
        return
    rows = near[:, hit][_EDGES_OF]                       # (4, 3, n)
    agent, col = np.nonzero(rows[:, 0] | rows[:, 1] | rows[:, 2])
    sample = hit[col]
    nbr = _NBR[agent].T                                  # (3, n)
    rx = x[nbr, sample] - x[agent, sample]
    ry = y[nbr, sample] - y[agent, sample]
    ox, oy = safe_rows(vx[agent, sample], vy[agent, sample], rx, ry, spec.safety_distance,
                       spec.safety_gain, spec.deadlock_escape)
    ux[agent, sample] = ox / k[agent, 0]
    uy[agent, sample] = oy / k[agent, 0]


def _min_separation(x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    """Lower ``out`` ``(B,)`` to each sample's smallest squared pair distance [m^2]."""
    for i, j in EDGES:
        dx = x[i] - x[j]
        dy = y[i] - y[j]
        dx *= dx
        dy *= dy
        dx += dy
        np.minimum(out, dx, out=out)


def _robot_factor(spec: FormationSpec, ux: np.ndarray, uy: np.ndarray, th: np.ndarray,
                  gains: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """
    Scale the unit-gain velocities ``ux, uy`` ``(4, B)`` by the robots' limit factor in place.

    Returns the factor ``(4, B)`` (the virtual agent's also scales the rate of z).

    For unicycles ``turn`` receives the unit-gain turn rate ``s * u_body_y / l`` [rad per
    unit-gain second, before the agent gain]; see :mod:`.kinematics`.
    """
    k = spec.gain * gains[:, None]                       # unit gain -> [m/s]
    if spec.unicycle:
        c, s_ = np.cos(th), np.sin(th)
        along = c * ux + s_ * uy                         # body x: v / k
        across = c * uy - s_ * ux                        # body y: l omega / k
        fac = np.minimum(limit_factor(spec.max_speed, np.abs(k * along)),
                         limit_factor(spec.max_turn_rate, np.abs(k * across / spec.hand_offset)))
        np.multiply(fac * across, 1.0 / spec.hand_offset, out=turn)
    else:
        fac = limit_factor(spec.max_speed, k * np.hypot(ux, uy))
    ux *= fac
    uy *= fac
    return fac


def _precondition_block(x: np.ndarray, y: np.ndarray, ux: np.ndarray, uy: np.ndarray,
                        scale: float) -> None:
    """Apply each agent's block Jacobi metric to ``ux, uy`` ``(4, B)`` in place (laws')."""
    rel = np.stack([x[_NBR] - x[:, None, :], y[_NBR] - y[:, None, :]], axis=-1)  # (4,3,B,2)
    u = precondition(np.moveaxis(rel, 1, 2), np.stack([ux, uy], axis=-1), scale)
    ux[...] = u[..., 0]
    uy[...] = u[..., 1]


def _integrate_block(spec, p, z, h, steps, max_move, theta, sep):
    x = np.ascontiguousarray(p[:, :, 0].T)
    y = np.ascontiguousarray(p[:, :, 1].T)
    th = np.ascontiguousarray(np.asarray(theta, dtype=float).T)
    z = np.array(z, dtype=float)
    b = x.shape[1]
    ux, uy = np.empty_like(x), np.empty_like(y)
    uz = np.empty(b)
    hb = np.full(b, h)
    t = np.zeros(b)
    target = spec.target_d2
    v = spec.virtual_index
    work = _Scratch(b)
    speed = np.empty((4, b))
    gains = np.asarray(spec.agent_gains, dtype=float)
    g = None if np.all(gains == 1.0) else gains[:, None]
    limited = spec.max_speed > 0 or spec.unicycle
    turn = np.zeros_like(x)
    k = spec.gain * gains[:, None]                   # unit gain -> [m/s]
    # each step's start state (the law computes its pair distances) and the last state
    min_d2 = None if sep is None else np.square(sep)
    for _ in range(steps):
        _velocity(x, y, z, target, v, ux, uy, uz, work)
        if spec.jacobi:
            _precondition_block(x, y, ux, uy, spec.scale)
        if min_d2 is not None:
            np.minimum(min_d2, np.min(work.r2, axis=0), out=min_d2)
        if spec.limit_first:        # the filter sees the limited velocities (the agents')
            pre = _robot_factor(spec, ux, uy, th, gains, turn)
        if spec.safe:
            _filter_block(spec, x, y, ux, uy, k, work)
        if limited:
            fac = _robot_factor(spec, ux, uy, th, gains, turn)
            if v is not None:
                uz *= fac[v]
                if spec.limit_first:
                    uz *= pre[v]
        if max_move is not None:
            np.abs(ux, out=speed)
            speed += np.abs(uy, out=work.a4)
            np.max(speed, axis=0, out=hb)               # (B,) >= max_i |u_i|
            np.maximum(hb, max_move / h, out=hb)
            np.divide(max_move, hb, out=hb)             # h where slow, shorter where fast
        ux *= hb
        uy *= hb
        if g is not None:
            ux *= g
            uy *= g
        x += ux
        y += uy
        if spec.unicycle:
            turn *= hb
            if g is not None:
                turn *= g
            th += turn
        if v is not None:
            uz *= hb
            if spec.virtual_gain != 1.0:
                uz *= spec.virtual_gain
            z += uz
        t += hb
    if sep is not None:
        _min_separation(x, y, min_d2)
        np.sqrt(min_d2, out=sep)
    return np.stack([x.T, y.T], axis=-1), z, t, th.T.copy()


def gradient_norm(spec: FormationSpec, p: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Return |grad V| ``(B,)`` [m^3] of the law's potential at ``p`` ``(B, 4, 2)``, ``z``."""
    b = p.shape[0]
    x = np.ascontiguousarray(p[:, :, 0].T)
    y = np.ascontiguousarray(p[:, :, 1].T)
    ux, uy, uz = np.empty_like(x), np.empty_like(y), np.empty(b)
    _velocity(x, y, z, spec.target_d2, spec.virtual_index, ux, uy, uz)
    return np.sqrt(np.sum(ux * ux + uy * uy, axis=0) + uz * uz)
