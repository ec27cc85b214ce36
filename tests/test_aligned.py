"""The aligned law: the scalar tier against the array tier, its behaviour, model and nodes."""

from dataclasses import replace
import json
import math

import numpy as np
import pytest
from k4_formation_agent.core import jit, scalar
from k4_formation_agent.core.basin import classify, CONVERGED
from k4_formation_agent.core.batch import integrate_batch
from k4_formation_agent.core.checks import config_warnings, parse
from k4_formation_agent.core.errors import ConfigError, StabilityError
from k4_formation_agent.core.geometry import (classical_mds, distance_errors, neighbours,
                                              pairwise_squared_distances)
from k4_formation_agent.core.laws import aligned_velocity
from k4_formation_agent.core.linearization import euler_stability
from k4_formation_agent.core.model import simulate
from k4_testing import (PAPER_D2, paper_params, run_script, run_system, safe_starts,
                        write_config)

SHAPE = classical_mds(PAPER_D2)
A = SHAPE - SHAPE.mean(axis=0)
KEEP = 1.05


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _scalar(p: np.ndarray, agent: int, heading: float, mirror: int) -> tuple:
    """Agent ``agent``'s law from its own measurements in a frame turned by ``heading``."""
    rel = (p[list(neighbours(agent))] - p[agent]) @ _rot(heading)     # world -> body
    ux, uy, use = scalar.aligned(tuple(rel[:, 0]), tuple(rel[:, 1]), agent, tuple(A[:, 0]),
                                 tuple(A[:, 1]), mirror, KEEP)
    return _rot(heading) @ np.array([ux, uy]), use                   # body -> world


def _residual(p: np.ndarray, image: float) -> float:
    """min over proper rotations of sum_k |b_k - R a_k|^2 for one image of the shape."""
    b = p - p.mean(axis=0)
    a = A * np.array([1.0, image])
    c = np.sum(a * b)
    s = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    return float(np.sum(a * a) + np.sum(b * b) - 2.0 * math.hypot(c, s))


def test_each_agents_scalar_law_equals_the_array_tier_at_any_heading():
    rng = np.random.default_rng(41)
    p = rng.uniform(-4.0, 4.0, (300, 4, 2))
    mirror = rng.choice([-1, 0, 1], (300, 4))
    u, use = aligned_velocity(p, SHAPE, mirror, KEEP)
    for n in range(300):
        for i in range(4):
            v, m = _scalar(p[n], i, rng.uniform(-math.pi, math.pi), int(mirror[n, i]))
            np.testing.assert_allclose(v, u[n, i], rtol=1e-9, atol=1e-9)
            assert m == use[n, i]


@pytest.mark.parametrize('image', [1, -1])
def test_the_target_and_its_mirror_image_are_equilibria(image):
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = (A * np.array([1.0, image])) @ _rot(rng.uniform(0, 6.3)).T + rng.normal(size=2)
        u, use = aligned_velocity(p, SHAPE, np.zeros(4), KEEP)
        np.testing.assert_allclose(u, 0.0, atol=1e-12)
        assert np.all(use == image)


