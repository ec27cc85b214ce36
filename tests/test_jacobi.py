"""preconditioner: jacobi — each agent's block Jacobi metric on its own input (docs/safety.md)."""

from dataclasses import replace

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.command import agent_command
from k4_formation_agent.core.geometry import neighbours
from k4_formation_agent.core.laws import agent_control, potential, precondition
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate, velocities
from k4_formation_agent.core.world import rotation
from k4_testing import executable, paper_params, run_script, run_system, write_config

# Random shape 9 of config/sweeps/arrival.yaml (seed 12): four points nearly on a line, the
# gradient law's kappa 1.07e4 with equal gains (4.3e3 with analyze's per-agent gains).
THIN = [13.788445568148447, 6.217147013121267, 6.186311914801693, 38.5008257759892,
        1.5062800383523587, 24.800989689587038]


def _spec(**over):
    return parse(paper_params(**over), positions_required=False).spec


def _rand_rot(rng):
    return rotation(rng.uniform(-np.pi, np.pi))


def test_the_metric_rotates_with_the_agents_frame():
    """No shared north: rotating the measurements and the input rotates the result."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        rel, u, r = rng.normal(size=(3, 2)) * 3, rng.normal(size=2) * 5, _rand_rot(rng)
        a = precondition(rel, u, 2.0)
        b = precondition(rel @ r.T, r @ u, 2.0)
        np.testing.assert_allclose(b, r @ a, rtol=0, atol=1e-12 * np.linalg.norm(a))
        # positive definite: never against the gradient
        assert a @ u > 0


def test_the_agents_commands_equal_the_model_at_any_heading():
    """agent_command in each agent's own rotated frame equals the model's world velocity."""
    rng = np.random.default_rng(5)
    spec = replace(_spec(preconditioner='jacobi', control_law='gradient'), gain=0.3)
    for _ in range(10):
        p = rng.uniform(-4, 4, (4, 2))
        world = velocities(spec, p, 0.0).vel
        for i in range(4):
            r = _rand_rot(rng)                      # agent i's heading: body = R^T world
            rel = np.array([p[j] - p[i] for j in neighbours(i)]) @ r
            u, _ = agent_control(i, rel, None, spec.target_d2, None)
            body = agent_command(spec, i, u, rel).command
            np.testing.assert_allclose(r @ body, world[i], rtol=1e-12, atol=1e-12)


def test_the_paper_case_is_untouched_by_the_key():
    """Default 'none': the model's velocities are the paper's law bit for bit."""
    spec = _spec()
    assert spec.preconditioner == 'none' and not spec.jacobi
    p = np.array([[0.3, -0.2], [4.1, 0.5], [2.2, 4.4], [0.7, 3.1]])
    from k4_formation_agent.core.laws import centralized_velocity
    u, _ = centralized_velocity(p, 1.3, spec.target_d2, spec.virtual_index)
    assert np.array_equal(velocities(spec, p, 1.3).vel, spec.gain * u)


def test_kappa_at_the_target_is_about_two_even_on_a_thin_shape():
    """The reason for the key: the linearisation's spread collapses to about 2."""
    for d2 in (THIN, None):
        over = {} if d2 is None else {'desired_squared_distances': THIN,
                                      'desired_distances': None}
        plain = _spec(control_law='gradient', **over)
        jac = replace(plain, preconditioner='jacobi')
        assert linearize(jac).kappa < 2.5
        assert linearize(plain).kappa > (1e4 if d2 else 4.0)


@pytest.mark.slow
def test_the_potential_still_falls_and_the_thin_shape_converges_hundreds_of_times_faster():
    """Same equilibria, still a descent: from one start the thin shape at the Euler margin 1.5
    of each law's own lambda_max converges in far fewer steps, the potential never rising."""
    base = parse(paper_params(control_law='gradient', desired_squared_distances=THIN,
                              desired_distances=None, convergence_tolerance=1e-3,
                              initial_positions=[-1.0, 0.5, 2.5, -1.5, 0.5, 2.0, 1.5, 1.0]))
    steps = {}
    for pre in ('none', 'jacobi'):
        spec = replace(base.spec, preconditioner=pre)
        spec = replace(spec, gain=1.5 / (base.sim.dt * linearize(spec).lambda_max))
        res = simulate(spec, base.sim.initial_positions, 0.0, base.sim.dt, 200_000,
                       base.sim.convergence_tolerance, record=True)
        assert res.converged, pre
        v = potential(res.trajectory[:, :8].reshape(-1, 4, 2), 0.0, spec.target_d2, None)
        assert np.all(np.diff(v) <= 1e-12 * v[0]), pre
        steps[pre] = res.steps
    assert steps['jacobi'] * 100 < steps['none'], steps


@pytest.mark.parametrize('case', ['single_integrator', 'unicycle_filter'])
def test_jacobi_lockstep_equals_the_centralised_model(ros_context, case):
    """The five processes apply the same metric as the model (the lifted law, lift included
    for single integrators: the paper example's saddle)."""
    from test_lifted import _near_saddle, centralised
    extra = {'unicycle_filter': {'kinematics': 'unicycle', 'max_speed': 0.5,
                                 'max_turn_rate': 2.0, 'safety_distance': 0.4}}.get(case, {})
    params = paper_params(control_law='lifted', lift_window=0.1, convergence_tolerance=0.0,
                          max_steps=300, initial_positions=_near_saddle(),
                          preconditioner='jacobi', gain=0.05, **extra)
    ref = centralised(params)
    if case == 'single_integrator':
        assert ref.lifted_at_step is not None
    else:
        assert ref.safety['safety_active_steps'] > 0
    run = run_system(ros_context, params, timeout=120)
    assert run.summary['steps'] == 300 and run.summary['preconditioner'] == 'jacobi'
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.trajectory[:, 21], ref.trajectory[:, 13])   # the law


def test_an_unknown_preconditioner_is_refused_in_one_line(tmp_path):
    cfg = write_config(tmp_path, preconditioner='newton')
    proc = run_script([executable('k4_formation_agent', 'check_config'), cfg])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'preconditioner' in lines[0] and 'newton' in lines[0]
    assert 'Traceback' not in proc.stderr

