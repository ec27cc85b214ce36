"""
Centralised model of the whole system and its linearisation (pure numpy, no ROS).

State: positions ``p`` ``(..., 4, 2)`` [m; world frame] and the virtual coordinate ``z``
``(...)`` [m].  The discrete model is the explicit-Euler zero-order-hold step that the
distributed system runs in lockstep mode:

    p_i(k+1) = p_i(k) + dt * gain * g_i * u_i(k),     z(k+1) = z(k) + dt * gain * g_z * u_z(k),

with the per-agent multipliers g_i (``agent_gains``, default 1) and g_z (``virtual_gain``).

Explicit Euler is stable near the target only while dt * gain * lambda_max < 2, where
lambda_max is the largest eigenvalue of the potential's Hessian at the target; lambda_max grows
with the square of the formation's size.  :func:`euler_stability` reports the margin; the
refusals and warnings built on it are :mod:`.checks`'.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .critical import gradient_potential, sublevel_curvature
from .errors import StabilityError
from .geometry import classical_mds, distance_errors, EDGES
from .kinematics import hand_points, speed_factor, unicycle_euler, unicycle_limited
from .laws import centralized_velocity, ControlLaw
from .spec import FormationSpec
from .world import controlled_points, rotation

__all__ = [
    'Linearization',
    'SimResult',
    'ZERO_EIGEN_RTOL',
    'euler_step',
    'euler_stability',
    'hessian',
    'hybrid_summary',
    'hybrid_dt_bound',
    'law_code',
    'law_fit',
    'linearize',
    'simulate',
    'state_gradient',
    'target_state',
    'unicycle_step',
]


def euler_step(spec: FormationSpec, p: np.ndarray, z: np.ndarray | float,
               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """
    One explicit-Euler step of the whole system (batch-capable).

    :param spec: formation and law.
    :param p: ``(..., 4, 2)`` positions [m; world frame].
    :param z: ``(...)`` virtual coordinate [m] (carried unchanged by the gradient law).
    :param dt: step [s].

    :returns: ``(p_next, z_next)`` with the shapes of the inputs.
    """
    u, u_z = centralized_velocity(p, z, spec.target_d2, spec.virtual_index)
    k = dt * spec.gain
    g = np.asarray(spec.agent_gains, dtype=float)[:, None]
    if spec.max_speed > 0:
        # the robots' limit: one factor per agent; the virtual agent's also slows the rate of z
        vel = spec.gain * g * u
        s = speed_factor(vel, spec.max_speed)                               # (..., 4)
        sz = s[..., spec.virtual_agent] if spec.virtual_index is not None else 1.0
        return (p + dt * vel * s[..., None],
                np.asarray(z, dtype=float) + k * spec.virtual_gain * sz * u_z)
    return p + k * g * u, np.asarray(z, dtype=float) + k * spec.virtual_gain * u_z


def unicycle_step(spec: FormationSpec, p: np.ndarray, theta: np.ndarray, z: np.ndarray | float,
                  dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    One explicit-Euler step of unicycles driven through their hand points (batch-capable).

    The law acts on the hand points ``h = p + l (cos theta, sin theta)``; each robot's
    command is :func:`.kinematics.unicycle_command` of its hand-point velocity in its body
    frame, integrated by :func:`.kinematics.unicycle_euler` (the simulator's order).

    :param p: ``(..., 4, 2)`` robot centres [m; world]; theta: ``(..., 4)`` headings [rad].
    :param z: ``(...)`` virtual coordinate [m].
    :param dt: step [s].

    :returns: ``(p_next, theta_next, z_next)``.
    """
    h = hand_points(p, theta, spec.hand_offset)
    u, u_z = centralized_velocity(h, z, spec.target_d2, spec.virtual_index)
    g = np.asarray(spec.agent_gains, dtype=float)[:, None]
    vel = spec.gain * g * u                                           # world frame [m/s]
    body = np.einsum('...iba,...ib->...ia', rotation(theta), vel)     # R(theta_i)^T vel_i
    cmd, s = unicycle_limited(body, spec.hand_offset, spec.max_speed, spec.max_turn_rate)
    p_next, theta_next = unicycle_euler(p, theta, cmd, dt)
    sz = s[..., spec.virtual_agent] if spec.virtual_index is not None else 1.0
    z_next = np.asarray(z, dtype=float) + dt * spec.gain * spec.virtual_gain * sz * u_z
    return p_next, theta_next, z_next


