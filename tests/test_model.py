"""Centralised model, linearisation and the explicit-Euler stability bound."""

import numpy as np
import pytest
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.geometry import shape_error
from k4_formation_agent.core.laws import ControlLaw, centralized_velocity
from k4_formation_agent.core.errors import StabilityError
from k4_formation_agent.core.linearization import euler_stability, hessian, linearize, target_state
from k4_formation_agent.core.model import euler_step, simulate
from k4_testing import PAPER_D2, PAPER_REALIZATION

P0 = np.array([0.5, -1.2, 2.3, 3.1, -1.0, 2.0, 3.5, -0.5]).reshape(4, 2)


@pytest.mark.parametrize('z0', [1.0, -1.0, 0.3])
def test_virtual_law_converges_on_paper_example_and_keeps_sign_of_z(z0):
    spec = FormationSpec(PAPER_D2)
    res = simulate(spec, P0, z0, dt=0.01, max_steps=20000, tolerance=1e-7, record=True)
    assert res.converged and res.max_abs_distance_error < 1e-6
    assert shape_error(res.positions, PAPER_REALIZATION) < 1e-6
    assert np.all(np.sign(res.trajectory[:, 8]) == np.sign(z0))
    assert abs(res.virtual_z) == pytest.approx(spec.alpha, abs=1e-5)


def test_gradient_law_converges_on_paper_example():
    res = simulate(FormationSpec(PAPER_D2, law=ControlLaw.GRADIENT), P0, 0.0, 0.01, 5000, 1e-7)
    assert res.converged and res.max_abs_distance_error < 1e-6


def test_batched_step_equals_single_steps():
    spec = FormationSpec(PAPER_D2)
    rng = np.random.default_rng(0)
    p = rng.uniform(-3, 3, (6, 4, 2))
    z = np.full(6, 1.0)
    pb, zb = euler_step(spec, p, z, 0.01)
    for b in range(6):
        ps, zs = euler_step(spec, p[b], z[b], 0.01)
        np.testing.assert_allclose(pb[b], ps, rtol=1e-14)
        assert zb[b] == pytest.approx(float(zs), rel=1e-14)


@pytest.mark.parametrize('law', [ControlLaw.VIRTUAL, ControlLaw.GRADIENT])
def test_analytic_hessian_equals_finite_difference_jacobian(law):
    spec = FormationSpec(PAPER_D2, law=law, virtual_agent=2)
    rng = np.random.default_rng(4)
    p = rng.uniform(-3, 3, (4, 2))
    z = 0.8
    n = 8 if law is ControlLaw.GRADIENT else 9

    def minus_u(x):
        u, uz = centralized_velocity(x[:8].reshape(4, 2), x[8] if n == 9 else 0.0,
                                     spec.target_d2, spec.virtual_index)
        g = -u.ravel()
        return np.append(g, -uz) if n == 9 else g

    x0 = np.append(p.ravel(), z)[:n]
    h = 1e-6
    jac = np.column_stack([(minus_u(x0 + h * e) - minus_u(x0 - h * e)) / (2 * h)
                           for e in np.eye(n)])
    np.testing.assert_allclose(hessian(spec, p, z), jac, rtol=1e-6, atol=1e-5)


def test_linearisation_of_paper_example():
    grad = linearize(FormationSpec(PAPER_D2, law=ControlLaw.GRADIENT))
    virt = linearize(FormationSpec(PAPER_D2))
    # three rigid motions of the plane have zero eigenvalue, the rest is positive (rigid target)
    assert np.all(np.abs(grad.eigenvalues[:3]) < 1e-9) and grad.lambda_min > 1.0
    assert np.all(np.abs(virt.eigenvalues[:3]) < 1e-9) and virt.lambda_min > 0.1
    assert grad.kappa == pytest.approx(4.89, rel=0.01)
    assert virt.kappa == pytest.approx(99.1, rel=0.01)


def test_lambda_max_grows_with_the_square_of_the_size():
    small = linearize(FormationSpec(PAPER_D2)).lambda_max
    large = linearize(FormationSpec(PAPER_D2 * 100.0, alpha=10.0)).lambda_max   # lengths x10
    assert large / small == pytest.approx(100.0, rel=1e-6)


def test_euler_bound_is_an_error_and_the_run_would_diverge():
    spec = FormationSpec(PAPER_D2 * 100.0)                          # ten times larger
    lin = linearize(spec)
    dt = 2.2 / lin.lambda_max
    with pytest.raises(StabilityError, match=r'dt: .*lambda_max'):
        euler_stability(spec, dt)
    # and the bound is real: started next to the target, the discrete model leaves it
    p, z = target_state(spec)
    rng = np.random.default_rng(2)
    res = simulate(spec, p + rng.normal(0, 1e-3, (4, 2)), z, dt, 5000, tolerance=0)
    assert res.diverged or res.max_abs_distance_error > 1.0
    # below the bound it converges from the same start
    ok = simulate(spec, p + rng.normal(0, 1e-3, (4, 2)), z, 1.8 / lin.lambda_max, 200000, 1e-6)
    assert ok.converged


def test_divergence_is_detected_not_returned_as_nan():
    spec = FormationSpec(PAPER_D2)
    res = simulate(spec, P0 * 30, 1.0, 0.01, 1000, 1e-3)
    assert res.diverged and not res.converged