def test_it_descends_the_residual_of_the_best_fit():
    """u_i = -1/2 d(residual)/dp_i for the image in use (finite differences)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = rng.uniform(-3.0, 3.0, (4, 2))
        u, use = aligned_velocity(p, SHAPE, np.zeros(4), KEEP)
        image = float(use[0])
        grad = np.zeros((4, 2))
        for k in range(4):
            for d in range(2):
                e = np.zeros((4, 2))
                e[k, d] = 1e-6
                grad[k, d] = (_residual(p + e, image) - _residual(p - e, image)) / 2e-6
        np.testing.assert_allclose(u, -0.5 * grad, atol=1e-6)


def test_a_mirror_tie_does_not_chatter():
    """
    On a line both images fit equally well; points that cross it back and forth each step.

    Without the hysteresis (keep 1) the image flips with every crossing; with it, it stays.
    """
    line = np.array([[-2.0, 0.0], [-0.5, 0.0], [0.7, 0.0], [1.9, 0.0]])
    wobble = np.array([[0.0, 1.0], [0.0, -1.0], [0.0, 1.0], [0.0, -1.0]]) * 0.02

    def flips(keep: float) -> int:
        m, count = np.ones(4), 0
        for k in range(40):
            p = line + wobble * (1 if k % 2 else -1)
            rel = p[1:] - p[0]
            _, _, use = scalar.aligned(tuple(rel[:, 0]), tuple(rel[:, 1]), 0, tuple(A[:, 0]),
                                       tuple(A[:, 1]), int(m[0]), keep)
            count += use != m[0]
            m[0] = use
        return count
    assert flips(1.0) >= 20
    assert flips(KEEP) == 0


def test_every_random_start_reaches_the_shape():
    """The continuous law (small Euler steps, the array tier) from 400 random starts."""
    rng = np.random.default_rng(12)
    p = rng.uniform(-10.0, 10.0, (400, 4, 2))
    mirror = np.zeros((400, 4))
    for _ in range(400):
        u, mirror = aligned_velocity(p, SHAPE, mirror, KEEP)
        p = p + 0.1 * u
    err = np.max(np.abs(distance_errors(p, PAPER_D2)), axis=-1)
    assert np.all(err < 1e-9), np.sort(err)[-5:]
    assert np.all(mirror == mirror[:, :1])            # every agent took the same image
    np.testing.assert_allclose(pairwise_squared_distances(p[0]), PAPER_D2, rtol=1e-9)


# --- in the model and the nodes -----------------------------------------------------------

def _centralised(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                    record=True, headings=cfg.sim.headings)


ALIGNED = {'control_law': 'aligned', 'gain': 20.0, 'convergence_tolerance': 0.0,
           'max_steps': 150, 'headings': [0.3, -1.2, 2.5, 0.9]}


@pytest.mark.parametrize('case', ['single_integrator', 'unicycle_filter'])
def test_aligned_lockstep_equals_the_centralised_model_at_any_heading(ros_context, case):
    """
    Five processes against the model, each agent in its own frame (headings 0.3 to 2.5 rad).

    The model of single integrators has no frames at all, so equal to it the run does not
    depend on the headings; unicycles turn, with the filter active on the way.
    """
    extra = ({'kinematics': 'unicycle', 'max_speed': 0.5, 'max_turn_rate': 2.0,
              'safety_distance': 2.0, 'max_steps': 1000} if case == 'unicycle_filter' else {})
    params = paper_params(**{**ALIGNED, **extra})
    ref = _centralised(params)
    assert np.max(np.abs(ref.distance_errors)) < 1e-9                 # there, and held
    if extra:
        assert ref.safety['safety_active_steps'] > 100
        assert ref.safety['min_separation'] >= 2.0 * (1 - 1e-9)
    run = run_system(ros_context, params, timeout=120)
    assert run.summary['control_law'] == 'aligned'
    assert run.summary['steps'] == params['max_steps']
    np.testing.assert_allclose(run.trajectory[:, 2:10], ref.trajectory[:, :8], rtol=0, atol=1e-6)


def test_its_rate_is_the_gain_on_every_mode_and_euler_is_bounded():
    from k4_formation_agent.core.linearization import linearize
    lin = linearize(parse(paper_params(**ALIGNED)).spec)
    assert lin.lambda_min == pytest.approx(1.0, rel=1e-6)
    assert lin.lambda_max == pytest.approx(1.0, rel=1e-6)
    assert config_warnings(parse(paper_params(**ALIGNED)).spec, 0.01) == []


def test_bad_values_for_the_aligned_law_are_refused():
    with pytest.raises(ConfigError, match='^preconditioner: jacobi does not apply to '
                                          'control_law: aligned'):
        parse(paper_params(**ALIGNED, preconditioner='jacobi'))
    with pytest.raises(StabilityError, match='dt'):
        euler_stability(parse(paper_params(**{**ALIGNED, 'gain': 200.0})).spec, 0.01)


@pytest.mark.parametrize('limits', [{}, {'max_speed': 1.0},
                                    {'max_speed': 1.0, 'safety_distance': 1.1}])
def test_the_basin_kernel_steps_the_aligned_law_as_the_model_does(limits):
    """Compiled, and as Python (numba absent), the kernel's steps are the model's."""
    spec = replace(parse(paper_params(**ALIGNED)).spec, **limits)
    p0 = safe_starts(np.random.default_rng(1), 6, 1.2, 4.0)
    mirror, slow = np.zeros((6, 4)), np.zeros((6, 4))
    q = integrate_batch(spec, p0, np.zeros(6), 0.01 * spec.gain, 300, None, None, None, mirror)[0]
    q2 = jit.integrate(spec, p0, np.zeros(6), 0.01 * spec.gain, 300, None, np.zeros((6, 4)),
                       None, slow, compiled=False)[0]
    ref = np.array([simulate(spec, p, 0.0, 0.01, 300, 0.0).positions for p in p0])
    np.testing.assert_allclose(q, ref, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(slow, mirror)
    assert np.all(np.abs(mirror) == 1)
    res = classify(spec, p0, np.zeros(6), 1e-4, step=0.01 * spec.gain, max_move=None)
    assert np.all(res.outcome == CONVERGED)


def test_a_sweeps_gain_margin_is_the_aligned_laws_own():
    """``gain: margin 1`` is dt x gain x lambda_max = 1 with the aligned law's lambda (1)."""
    from k4_formation_sim.sweepfile import _resolve
    spec = parse(paper_params(**ALIGNED)).spec
    assert _resolve('gain', 'margin 1', spec, 0.01) == pytest.approx(100.0, rel=1e-6)


