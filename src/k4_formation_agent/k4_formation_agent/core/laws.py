"""
Control laws of the paper (pure numpy, no ROS).

Two laws share one form.  With e_ij the squared-distance error of edge {i, j},

    u_i = sum_j (p_j - p_i) e_ij,                 (paper, Section IV-A)
    u_z = -z * sum_{j != v} e_vj                   (virtual law only; v = virtual agent)

* ``gradient`` (Krick et al.): e_ij = ||p_i - p_j||^2 - d_ij^2; u = -grad v(p).
* ``virtual`` (Park et al.): e_ij = ||p_i - p_j||^2 - D_ij^2 on edges not touching v and
  e_vj = ||p_v - p_j||^2 + z^2 - D_vj^2 with D_vj^2 = d_vj^2 + alpha^2; (u, u_z) = -grad V(q).

The per-agent form (:func:`agent_control`) uses only what agent i can sense: its neighbours'
positions relative to itself expressed in its own body frame, and the broadcast virtual
coordinate z.  Because e_ij depends only on lengths, rotating every measurement by R rotates
the command by R: the law needs no shared north.  The centralised form
(:func:`centralized_velocity`) is the same law for all agents at once in the world frame,
batch-capable over any leading shape.  Gains are not applied here; see :mod:`.model`.

``preconditioner: jacobi`` (:func:`precondition`) multiplies each agent's ``u_i`` by its own
2x2 matrix s^2 (2 sum_j r_ij r_ij^T + eps s^2 I)^-1, built from the same measurements (s the
formation's size, a constant): the inverse of its own block of the potential's Hessian at
the target (block Jacobi).  A positive definite, state-dependent metric on the gradient flow:
the equilibria and their stability types are the law's, the potential still falls (in
continuous time), and rotating the measurements rotates the matrix with them.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from . import scalar
from .geometry import edge_index, EDGES, incidence_matrix, neighbours

__all__ = [
    'AgentLaw',
    'ControlLaw',
    'agent_control',
    'aligned_velocity',
    'agent_edges',
    'centralized_velocity',
    'edge_errors',
    'JACOBI_DAMPING',
    'potential',
    'precondition',
]

_I = np.array([e[0] for e in EDGES])
_J = np.array([e[1] for e in EDGES])
_INC = incidence_matrix()


class ControlLaw(str, Enum):
    """Which law drives the agents."""

    VIRTUAL = 'virtual'
    GRADIENT = 'gradient'
    #: The virtual law until the gradient potential falls below switch_margin * c*, then the
    #: gradient law for good (see :mod:`.critical`).
    HYBRID = 'hybrid'
    #: The gradient law first; lifted to the virtual law if it stalls above switch_margin * c*,
    #: back to the gradient law for good below it (see :mod:`.schedule`).
    LIFTED = 'lifted'
    #: Each agent moves to its place in the least-squares fit of the shape to what it sees
    #: (:func:`.scalar.aligned`; the model and the nodes, not the basin study yet).
    ALIGNED = 'aligned'


def _virtual_mask(virtual_agent: int) -> np.ndarray:
    """(6,) array: 1.0 on the three edges touching ``virtual_agent`` (0-based), else 0."""
    return np.array([1.0 if virtual_agent in e else 0.0 for e in EDGES])


def edge_errors(p: np.ndarray, z: np.ndarray | float, target_d2: np.ndarray,
                virtual_agent: int | None) -> np.ndarray:
    """
    Squared-distance errors e_ij ``(..., 6)`` [m^2] of the whole formation.

    :param p: positions ``(..., 4, 2)`` [m; any common frame].
    :param z: virtual coordinate of the virtual agent ``(...)`` [m]; ignored when
        ``virtual_agent`` is None.
    :param target_d2: ``(6,)`` target squared lengths [m^2]: d^2 for the gradient law, the
        virtual D^2 for the virtual law.
    :param virtual_agent: 0-based index of the agent carrying z, or None for the gradient law.
    """
    p = np.asarray(p, dtype=float)
    diff = p[..., _I, :] - p[..., _J, :]
    e = np.einsum('...k,...k->...', diff, diff) - target_d2
    if virtual_agent is not None:
        z = np.asarray(z, dtype=float)
        e = e + _virtual_mask(virtual_agent) * (z * z)[..., None]
    return e


def potential(p: np.ndarray, z: np.ndarray | float, target_d2: np.ndarray,
              virtual_agent: int | None) -> np.ndarray:
    """Evaluate the paper's potential 1/4 sum e_ij^2 ``(...)`` [m^4] (v(p) or V-bar(q))."""
    e = edge_errors(p, z, target_d2, virtual_agent)
    return 0.25 * np.sum(e * e, axis=-1)


