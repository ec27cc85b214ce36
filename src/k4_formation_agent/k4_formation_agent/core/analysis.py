"""Convergence-rate analysis and tuning of the virtual law (pure numpy).

Near the target the discrete closed loop is ``x(k+1) = (I - h H) x(k)`` with ``h = dt * gain``
and H the potential's Hessian (unit gain).  Its slowest mode contracts by ``1 - h lambda_min``
per step and Euler is stable only for ``h lambda_max < 2``.  At a fixed stability margin
``m = h lambda_max`` the steps to settle are therefore about ``kappa / m * ln(e0 / tol)``
with ``kappa = lambda_max / lambda_min``: kappa, not lambda_min, is what to minimise.
(lambda_min alone grows without bound with alpha, but lambda_max grows faster.)

The paper's "agent 4" is a label: any agent may carry the virtual coordinate, and alpha is
free.  :func:`recommend` searches both for the smallest kappa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .config import FormationSpec
from .laws import ControlLaw
from .model import Linearization, linearize

__all__ = ['Recommendation', 'kappa_of', 'predicted_steps', 'recommend', 'spectral_radius']


def spectral_radius(lin: Linearization, h: float) -> float:
    """Contraction factor per step of the linearised Euler map, ``h = dt * gain``."""
    return max(abs(1.0 - h * lin.lambda_min), abs(1.0 - h * lin.lambda_max))


def predicted_steps(lin: Linearization, h: float, initial_error: float,
                    tolerance: float) -> float:
    """Steps for a distance error of ``initial_error`` [m] to decay to ``tolerance`` [m].

    Linear prediction: ``ln(initial_error / tolerance) / -ln(rho)``.  Returns ``inf`` when the
    step is unstable (rho >= 1) and 0 when already within tolerance.
    """
    if initial_error <= tolerance:
        return 0.0
    rho = spectral_radius(lin, h)
    if rho >= 1.0:
        return math.inf
    return math.log(initial_error / tolerance) / -math.log(rho)


def kappa_of(spec: FormationSpec, virtual_agent: int, alpha: float) -> float:
    """kappa of the virtual law with ``virtual_agent`` (0-based) and ``alpha`` [m]."""
    s = replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=virtual_agent, alpha=alpha,
                input_warning=None)
    return linearize(s).kappa


@dataclass(frozen=True)
class Recommendation:
    """The virtual agent (0-based) and alpha that minimise kappa."""

    virtual_agent: int
    alpha: float
    kappa: float
    lambda_min: float
    lambda_max: float
    #: kappa of every agent at its own best alpha, index = agent (0-based).
    kappa_by_agent: tuple[float, float, float, float]
    alpha_by_agent: tuple[float, float, float, float]


def _golden(f, a: float, b: float, iters: int = 40) -> tuple[float, float]:
    """Minimise f on [a, b] in log-space by golden-section search; return (x, f(x))."""
    la, lb = math.log(a), math.log(b)
    g = (math.sqrt(5) - 1) / 2
    c, d = lb - g * (lb - la), la + g * (lb - la)
    fc, fd = f(math.exp(c)), f(math.exp(d))
    for _ in range(iters):
        if fc < fd:
            lb, d, fd = d, c, fc
            c = lb - g * (lb - la)
            fc = f(math.exp(c))
        else:
            la, c, fc = c, d, fd
            d = la + g * (lb - la)
            fd = f(math.exp(d))
    x = math.exp((la + lb) / 2)
    return x, f(x)


def recommend(spec: FormationSpec, grid: int = 60) -> Recommendation:
    """Search every virtual agent and alpha in [0.01, 30] x the formation's size.

    A log-spaced grid brackets the minimum of kappa(alpha) for each agent and a golden-section
    search refines it.  Cost: about 4 * (grid + 40) eigen-decompositions of a 9x9 matrix.
    """
    scale = spec.scale
    alphas = np.geomspace(0.01 * scale, 30.0 * scale, grid)
    best_k, best_a = [], []
    for v in range(4):
        ks = [kappa_of(spec, v, a) for a in alphas]
        i = int(np.argmin(ks))
        lo, hi = alphas[max(i - 1, 0)], alphas[min(i + 1, grid - 1)]
        a, k = _golden(lambda x: kappa_of(spec, v, x), lo, hi)
        if ks[i] < k:
            a, k = float(alphas[i]), float(ks[i])
        best_k.append(float(k))
        best_a.append(float(a))
    v = int(np.argmin(best_k))
    lin = linearize(replace(spec, law=ControlLaw.VIRTUAL, virtual_agent=v, alpha=best_a[v],
                            input_warning=None))
    return Recommendation(v, best_a[v], best_k[v], lin.lambda_min, lin.lambda_max,
                          tuple(best_k), tuple(best_a))  # type: ignore[arg-type]