@dataclass
class SimResult:
    """Outcome of :func:`simulate` (single run, not batched)."""

    converged: bool
    steps: int
    positions: np.ndarray          # (4, 2) final controlled points [m; world frame]
    virtual_z: float               # final z [m]
    distance_errors: np.ndarray    # (6,) signed ||p_i - p_j|| - d_ij [m] (controlled points)
    trajectory: np.ndarray | None  # (steps + 1, 14): points (8), z, headings (4), law
    diverged: bool = False
    headings: np.ndarray | None = None         # (4,) final [rad]
    robot_positions: np.ndarray | None = None  # (4, 2) robot centres [m] (= positions, SI)
    #: Hybrid law: the first step run with the gradient law (None: never switched).
    switched_at_step: int | None = None

    @property
    def max_abs_distance_error(self) -> float:
        """max_ij |d_ij(p) - d_ij| [m]."""
        return float(np.max(np.abs(self.distance_errors)))


def simulate(spec: FormationSpec, p0: np.ndarray, z0: float, dt: float, max_steps: int,
             tolerance: float = 0.0, record: bool = False,
             headings: np.ndarray | None = None) -> SimResult:
    """
    Run the centralised model from ``(p0, z0)`` until converged or ``max_steps``.

    ``p0`` ``(4, 2)`` are the robots' positions [m; world] and ``headings`` ``(4,)`` their
    headings [rad] (default 0; they change only for unicycles, whose controlled points are
    the hand points).  Converged means max |d_ij(h) - d_ij| <= ``tolerance`` on the
    controlled points h (checked before each step; a zero tolerance disables the early
    stop).  A run whose state turns non-finite or grows beyond 1e6 times the formation's
    size stops with ``diverged=True``.

    The hybrid law runs the virtual law until the gradient potential of step k's controlled
    points falls below :attr:`FormationSpec.switch_potential`, and the gradient law from step
    k + 1 on (the distributed agents decide with the same one-step delay: the edge errors of
    step k reach the virtual agent with the commands of step k); ``switched_at_step`` is that
    k + 1, and the trajectory's last column the law in force at each step.
    """
    robots = np.array(p0, dtype=float).reshape(4, 2)
    theta = np.zeros(4) if headings is None else np.array(headings, dtype=float).reshape(4)
    z = float(z0)
    unicycle = spec.unicycle

    def points() -> np.ndarray:
        return controlled_points(robots, theta, spec.kinematics, spec.hand_offset)

    p = points()
    gradient = spec.with_law(ControlLaw.GRADIENT)
    switched_at = None

    def law_at(k: int) -> FormationSpec:
        if spec.hybrid:
            return gradient if switched_at is not None and k >= switched_at else spec
        return spec

    def row(k: int) -> np.ndarray:
        return np.concatenate([p.ravel(), [z], theta, [law_code(law_at(k))]])

    limit = 1e6 * spec.scale
    steps = 0
    converged = False
    diverged = False
    traj = []
    while True:
        err = distance_errors(p, spec.d2)
        if tolerance > 0 and np.max(np.abs(err)) <= tolerance:
            converged = True
            break
        if (spec.hybrid and switched_at is None
                and gradient_potential(p, spec.d2) < spec.switch_potential):
            switched_at = steps + 1          # decided on p(k), in force from step k + 1
        if record:
            traj.append(row(steps))
        if steps >= max_steps:
            break
        active = law_at(steps)
        if unicycle:
            robots, theta, zn = unicycle_step(active, robots, theta, z, dt)
        else:
            robots, zn = euler_step(active, robots, z, dt)
        z = float(zn)
        p = points()
        steps += 1
        if not (np.all(np.isfinite(p)) and np.isfinite(z)) or np.max(np.abs(p)) > limit:
            diverged = True
            break
    if record and (converged or diverged):
        traj.append(row(steps))
    return SimResult(converged, steps, p, z, distance_errors(p, spec.d2),
                     np.array(traj) if record else None, diverged,
                     headings=theta.copy(), robot_positions=robots.copy(),
                     switched_at_step=switched_at)


def hybrid_summary(spec: FormationSpec, switched_at_step: int | None) -> dict:
    """
    Return the summary keys of a hybrid run (none for the other laws).

    ``switched_at_step`` (the first gradient-law step, None if it never switched),
    ``switch_level`` (the c* used [m^4]) and ``switch_margin``.
    """
    if not spec.hybrid:
        return {}
    return {'switched_at_step': switched_at_step, 'switch_level': spec.critical_value,
            'switch_margin': spec.switch_margin}


def law_code(spec: FormationSpec) -> float:
    """Return the trajectory's ``law`` value: 0 virtual (hybrid before the switch), 1 gradient."""
    return 1.0 if spec.virtual_index is None else 0.0


