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

from typing import NamedTuple

import numpy as np

from . import scalar
from .barrier import escape_xy, filter_xy, least_violation

__all__ = ['ESCAPES', 'ESCAPE_CAP', 'ESCAPE_TEXT', 'SafetyResult', 'barrier_bounds',
           'components', 'escape_cap', 'escape_nominal', 'filter_command', 'filter_commands',
           'least_violation',
           'safe_commands', 'safe_rows']

#: The deadlock escapes (``deadlock_escape``), and their one-line description.
ESCAPES: tuple[str, ...] = ('none', 'tangent', 'slide', 'orbit', 'pass')
ESCAPE_TEXT = ("'orbit' (an agent the barrier holds goes around that neighbour, to its right, "
               "at up to gamma D; the best measured without the metric), 'pass' (the same, "
               'on the side its nominal leans to; with preconditioner: jacobi the best '
               "measured, the robots' example), 'slide' (as 'orbit' at up to gamma D / 4), "
               "'tangent' (a sideways term added), 'none' (the filter alone)")
#: The escapes' sideways speed cap, in units of the barrier's speed scale gamma D / 4 (``none``:
#: no sideways term).
ESCAPE_CAP = {'none': 0.0, 'tangent': 1.0, 'slide': 1.0, 'orbit': 4.0, 'pass': 4.0}


def escape_cap(escape: str, safety_distance: float, safety_gain: float) -> float:
    """Return the escape's sideways speed cap [m/s]: ``ESCAPE_CAP x gamma D / 4``."""
    return ESCAPE_CAP[escape] * 0.25 * safety_gain * safety_distance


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
    x, y, moved, infeasible = filter_xy(uf[:, 0], uf[:, 1], a[..., 0].T, a[..., 1].T,
                                        safety_distance, safety_gain)
    return SafetyResult(np.stack([x, y], axis=-1).reshape(u.shape), moved.reshape(shape),
                        infeasible.reshape(shape))


#: Up to this many commands are filtered one by one in plain Python (faster than numpy here).
_ONE_BY_ONE = 8


def filter_command(u: np.ndarray, rel: np.ndarray, safety_distance: float,
                   safety_gain: float) -> tuple[np.ndarray, bool, bool]:
    """
    Filter one agent's command ``u`` ``(2,)`` [m/s] given ``rel`` ``(3, 2)`` [m], same frame.

    The scalar tier's filter (:func:`.scalar.safe_filter`, what the agents and the compiled
    kernel run): the same solution as :func:`filter_commands`' batched one (a test checks
    both against quadprog), in plain floats: 3.4 us a call (``bench_safety.py``), where
    numpy's per-call overhead makes the batched form cost about 1 ms for one agent.  Returns
    ``(command, active, infeasible)``.
    """
    ux, uy = float(u[0]), float(u[1])
    if safety_distance <= 0:
        return np.array([ux, uy]), False, False
    rx, ry = components(rel)
    bb, nrm = scalar.constraints(rx, ry, safety_distance, safety_gain)
    x, y, infeasible = scalar.safe_filter(ux, uy, rx, ry, bb, nrm)
    return np.array([x, y]), x != ux or y != uy, infeasible


_Triple = tuple[float, float, float]


def components(rel: np.ndarray) -> tuple[_Triple, _Triple]:
    """Return ``rel`` ``(3, 2)`` as the scalar tier's ``(rx, ry)`` tuples of floats."""
    (x0, y0), (x1, y1), (x2, y2) = np.asarray(rel, dtype=float).tolist()
    return (x0, x1, x2), (y0, y1, y2)