def centralized_velocity(p: np.ndarray, z: np.ndarray | float, target_d2: np.ndarray,
                         virtual_agent: int | None) -> tuple[np.ndarray, np.ndarray]:
    """
    Unit-gain velocity field of all agents at once, batch-capable.

    :param p: positions ``(..., 4, 2)`` [m; world frame].
    :param z: virtual coordinate ``(...)`` [m] (ignored for the gradient law).
    :param target_d2: ``(6,)`` target squared lengths [m^2] (d^2 or D^2, see :func:`edge_errors`).
    :param virtual_agent: 0-based index, or None for the gradient law.

    :returns: ``(u, u_z)``: ``u`` ``(..., 4, 2)`` [m^3 per unit gain; world frame] = -dV/dp, and
        ``u_z`` ``(...)`` = -dV/dz (zeros for the gradient law).
    """
    p = np.asarray(p, dtype=float)
    diff = p[..., _I, :] - p[..., _J, :]              # p_i - p_j, (..., 6, 2)
    e = np.einsum('...k,...k->...', diff, diff) - target_d2
    if virtual_agent is not None:
        zz = np.asarray(z, dtype=float)
        mask = _virtual_mask(virtual_agent)
        e = e + mask * (zz * zz)[..., None]
        u_z = -zz * np.einsum('...k,k->...', e, mask)
    else:
        u_z = np.zeros(p.shape[:-2])
    # u_i = -sum_k inc[k, i] * diff_k * e_k : +1 rows give (p_j - p_i) e, -1 rows (p_i - p_j) e.
    u = -np.einsum('ki,...kd->...id', _INC, diff * e[..., None])
    return u, u_z