def target_state(spec: FormationSpec) -> tuple[np.ndarray, float]:
    """Return a point of the target set: the MDS realisation, z = +alpha (0 for gradient)."""
    return classical_mds(spec.d2), (spec.alpha if spec.virtual_index is not None else 0.0)


def state_gradient(spec: FormationSpec, x: np.ndarray
                   ) -> tuple[np.ndarray, float, np.ndarray]:
    """
    Return ``(p (4, 2), z, grad)`` for a state vector x: p1x p1y ... p4y (then z if virtual).

    ``grad`` ``(8,)`` or ``(9,)`` is the gradient of the law's potential (unit gain) at x,
    in the variables of :func:`hessian`; z is 0.0 for the gradient law.
    """
    virtual = spec.virtual_index is not None
    q = np.asarray(x[:8], dtype=float).reshape(4, 2)
    zq = float(x[8]) if virtual else 0.0
    u, u_z = centralized_velocity(q, zq, spec.target_d2, spec.virtual_index)
    return q, zq, (-np.append(u.ravel(), u_z) if virtual else -u.ravel())


def law_fit(spec: FormationSpec, iterations: int = 30) -> tuple[np.ndarray, float, float]:
    """
    Return the shape the law converges to near the target: ``(p (4, 2) [m], z [m], residual)``.

    For exactly planar distances that is the target itself (residual at rounding level).  For
    distances planar only to rounding the law's potential has no zero: Newton's method on it,
    from the MDS realisation (and z = alpha), finds its minimum, and ``residual`` is the
    largest distance error max |d_ij(p) - d_ij| [m] left there, which no run can beat.
    """
    p, z = target_state(spec)
    virtual = spec.virtual_index is not None
    x = np.append(p.ravel(), z) if virtual else p.ravel().copy()
    for _ in range(iterations):
        q, zq, grad = state_gradient(spec, x)
        step = np.linalg.lstsq(hessian(spec, q, zq), -grad, rcond=1e-10)[0]
        x = x + step
        if np.max(np.abs(step)) <= 1e-15 * spec.scale:
            break
    q = x[:8].reshape(4, 2)
    residual = float(np.max(np.abs(distance_errors(q, spec.d2))))
    return q, (float(x[8]) if virtual else 0.0), residual


def hessian(spec: FormationSpec, p: np.ndarray, z: float = 0.0) -> np.ndarray:
    """
    Analytic Hessian of the law's potential at ``(p, z)``.

    Returns an ``(8, 8)`` matrix [m^2] for the gradient law (variables p1x p1y ... p4y) and a
    ``(9, 9)`` matrix for the virtual law (the same followed by z).  The linearisation of the
    continuous-time closed loop at an equilibrium is ``-gain * G * H`` with G the diagonal of
    :attr:`FormationSpec.metric` (identity with the default per-agent gains).
    """
    p = np.asarray(p, dtype=float).reshape(4, 2)
    v = spec.virtual_index
    n = 8 if v is None else 9
    target = spec.target_d2
    h = np.zeros((n, n))
    for k, (i, j) in enumerate(EDGES):
        diff = p[i] - p[j]
        touches = v is not None and v in (i, j)
        e = float(diff @ diff) - target[k] + (z * z if touches else 0.0)
        grad = np.zeros(n)          # gradient of e_k
        grad[2 * i:2 * i + 2] = 2 * diff
        grad[2 * j:2 * j + 2] = -2 * diff
        hess = np.zeros((n, n))     # Hessian of e_k
        for a, b, s in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
            hess[2 * a:2 * a + 2, 2 * b:2 * b + 2] = 2 * s * np.eye(2)
        if touches:
            grad[8] = 2 * z
            hess[8, 8] = 2.0
        # V = 1/4 sum e^2  ->  H = 1/2 sum (grad grad^T + e hess)
        h += 0.5 * (np.outer(grad, grad) + e * hess)
    return h


#: An eigenvalue of the Hessian within this fraction of lambda_max is zero to working
#: precision: the Hessian is assembled from squared distances carrying relative rounding
#: errors of about 1e-16, so eigenvalues below about 1e-15 lambda_max are noise (measured:
#: a virtual base of height 1e-3 over length 4 gives 5e-16 lambda_max, of either sign);
#: 1e-12 leaves a factor 1000 of margin.
ZERO_EIGEN_RTOL = 1e-12