def escape_nominal(u: np.ndarray, rel: np.ndarray, safety_distance: float, safety_gain: float,
                   escape: str) -> np.ndarray:
    """
    Return the nominal commands ``u`` ``(..., 2)`` [m/s] with the deadlock escape's term.

    ``rel`` ``(..., 3, 2)`` [m] are the neighbours' relative positions in ``u``'s frame.
    ``'none'`` returns ``u``.  ``'slide'``: an agent that its nominal pushes into a
    neighbour faster than that neighbour's constraint allows (the most, of its three) drops
    the rest of its nominal and goes around that neighbour, to its right, at its nominal
    speed (at most ``gamma D / 4``, the barrier's own speed scale), approaching at exactly
    the allowed rate.  ``'orbit'``: the same, at up to ``gamma D`` (:data:`ESCAPE_CAP`).
    ``'pass'``: ``'orbit'`` on the side the nominal leans to: left when its sideways part
    points left by more than :data:`.barrier.PASS_LEAN` of its speed, else right (a nominal
    that crosses the neighbour's line is followed, not fought: fighting it chattered).
    ``'tangent'`` keeps the nominal and adds, for each such neighbour, the excess speed (at
    most ``gamma D / 4``) turned to the right.  Each is frame invariant (the frames are
    rotations of each other, and a rotation keeps the side a command leans to) and changes
    no command the barrier does not hold.
    """
    if escape == 'none' or safety_distance <= 0:
        return u
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        return _escape_one(u, rel, safety_distance, safety_gain, escape)
    rel = np.asarray(rel, dtype=float)
    uf = u.reshape(-1, 2)
    a = rel.reshape(-1, 3, 2)
    x, y = escape_xy(uf[:, 0], uf[:, 1], a[..., 0].T, a[..., 1].T, safety_distance,
                     safety_gain, escape, ESCAPE_CAP[escape])
    return np.stack([x, y], axis=-1).reshape(u.shape)


def _escape_one(u: np.ndarray, rel: np.ndarray, safety_distance: float, safety_gain: float,
                escape: str) -> np.ndarray:
    """Apply :func:`escape_nominal` to one command ``(2,)``: :func:`.scalar.escape`."""
    rx, ry = components(rel)
    bb, nrm = scalar.constraints(rx, ry, safety_distance, safety_gain)
    x, y = scalar.escape(float(u[0]), float(u[1]), rx, ry, bb, nrm, scalar.ESCAPE_CODE[escape],
                         escape_cap(escape, safety_distance, safety_gain))
    return np.array([x, y])


def safe_rows(ux: np.ndarray, uy: np.ndarray, rx: np.ndarray, ry: np.ndarray,
              safety_distance: float, safety_gain: float, escape: str = 'none'
              ) -> tuple[np.ndarray, np.ndarray]:
    """
    :func:`safe_commands` on components, for batches: the safe commands ``(x, y)`` ``(N,)``.

    ``ux, uy`` ``(N,)`` [m/s] are the nominal commands, ``rx, ry`` ``(3, N)`` [m] the three
    neighbours' relative positions, all in one frame (``safety_distance`` > 0).
    """
    if escape != 'none':
        ux, uy = escape_xy(ux, uy, rx, ry, safety_distance, safety_gain, escape,
                           ESCAPE_CAP[escape])
    return filter_xy(ux, uy, rx, ry, safety_distance, safety_gain)[:2]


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
    if u.ndim == 1:                    # the scalar tier (:func:`.scalar.safe`)
        rx, ry = components(rel)
        x, y, infeasible = scalar.safe(float(u[0]), float(u[1]), rx, ry, safety_distance,
                                       safety_gain, scalar.ESCAPE_CODE[escape],
                                       escape_cap(escape, safety_distance, safety_gain))
        changed = x != float(u[0]) or y != float(u[1])
        return SafetyResult(np.array([x, y]), np.bool_(changed), np.bool_(infeasible))
    v = escape_nominal(u, rel, safety_distance, safety_gain, escape)
    res = filter_commands(v, rel, safety_distance, safety_gain)
    if escape == 'none':
        return res
    moved = np.sum((res.command - u) ** 2, axis=-1) > 1e-24 * np.sum(u * u, axis=-1) + 1e-300
    return SafetyResult(res.command, moved, res.infeasible)