def aligned_velocity(p: np.ndarray, shape: np.ndarray, mirror: np.ndarray, keep: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the aligned law of every agent at once ``(u (..., 4, 2), mirror (..., 4))``.

    The array tier of :func:`.scalar.aligned` (the model's; the nodes run the scalar one): in K4
    every agent sees the whole configuration, so each one's fit is that of ``p`` ``(..., 4, 2)``
    [m; world] to ``shape`` ``(4, 2)`` [m; any frame]: the proper rotation R of 2-D
    Procrustes (from the SVD of the cross-covariance, with the determinant's sign), about
    the centroids, for the shape as it is and mirrored (y -> -y), each agent choosing its
    image from its ``mirror`` ``(..., 4)`` (+1, -1, 0: none yet) with the hysteresis factor
    ``keep`` as the scalar tier does.  ``u_i = p_bar + R a_i - p_i`` [m per unit gain].
    """
    p = np.asarray(p, dtype=float)
    a = np.asarray(shape, dtype=float) - np.mean(shape, axis=0)
    b = p - np.mean(p, axis=-2, keepdims=True)
    fits, places = [], []
    for image in (1.0, -1.0):
        ai = a * np.array([1.0, image])
        h = np.einsum('kd,...ke->...de', ai, b)               # sum_k a_k b_k^T, (..., 2, 2)
        u_, sv, vt = np.linalg.svd(h)
        v = np.swapaxes(vt, -1, -2)
        d = np.sign(np.linalg.det(v @ np.swapaxes(u_, -1, -2)))
        d = np.where(d == 0, 1.0, d)
        fix = np.stack([np.ones_like(d), d], axis=-1)[..., None, :]
        r = (v * fix) @ np.swapaxes(u_, -1, -2)                # V diag(1, d) U^T
        fits.append(sv[..., 0] + d * sv[..., 1])
        places.append(np.einsum('...de,ke->...kd', r, ai))
    fit_p, fit_m = (f[..., None] for f in fits)
    m = np.asarray(mirror, dtype=float)
    use = np.where(m > 0, np.where(fit_m > keep * fit_p, -1, 1),
                   np.where(m < 0, np.where(fit_p > keep * fit_m, 1, -1),
                            np.where(fit_m > fit_p, -1, 1)))
    place = np.where((use > 0)[..., None], places[0], places[1])
    return np.mean(p, axis=-2, keepdims=True) + place - p, use


def agent_control(agent: int, relative: np.ndarray, z: float | None, target_d2: np.ndarray,
                  virtual_agent: int | None) -> tuple[np.ndarray, float | None]:
    """
    Unit-gain control input of one agent from its own local measurements.

    :param agent: 0-based index of the agent computing its input.
    :param relative: ``(3, 2)`` [m; this agent's body frame]: positions p_j - p_i of its
        neighbours j in ascending index order (see :func:`geometry.neighbours`),
        measured in its own frame (any heading).
    :param z: the broadcast virtual coordinate [m], required for the virtual law.
    :param target_d2: ``(6,)`` target squared lengths [m^2] (d^2 or D^2).
    :param virtual_agent: 0-based index of the agent carrying z, or None for the gradient law.

    :returns: ``(u, u_z)``: ``u`` ``(2,)`` [m^3 per unit gain; body frame], and ``u_z`` (only for
        the virtual agent itself, else None).
    """
    (x0, y0), (x1, y1), (x2, y2) = np.asarray(relative, dtype=float).reshape(3, 2).tolist()
    d2, touch = agent_edges(agent, target_d2, virtual_agent)
    if virtual_agent is not None and z is None:
        raise ValueError('the virtual law needs the virtual coordinate z')
    zf = 0.0 if z is None else float(z)
    ux, uy, s = scalar.law((x0, x1, x2), (y0, y1, y2), d2, touch, zf)
    if virtual_agent is not None and agent == virtual_agent:
        return np.array([ux, uy]), -zf * s
    return np.array([ux, uy]), None


class AgentLaw:
    """
    One agent's unit-gain law from what it sees, as its node runs it.

    The paper's two laws (:func:`agent_control`), or the aligned law, whose image of the shape
    it keeps from step to step.

    :param spec: the formation (:class:`.spec.FormationSpec`); ``index``: the agent (0-based).
    """

    def __init__(self, spec, index: int) -> None:
        self.index = index
        self.aligned = spec.law is ControlLaw.ALIGNED
        a = np.asarray(spec.shape, dtype=float) if self.aligned else np.zeros((4, 2))
        self.ax, self.ay = tuple(a[:, 0].tolist()), tuple(a[:, 1].tolist())
        self.mirror = 0

    def reset(self) -> None:
        """Start again (a new run): the aligned law chooses its image afresh."""
        self.mirror = 0

    def __call__(self, relative: np.ndarray, z: float | None, target_d2: np.ndarray,
                 virtual_agent: int | None) -> tuple[np.ndarray, float | None]:
        """Return :func:`agent_control`'s ``(u, u_z)`` for its arguments (aligned: no u_z)."""
        if not self.aligned:
            return agent_control(self.index, relative, z, target_d2, virtual_agent)
        (x0, y0), (x1, y1), (x2, y2) = np.asarray(relative, dtype=float).reshape(3, 2).tolist()
        ux, uy, self.mirror = scalar.aligned((x0, x1, x2), (y0, y1, y2), self.index, self.ax,
                                             self.ay, self.mirror, scalar.ALIGN_KEEP)
        return np.array([ux, uy]), None


def agent_edges(agent: int, target_d2: np.ndarray, virtual_agent: int | None
                ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Return the agent's three edges' targets and z flags (ascending neighbours)."""
    t = np.asarray(target_d2, dtype=float)
    key = (agent, virtual_agent, t.tobytes())
    hit = _EDGES_OF.get(key)
    if hit is None:                  # a node asks the same every step: built once (5 us)
        nb = neighbours(agent)
        hit = (tuple(float(t[edge_index(agent, j)]) for j in nb),
               tuple(1.0 if virtual_agent is not None and virtual_agent in (agent, j) else 0.0
                     for j in nb))
        if len(_EDGES_OF) >= 64:
            _EDGES_OF.clear()
        _EDGES_OF[key] = hit
    return hit


_EDGES_OF: dict[tuple, tuple[tuple[float, ...], tuple[float, ...]]] = {}


#: The block Jacobi metric's damping eps, relative to the formation's size squared: it bounds
#: the metric by 1 / eps where an agent's neighbours are (nearly) collinear with it.  Measured
#: (docs/analysis.md, "Convergence rate and tuning"): at 1e-4 the gradient law's kappa at
#: the target is 1.6-2.0 on the paper's example and 20 random shapes, the thinnest included
#: (random 9: 1.1e4 with equal gains); at 1e-3 that shape's is 3.2, at 1e-2 15.8.
JACOBI_DAMPING = 1e-4


def precondition(rel: np.ndarray, u: np.ndarray, scale: float) -> np.ndarray:
    """
    Apply each agent's block Jacobi metric to its unit-gain input, batch-capable.

    :param rel: ``(..., 3, 2)`` [m; the agent's frame, or any frame shared with ``u``]: the
        agent's neighbours relative to itself (what its law was computed from).
    :param u: ``(..., 2)`` its unit-gain input [m^3 per unit gain; the same frame].
    :param scale: the formation's size s [m] (:attr:`.spec.FormationSpec.scale`).

    :returns: ``(..., 2)`` s^2 (G + eps s^2 I)^-1 u with G = 2 sum_j r_j r_j^T [m^2], in the
        same frame and units as ``u`` (G is the agent's block of the Hessian at the target).
    """
    rel = np.asarray(rel, dtype=float)
    u = np.asarray(u, dtype=float)
    s2 = scale * scale
    damp = JACOBI_DAMPING * s2
    rx, ry = rel[..., 0], rel[..., 1]
    a = 2.0 * np.sum(rx * rx, axis=-1) + damp
    b = 2.0 * np.sum(rx * ry, axis=-1)
    c = 2.0 * np.sum(ry * ry, axis=-1) + damp
    k = s2 / (a * c - b * b)
    ux, uy = u[..., 0], u[..., 1]
    return np.stack([k * (c * ux - b * uy), k * (a * uy - b * ux)], axis=-1)