@dataclass(frozen=True)
class Linearization:
    """
    Spectrum of the linearisation at the target (unit scalar gain) [m^2].

    Eigenvalues of ``G^1/2 H G^1/2`` with G the per-agent gain multipliers (identity by
    default), i.e. of the closed loop ``-gain G H``.
    """

    lambda_min: float     # smallest nonzero eigenvalue (the three rigid motions are zero)
    lambda_max: float
    eigenvalues: np.ndarray

    @property
    def degenerate(self) -> bool:
        """
        Tell whether lambda_min is zero to working precision (<= ZERO_EIGEN_RTOL lambda_max).

        The target is then not infinitesimally rigid for this law as far as floating point
        can tell: no linear rate, no kappa, no prediction.
        """
        return not self.lambda_min > ZERO_EIGEN_RTOL * self.lambda_max

    @property
    def kappa(self) -> float:
        """
        Return lambda_max / lambda_min: the steps to settle at a fixed Euler margin scale with it.

        ``inf`` when :attr:`degenerate` (never a negative or rounding-level ratio).
        """
        return math.inf if self.degenerate else self.lambda_max / self.lambda_min

    def decay_rate(self, h: float) -> float:
        """
        Return -ln(rho) per step of the linearised Euler map with ``h = dt * gain``.

        rho = max(|1 - h lambda_min|, |1 - h lambda_max|) (the extreme modes).  Computed with
        ``log1p`` so that a slow mode (h lambda_min near rounding) still gives its small
        positive rate instead of a rho that rounds to 1.  The rate is <= 0 exactly when the
        step is unstable (h lambda_max >= 2) and 0 for a degenerate target.
        """
        if h * self.lambda_max >= 2.0:
            return -math.log(h * self.lambda_max - 1.0) if h * self.lambda_max > 2.0 else 0.0
        if self.degenerate:
            return 0.0

        def rate(lam: float) -> float:
            x = h * lam
            if x < 1.0:
                return -math.log1p(-x)
            return math.inf if x == 1.0 else -math.log(x - 1.0)

        return min(rate(self.lambda_min), rate(self.lambda_max))

    def steps_per_decade(self, h: float) -> float:
        """
        Count the steps [1] for the slowest mode to shrink tenfold at ``h = dt * gain``.

        ``inf`` when the step is unstable (``h lambda_max >= 2``), ``nan`` when degenerate.
        """
        if h * self.lambda_max >= 2.0:
            return math.inf
        if self.degenerate:
            return math.nan
        return math.log(10.0) / self.decay_rate(h)

    def max_stable_dt(self, gain: float) -> float:
        """Largest dt [s] with dt * gain * lambda_max < 2."""
        return 2.0 / (gain * self.lambda_max)


def linearize(spec: FormationSpec) -> Linearization:
    """
    Eigenvalues of the Hessian at the target shape (for the spec's law).

    The zero eigenvalues of the plane's rigid motions (two translations and one rotation) are
    dropped by discarding the three smallest in magnitude; a target is infinitesimally rigid
    iff what remains is positive.
    """
    p, z = target_state(spec)
    g = np.sqrt(spec.metric)
    w = np.sort(np.linalg.eigvalsh(g[:, None] * hessian(spec, p, z) * g[None, :]))
    nonzero = w[3:]
    return Linearization(float(nonzero[0]), float(nonzero[-1]), w)


def euler_stability(spec: FormationSpec, dt: float) -> tuple[float, Linearization]:
    """
    Return ``dt * gain * lambda_max`` at the target and the linearisation.

    Raises :class:`StabilityError` (one line naming dt) when the margin is >= 2: the
    discrete model then diverges from the target however close it starts.
    """
    lin = linearize(spec)
    margin = dt * spec.gain * lin.lambda_max
    if margin >= 2.0:
        raise StabilityError(
            f'dt: {dt:g} s is beyond the explicit-Euler stability bound for gain {spec.gain:g}: '
            f'dt*gain*lambda_max = {margin:.3g} >= 2 (lambda_max = {lin.lambda_max:.4g} m^2 '
            f'grows with the square of the formation size); '
            f'use dt < {lin.max_stable_dt(spec.gain):.4g}')
    return margin, lin


def hybrid_dt_bound(spec: FormationSpec) -> tuple[float, float]:
    """
    Return ``(L, dt_max)``: the sampled largest curvature of v in the switch's sublevel set.

    L [m^2] is :func:`.critical.sublevel_curvature` below :attr:`switch_potential`; v keeps
    falling under Euler steps there while ``dt * gain * max(agent_gains) * L < 2``, i.e.
    ``dt < dt_max`` [s].
    """
    curvature = sublevel_curvature(spec.d2, spec.switch_potential)
    return curvature, 2.0 / (spec.gain * max(spec.agent_gains) * curvature)