def test_the_delayed_loop_runs_the_aligned_law_as_the_model_does(ros_context):
    """
    A 5-step loop (50 ms), each agent predicting its own motion: unicycles, the filter on.

    The nodes in lockstep equal the delayed model, which arrives within 1.2 x the steps of
    the loop without delay (measured: 699 against 691).
    """
    params = paper_params(**{**ALIGNED, 'kinematics': 'unicycle', 'max_speed': 0.5,
                             'max_turn_rate': 2.0, 'safety_distance': 2.0, 'max_steps': 2000,
                             'loop_delay_steps': 5, 'convergence_tolerance': 1e-3})
    ref = _centralised(params)
    prompt = _centralised({**params, 'loop_delay_steps': 0})
    assert ref.converged and prompt.converged and ref.steps <= 1.2 * prompt.steps
    run = run_system(ros_context, params, timeout=120)
    s = run.summary
    assert s['converged'] and s['steps'] == ref.steps and s['loop_delay_steps'] == 5
    np.testing.assert_allclose(run.trajectory[:, 2:10], ref.trajectory[:, :8], rtol=0,
                               atol=1e-9 * parse(params).spec.scale)


@pytest.mark.realtime
@pytest.mark.slow
def test_a_real_time_loop_of_50_plus_50_ms_arrives_within_1_2_x_the_prompt_steps(tmp_path):
    """
    Unicycles with the filter at 50 Hz: 50 ms to each measurement and 50 ms to each command
    (+- 5 ms each), 10 % of the measurements lost; every agent predicts its own motion.

    Measured: 696 steps, twice, against 691 for the model without delay; the closest
    approach 1.984 m at D = 2 m: a delay lets a pair pass within D by up to 2 v_max tau
    (docs/safety.md's bound: 0.1 m here).
    """
    faults = dict(lockstep=False, rate_hz=50.0, measurement_delay=0.05, measurement_jitter=0.005,
                  command_delay=0.05, command_jitter=0.005, measurement_drop=0.1,
                  command_timeout=0.5, input_timeout=1.0, seed=4)
    robots = {**ALIGNED, 'kinematics': 'unicycle', 'max_speed': 0.5, 'max_turn_rate': 2.0,
              'safety_distance': 2.0, 'max_steps': 3000, 'convergence_tolerance': 1e-3}
    prompt = _centralised(paper_params(**robots))
    assert prompt.converged
    cfg = write_config(tmp_path, 'rt.yaml', **robots, **faults)
    summary = tmp_path / 'rt.json'
    proc = run_script(['./run_formation.sh', '--config', cfg, '--summary', str(summary),
                       '--no-trajectory', '--timeout', '90'], timeout=150)
    assert summary.exists(), proc.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert proc.returncode == 0 and s['converged'], s['note']
    assert s['steps'] <= 1.2 * prompt.steps, (s['steps'], prompt.steps)
    assert s['loop']['agent_1']['loop_delay_ms']['p50'] >= 40       # 4 ticks or more of loop
    assert s['min_separation'] >= 2.0 - 2 * 0.5 * 0.1
