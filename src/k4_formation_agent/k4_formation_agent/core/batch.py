"""
The batch integrator: many samples' explicit-Euler steps at once (numpy only).

Samples are held structure-of-arrays (x and y of shape ``(4, B)``, z of shape ``(B,)``) and
updated in place, with the same law as :func:`.laws.centralized_velocity` and the robots'
limits of :mod:`.kinematics`; :mod:`.basin` classifies what it integrates.

Step size.  Per sample the step is shortened so that no agent moves more than ``max_move``
in one step: far from the target the curvature is larger than at the target and a fixed
Euler step would blow up there; shortening the step per sample is a time reparametrisation
of the same gradient-flow path, so the basins found are those of the continuous law.  Time
is tracked per sample (in unit-gain seconds).
"""

from __future__ import annotations

import numpy as np

from .geometry import EDGES
from .kinematics import limit_factor
from .spec import FormationSpec

__all__ = ['BLOCK', 'gradient_norm', 'integrate_batch']


def _velocity(x, y, z, target_d2, virtual, ux, uy, uz, work=None):
    """
    Unit-gain velocities into ``ux, uy`` ``(4, B)`` and ``uz`` ``(B,)`` (in place).

    ``work`` is an optional ``(4, B)`` scratch array (allocated when None).
    """
    b = x.shape[1]
    if work is None:
        work = np.empty((4, b))
    dx, dy, e, tmp = work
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
                    max_move: float | None = None, theta: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Integrate ``steps`` explicit-Euler steps of unit-gain size ``h`` for a batch.

    :param spec: formation and law (its gain scales time only; ``h`` is dt * gain), with the
        robots' limits (``max_speed``; for unicycles also ``max_turn_rate``).
    :param p: ``(B, 4, 2)`` controlled points [m]; z: ``(B,)`` virtual coordinates [m].
    :param h: unit-gain step dt * gain.
    :param steps: number of steps.
    :param max_move: cap on any agent's displacement per step [m] (None: no cap).
    :param theta: ``(B, 4)`` headings [rad] of unicycles (their limits depend on them);
        ignored for single integrators.

    :returns: ``(p, z, t, theta)`` after the steps; ``t`` ``(B,)`` is the unit-gain time
        travelled by each sample (``steps * h`` without the cap).

    Unicycles are integrated as the continuous flow of their hand points, an exact single
    integrator scaled by the limits' factor, with the heading turning at the commanded rate.
    """
    if theta is None:
        theta = np.zeros(p.shape[:2])
    if p.shape[0] > BLOCK:
        parts = [_integrate_block(spec, p[s:s + BLOCK], z[s:s + BLOCK], h, steps, max_move,
                                  theta[s:s + BLOCK])
                 for s in range(0, p.shape[0], BLOCK)]
        return tuple(np.concatenate(a) for a in zip(*parts))  # type: ignore[return-value]
    return _integrate_block(spec, p, z, h, steps, max_move, theta)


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


def _integrate_block(spec, p, z, h, steps, max_move, theta):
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
    work = np.empty((4, b))
    speed = np.empty((4, b))
    gains = np.asarray(spec.agent_gains, dtype=float)
    g = None if np.all(gains == 1.0) else gains[:, None]
    limited = spec.max_speed > 0 or spec.unicycle
    turn = np.zeros_like(x)
    for _ in range(steps):
        _velocity(x, y, z, target, v, ux, uy, uz, work)
        if limited:
            fac = _robot_factor(spec, ux, uy, th, gains, turn)
            if v is not None:
                uz *= fac[v]
        if max_move is not None:
            np.abs(ux, out=speed)
            speed += np.abs(uy, out=work)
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
    return np.stack([x.T, y.T], axis=-1), z, t, th.T.copy()


def gradient_norm(spec: FormationSpec, p: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Return |grad V| ``(B,)`` [m^3] of the law's potential at ``p`` ``(B, 4, 2)``, ``z``."""
    b = p.shape[0]
    x = np.ascontiguousarray(p[:, :, 0].T)
    y = np.ascontiguousarray(p[:, :, 1].T)
    ux, uy, uz = np.empty_like(x), np.empty_like(y), np.empty(b)
    _velocity(x, y, z, spec.target_d2, spec.virtual_index, ux, uy, uz)
    return np.sqrt(np.sum(ux * ux + uy * uy, axis=0) + uz * uz)
