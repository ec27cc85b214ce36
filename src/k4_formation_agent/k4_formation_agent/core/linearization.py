"""
The law at its target: its fit, the potential's Hessian, the linearisation, the Euler bound.

Near the target the discrete closed loop is ``x(k+1) = (I - h G H) x(k)`` with
``h = dt * gain``, G the metric (:func:`metric_matrix`: the per-agent gain multipliers, with
``preconditioner: jacobi`` each agent's block Jacobi matrix too) and H the potential's
Hessian (unit gain).  Explicit Euler is stable near the target only while
``dt * gain * lambda_max < 2``, where lambda_max is the largest eigenvalue of G H at the
target; lambda_max grows with the square of the formation's size (with the block Jacobi
metric it is about 2 s^2, s the size).  :func:`euler_stability` reports the margin (and refuses
past 2); :func:`law_fit` finds where a law settles when rounded distances leave its
potential without a zero.  The refusals and warnings built on these are :mod:`.checks`'.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .critical import sublevel_curvature
from .errors import StabilityError
from .geometry import classical_mds, distance_errors, EDGES
from .laws import aligned_velocity, centralized_velocity, precondition
from .spec import FormationSpec

__all__ = ['Linearization', 'ZERO_EIGEN_RTOL', 'aligned_analysis', 'delayed_loop_radius',
           'delay_bound', 'euler_stability', 'hessian', 'hybrid_dt_bound', 'law_fit', 'linearize',
           'metric_matrix',
           'state_gradient', 'target_state']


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


def _aligned_hessian(spec: FormationSpec, p: np.ndarray) -> np.ndarray:
    """
    Return the aligned law's ``(8, 8)`` Hessian: -du/dp by central differences (symmetric).

    Its law is the negative gradient of half the fit's residual (``tests/test_aligned.py``),
    whose Hessian at the target is the projection off the rigid motions: 1 on the five shape
    modes (the rate is the gain's on every one of them), 0 on the three rigid ones.
    """
    h = 1e-6 * spec.scale
    out = np.zeros((8, 8))
    for k in range(8):
        e = np.zeros(8)
        e[k] = h
        up = aligned_velocity(p + e.reshape(4, 2), spec.shape, np.zeros(4), 1.0)[0]
        down = aligned_velocity(p - e.reshape(4, 2), spec.shape, np.zeros(4), 1.0)[0]
        out[:, k] = -(up - down).ravel() / (2 * h)
    return 0.5 * (out + out.T)


def hessian(spec: FormationSpec, p: np.ndarray, z: float = 0.0) -> np.ndarray:
    """
    Analytic Hessian of the law's potential at ``(p, z)``.

    Returns an ``(8, 8)`` matrix [m^2] for the gradient law (variables p1x p1y ... p4y) and a
    ``(9, 9)`` matrix for the virtual law (the same followed by z).  The linearisation of the
    continuous-time closed loop at an equilibrium is ``-gain * G * H`` with G the diagonal of
    :attr:`FormationSpec.metric` (identity with the default per-agent gains).
    """
    p = np.asarray(p, dtype=float).reshape(4, 2)
    if spec.aligned:
        return _aligned_hessian(spec, p)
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


def metric_matrix(spec: FormationSpec, p: np.ndarray) -> np.ndarray:
    """
    Return the law's metric M at positions ``p`` ``(4, 2)`` [m]: ``(8, 8)`` or ``(9, 9)``.

    The closed loop near an equilibrium is ``-gain M H``: M is diagonal (the per-agent gain
    multipliers, then z's) and, with ``preconditioner: jacobi``, agent i's block is its gain
    times s^2 (G_i + eps s^2 I)^-1 (:func:`.laws.precondition`; dimensionless).
    """
    m = np.diag(spec.metric)
    if not spec.jacobi:
        return m
    p = np.asarray(p, dtype=float).reshape(4, 2)
    for i in range(4):
        r = np.delete(p, i, axis=0) - p[i]                    # (3, 2)
        # the metric applied to both unit vectors: its columns (it is symmetric)
        block = precondition(r[None], np.eye(2), spec.scale)
        m[2 * i:2 * i + 2, 2 * i:2 * i + 2] = spec.agent_gains[i] * block
    return m


def linearize(spec: FormationSpec) -> Linearization:
    """
    Eigenvalues of the Hessian at the target shape (for the spec's law).

    The zero eigenvalues of the plane's rigid motions (two translations and one rotation) are
    dropped by discarding the three smallest in magnitude; a target is infinitesimally rigid
    iff what remains is positive.
    """
    p, z = target_state(spec)
    h = hessian(spec, p, z)
    if spec.jacobi:
        wm, vm = np.linalg.eigh(metric_matrix(spec, p))
        g = (vm * np.sqrt(wm)) @ vm.T                    # M^1/2 (M symmetric positive)
        w = np.sort(np.linalg.eigvalsh(g @ h @ g))
    else:
        g = np.sqrt(spec.metric)
        w = np.sort(np.linalg.eigvalsh(g[:, None] * h * g[None, :]))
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


def delay_bound(d: int) -> float:
    """
    Return the largest stable ``a = dt * gain * lambda_max`` of x(k+1) = x(k) - a x(k-d).

    ``2 sin(pi / (2 (2d + 1)))``: 2, 1, 0.618, 0.445 for d = 0..3 (the scalar worst mode of
    the uncompensated law with its commands d steps late; docs/robustness.md).
    """
    return 2.0 * math.sin(math.pi / (2 * (2 * d + 1)))


def delayed_loop_radius(spec: FormationSpec, dt: float, d: int,
                        compensated: bool | None = None) -> float:
    """
    Return the spectral radius of the linearised loop at the target with commands d steps late.

    The loop of :func:`.model.delayed_step` near a target point: every agent's command of
    step k, ``c_i(k) = -gain g_i (H x-hat)_i``, is integrated at step k + d; with
    ``own_motion`` compensation agent i's own coordinates in x-hat are predicted over its d
    pending commands, the others' are x(k); z is not delayed (its rate is the virtual
    agent's, from its own prediction).  The state is x(k) with the d pending commands; the
    plane's three rigid motions (eigenvalue 1 for any d) are factored out, so the loop
    converges near the target iff the result is below 1, and -1/log10 of it is the steps
    per tenfold error reduction.  ``compensated`` None: the spec's ``delay_compensation``.
    """
    if compensated is None:
        compensated = spec.compensating
    p, z = target_state(spec)
    jac = -spec.gain * metric_matrix(spec, p) @ hessian(spec, p, z)      # dx/dt = J x
    n = jac.shape[0]
    a_p = jac[:8]                                   # the planar commands' rows (8, n)
    own = np.zeros((8, 8))                          # each agent's own block of a_p
    for i in range(4):
        own[2 * i:2 * i + 2, 2 * i:2 * i + 2] = a_p[2 * i:2 * i + 2, 2 * i:2 * i + 2]
    if not compensated:
        own[:] = 0.0
    size = n + 8 * d
    a = np.zeros((size, size))
    a[:n, :n] = np.eye(n)
    if d == 0:
        a[:n, :n] += dt * jac
    else:
        a[:8, n + 8 * (d - 1):] += dt * np.eye(8)      # x_p(k+1) = x_p(k) + dt c(k - d)
        if n == 9:                                      # z(k+1) = z(k) + dt u_z(k)
            a[8, :n] += dt * jac[8]
            if compensated:
                v = spec.virtual_agent
                for m in range(d):
                    col = n + 8 * m + 2 * v
                    a[8, col:col + 2] += dt * dt * jac[8, 2 * v:2 * v + 2]
        a[n:n + 8, :n] = a_p                            # c(k) = a_p x(k) + sum dt own c(k-m)
        for m in range(d):
            a[n:n + 8, n + 8 * m:n + 8 * m + 8] = dt * own
        for m in range(1, d):                           # the queue moves on
            a[n + 8 * m:n + 8 * m + 8, n + 8 * (m - 1):n + 8 * m] = np.eye(8)
    rigid = np.zeros((size, 3))
    rigid[0:8:2, 0] = 1.0
    rigid[1:8:2, 1] = 1.0
    rigid[0:8:2, 2], rigid[1:8:2, 2] = -p[:, 1], p[:, 0]
    q, _ = np.linalg.qr(np.concatenate([rigid, np.eye(size)], axis=1))
    rest = q[:, 3:size]
    return float(np.max(np.abs(np.linalg.eigvals(rest.T @ a @ rest))))


def aligned_analysis(spec: FormationSpec, dt: float, path: str) -> dict:
    """
    Return the aligned law's rate and recommended gain, with ``report``: its lines for ``path``.

    Its Hessian at the target is 1 on every mode of the shape (kappa 1): each mode's error
    shrinks by ``|1 - dt gain|`` a step near the target, and ``dt gain = 1`` (the gain
    recommended, 1/dt [1/s]) removes it in one.  A speed limit, not the gain, then sets the
    time far from the target; a loop delay is judged by ``check_config``.
    """
    lin = linearize(spec)
    h = dt * spec.gain
    out = {'law': 'aligned', 'lambda_min': lin.lambda_min, 'lambda_max': lin.lambda_max,
           'kappa': lin.kappa, 'dt_gain': h, 'rate_per_s': spec.gain * lin.lambda_min,
           'steps_per_decade': lin.steps_per_decade(h),
           'max_stable_dt': lin.max_stable_dt(spec.gain),
           'recommended_gain': 1.0 / (dt * lin.lambda_max)}
    out['report'] = '\n'.join([
        f'{path}: dt {dt:g} s, gain {spec.gain:g}',
        f'aligned: lambda_min {lin.lambda_min:.4g}, lambda_max {lin.lambda_max:.4g} (kappa '
        f'{lin.kappa:.3g}): every mode of the shape decays at {out["rate_per_s"]:.4g} /s; '
        f'dt*gain = {h:.3g} (< 2 required): '
        + ('near the target the error goes in one step' if abs(1.0 - h) < 1e-6 else
           f'{out["steps_per_decade"]:.3g} steps per tenfold error reduction'),
        f'recommended: gain {out["recommended_gain"]:.4g} (dt*gain = 1: near the target the '
        'error goes in one step; far from it a speed limit sets the time)'])
    return out
