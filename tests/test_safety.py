"""Safety: the filter is exact, keeps every pair apart, keeps the laws descending; deadlocks."""

import math
from dataclasses import replace

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.geometry import classical_mds, pairwise_squared_distances
from k4_formation_agent.core.laws import centralized_velocity, ControlLaw, potential
from k4_formation_agent.core.model import simulate, step
from k4_formation_agent.core.safety import (barrier_bounds, escape_nominal, filter_command,
                                            filter_commands, least_violation, safe_commands)
from k4_formation_agent.core.separation import pair_distances
from k4_formation_agent.core.spec import FormationSpec
from k4_testing import PAPER_D2, paper_params, safe_starts
from k4_testing import random_filter_instances as _random_instances

NBR = np.array([[j for j in range(4) if j != i] for i in range(4)])
#: A shape where the filter holds pairs: agents 3 and 4 close together (d34 = 0.79 m); with
#: D = 0.75 d_min the gradient law stalls from about half of the random starts.
HARD_D2 = pairwise_squared_distances(classical_mds(
    np.array([4.7002, 17.4958, 17.343, 27.1899, 23.6417, 0.6294])))
#: ... and one such start (gradient law, no escape: held from step 159 on).
HARD_START = np.array([[-0.013, -0.038], [0.001, 2.751], [-0.9, -1.657], [0.133, 0.847]])


# --- the QP ------------------------------------------------------------------------------------

def test_the_filter_equals_quadprog_on_10000_random_instances():
    quadprog = pytest.importorskip('quadprog')
    u, rel = _random_instances(10000)
    d, gamma = 0.6, 40.0
    res = filter_commands(u, rel, d, gamma)
    b = barrier_bounds(rel, d, gamma)
    solved = 0
    for n in range(len(u)):
        try:
            ref = quadprog.solve_qp(np.eye(2), u[n], -rel[n].T, -b[n])[0]
        except ValueError:                  # quadprog: the constraints are inconsistent
            assert res.infeasible[n]
            continue
        assert not res.infeasible[n]
        solved += 1
        scale = max(1.0, np.linalg.norm(u[n]))
        assert np.linalg.norm(res.command[n] - ref) <= 1e-8 * scale, n
    assert solved > 9000 and np.sum(res.infeasible) > 100      # both kinds were exercised


def test_the_kkt_conditions_hold_to_rounding():
    u, rel = _random_instances(10000, seed=1)
    d, gamma = 0.6, 40.0
    res = filter_commands(u, rel, d, gamma)
    b = barrier_bounds(rel, d, gamma)
    for n in np.flatnonzero(~res.infeasible):
        x, a = res.command[n], rel[n]
        scale = np.linalg.norm(a, axis=1) * (np.linalg.norm(x) + np.linalg.norm(u[n])) + abs(
            b[n])
        slack = a @ x - b[n]
        assert np.all(slack <= 1e-9 * scale)                     # primal feasible
        active = slack >= -1e-7 * scale
        # stationarity: u - x = sum lambda_j a_j with lambda >= 0 on the active constraints
        if not np.any(active):
            assert np.allclose(x, u[n], atol=1e-12 * np.linalg.norm(u[n]))
            continue
        lam = np.linalg.lstsq(a[active].T, u[n] - x, rcond=None)[0]
        assert np.all(lam >= -1e-7 * max(1.0, np.abs(lam).max())), (n, lam)
        assert np.allclose(a[active].T @ lam, u[n] - x, atol=1e-7 * max(1, np.linalg.norm(u[n])))


def test_one_by_one_equals_the_batch():
    u, rel = _random_instances(2000, seed=2)
    res = filter_commands(u, rel, 0.6, 40.0)
    for n in range(len(u)):
        cmd, active, infeasible = filter_command(u[n], rel[n], 0.6, 40.0)
        np.testing.assert_allclose(cmd, res.command[n], rtol=1e-9, atol=1e-12)
        assert (active, infeasible) == (bool(res.active[n]), bool(res.infeasible[n]))
    for esc in ('tangent', 'slide', 'orbit', 'pass'):     # the plain-Python path equals the batch's
        batch = escape_nominal(u, rel, 0.6, 40.0, esc)
        one = np.array([escape_nominal(u[n], rel[n], 0.6, 40.0, esc) for n in range(len(u))])
        np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-12)


def test_infeasible_sets_get_the_least_violating_command():
    """Neighbours closer than D on both sides: the largest violation is as small as it can be."""
    rng = np.random.default_rng(3)
    d, gamma = 1.0, 40.0
    for _ in range(200):
        rel = rng.normal(size=(3, 2)) * 0.5          # neighbours inside D, all around
        u = rng.normal(size=2)
        cmd, active, infeasible = filter_command(u, rel, d, gamma)
        if not infeasible:
            continue
        b = barrier_bounds(rel, d, gamma)
        norms = np.linalg.norm(rel, axis=1)
        worst = np.max((rel @ cmd - b) / norms)
        s_star = least_violation(rel[None], b[None])[0]
        assert worst == pytest.approx(s_star, rel=1e-6, abs=1e-9)
        trials = cmd + rng.normal(size=(2000, 2)) * 0.3
        assert np.all(np.max((trials @ rel.T - b) / norms, axis=1) >= s_star - 1e-9)


def test_the_filter_is_rotation_invariant():
    u, rel = _random_instances(500, seed=4)
    res = filter_commands(u, rel, 0.6, 40.0)
    for theta in (0.3, -2.1, math.pi):
        c, s = math.cos(theta), math.sin(theta)
        rot = np.array([[c, -s], [s, c]])
        turned = filter_commands(u @ rot.T, rel @ rot.T, 0.6, 40.0)
        np.testing.assert_allclose(turned.command, res.command @ rot.T, atol=1e-9)
        for esc in ('tangent', 'slide', 'orbit', 'pass'):
            a = safe_commands(u, rel, 0.6, 40.0, esc).command
            b = safe_commands(u @ rot.T, rel @ rot.T, 0.6, 40.0, esc).command
            np.testing.assert_allclose(b, a @ rot.T, atol=1e-9)


def test_one_filter_call_costs_well_below_a_message():
    """Measured, not timed: the plain-Python path does no numpy per call (well below 100 us)."""
    import time
    u, rel = _random_instances(2000, seed=5)
    t0 = time.process_time()
    for n in range(len(u)):
        filter_command(u[n], rel[n], 0.6, 40.0)
    per_call = (time.process_time() - t0) / len(u)
    assert per_call < 1e-3        # generous (load); bench_safety.py prints the figure


# --- what it guarantees ------------------------------------------------------------------------

@pytest.mark.parametrize('law', ['gradient', 'virtual'])
@pytest.mark.parametrize('max_speed', [0.0, 0.5])
def test_no_pair_ever_comes_closer_than_d_single_integrators(law, max_speed):
    """gamma dt <= 1: h(k+1) >= (1 - gamma dt) h(k), so from h >= 0 no pair goes below D."""
    d = 0.75 * math.sqrt(PAPER_D2.min())
    spec = FormationSpec(PAPER_D2, law=ControlLaw(law), safety_distance=d, safety_gain=100.0,
                         max_speed=max_speed)
    p = safe_starts(np.random.default_rng(0), 300, d)
    z = np.ones(300)
    closest = np.inf
    for _ in range(400):                      # gamma dt = 1, the bound itself
        out = step(spec, p, np.zeros((300, 4)), z, 0.01)
        p, z = out.robots, out.z
        closest = min(closest, float(np.min(pair_distances(p))))
    assert closest >= d * (1 - 1e-12), closest / d
    assert closest <= d * 1.01                # pairs did reach the barrier: the test bites


def test_without_the_filter_pairs_come_closer():
    """The same starts without the filter: some pair goes well below D (the filter's reason)."""
    d = 0.75 * math.sqrt(PAPER_D2.min())
    spec = FormationSpec(PAPER_D2, law=ControlLaw.GRADIENT)
    p = safe_starts(np.random.default_rng(0), 300, d)
    closest = np.inf
    for _ in range(400):
        p = step(spec, p, np.zeros((300, 4)), 0.0, 0.01).robots
        closest = min(closest, float(np.min(pair_distances(p))))
    assert closest < 0.5 * d


@pytest.mark.parametrize('law', ['gradient', 'virtual'])
def test_the_filtered_law_never_raises_its_potential(law):
    """u* is the projection of u onto a convex set holding 0: grad V . u* <= -|u*|^2 <= 0."""
    d = 0.75 * math.sqrt(PAPER_D2.min())
    spec = FormationSpec(PAPER_D2, law=ControlLaw(law), safety_distance=d, safety_gain=40.0,
                         deadlock_escape='none')          # the filter alone
    rng = np.random.default_rng(6)
    p = safe_starts(rng, 2000, d)
    z = rng.uniform(0.2, 2.0, 2000)
    u, _ = centralized_velocity(p, z, spec.target_d2, spec.virtual_index)   # -grad V
    rel = p[:, NBR, :] - p[:, :, None, :]
    res = filter_commands(u, rel, d, 40.0)
    rate = np.sum(-u * res.command, axis=(1, 2))                # dV/dt from the planar part
    assert np.all(rate <= -np.sum(res.command ** 2, axis=(1, 2)) + 1e-9)
    assert np.any(res.active)
    # and along a filtered run with a small step the potential falls at every step
    q, zq = p[:50], z[:50]
    v0 = potential(q, zq, spec.target_d2, spec.virtual_index)
    for _ in range(300):
        out = step(spec, q, np.zeros((50, 4)), zq, 0.001)
        q, zq = out.robots, out.z
        v1 = potential(q, zq, spec.target_d2, spec.virtual_index)
        assert np.all(v1 <= v0 * (1 + 1e-12) + 1e-12)
        v0 = v1


def test_the_escape_terms_change_nothing_when_no_constraint_binds():
    u, rel = _random_instances(3000, seed=7)
    b = barrier_bounds(rel, 0.6, 40.0)
    free = np.all(np.einsum('njd,nd->nj', rel, u) <= b, axis=1)
    assert free.sum() > 100
    for esc in ('tangent', 'slide', 'orbit', 'pass'):
        out = escape_nominal(u, rel, 0.6, 40.0, esc)
        np.testing.assert_array_equal(out[free], u[free])
        assert not np.allclose(out[~free], u[~free])


def test_pass_goes_around_on_the_side_its_nominal_leans_to_and_orbit_always_right():
    """A nominal crossing the neighbour's line to the left: pass follows it, orbit turns right."""
    d, gamma = 0.6, 40.0
    rel = np.array([[0.7, 0.0], [-5.0, 3.0], [-5.0, -3.0]])      # one neighbour close ahead
    allowed = 0.25 * gamma * (0.7 ** 2 - d ** 2) / 0.7
    for lean in (0.5, -0.5, 0.0):                                  # left, right, head-on
        u = np.array([4.0, 4.0 * lean])
        speed = float(np.hypot(*u))
        out = escape_nominal(u, rel, d, gamma, 'pass')
        side = 1.0 if lean > 0 else -1.0                           # +y is the left here
        assert out == pytest.approx([allowed, side * speed], rel=1e-12)
        assert escape_nominal(u, rel, d, gamma, 'orbit')[1] == pytest.approx(-speed)
        batch = escape_nominal(u[None], rel[None], d, gamma, 'pass')[0]
        np.testing.assert_allclose(batch, out, rtol=1e-12)
        mirrored = escape_nominal(u * [1, -1], rel * [1, -1], d, gamma, 'pass')
        if lean != 0.0:                             # a mirror image leans the other way
            np.testing.assert_allclose(mirrored, out * [1, -1], rtol=1e-12)


def test_orbit_goes_around_at_up_to_gamma_d_and_slide_at_a_quarter_of_it():
    """A held agent's sideways speed: its nominal speed, capped at gamma D (orbit), gamma D / 4."""
    d, gamma = 0.6, 40.0
    rel = np.array([[0.7, 0.0], [-5.0, 3.0], [-5.0, -3.0]])      # one neighbour close ahead
    for speed in (2.0, 10.0, 40.0):
        u = np.array([speed, 0.0])                                 # straight into it
        for esc, cap in (('slide', gamma * d / 4), ('orbit', gamma * d), ('pass', gamma * d)):
            out = escape_nominal(u, rel, d, gamma, esc)
            assert out[1] == pytest.approx(-min(speed, cap), rel=1e-12)   # to its right
            allowed = 0.25 * gamma * (0.7 ** 2 - d ** 2) / 0.7
            assert out[0] == pytest.approx(allowed, rel=1e-12)          # approach as allowed
            batch = escape_nominal(u[None], rel[None], d, gamma, esc)[0]
            np.testing.assert_allclose(batch, out, rtol=1e-12)


def test_orbit_is_the_default_escape():
    from k4_formation_agent.core.keys import key
    assert FormationSpec(PAPER_D2).deadlock_escape == 'orbit'
    assert key('deadlock_escape').default == 'orbit'
    assert parse(paper_params(safety_distance=0.5)).spec.deadlock_escape == 'orbit'


def test_safety_off_is_the_paper_case_exactly():
    cfg = parse(paper_params())
    off = parse(paper_params(safety_distance=0.0, deadlock_escape='slide'))
    a = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 400, record=True)
    b = simulate(off.spec, off.sim.initial_positions, 1.0, 0.01, 400, record=True)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.safety['safety_active_steps'] == 0 and a.deadlock is None


# --- deadlocks ---------------------------------------------------------------------------------

def test_the_model_detects_and_reports_a_deadlock():
    d = 0.75 * math.sqrt(HARD_D2.min())
    spec = FormationSpec(HARD_D2, law=ControlLaw.GRADIENT, safety_distance=d,
                         safety_gain=40.0, deadlock_escape='none')
    res = simulate(spec, HARD_START, 0.0, 0.01, 5000, 1e-4 * math.sqrt(HARD_D2.min()))
    assert not res.converged and res.deadlock is not None
    assert res.steps == res.deadlock['step'] < 1000          # ended there, not at max_steps
    assert res.deadlock['pairs'] == [[3, 4]]
    assert res.safety['min_separation'] >= d * (1 - 1e-12)


def test_the_slide_escape_resolves_that_deadlock_safely():
    d = 0.75 * math.sqrt(HARD_D2.min())
    spec = FormationSpec(HARD_D2, law=ControlLaw.GRADIENT, safety_distance=d,
                         safety_gain=40.0, deadlock_escape='slide')
    res = simulate(spec, HARD_START, 0.0, 0.01, 5000, 1e-4 * math.sqrt(HARD_D2.min()))
    assert res.converged and res.deadlock is None
    assert res.safety['min_separation'] >= d * (1 - 1e-12)
    assert res.safety['safety_active_steps'] > 0


@pytest.mark.parametrize('n', [60, 2100])       # all edges at once, and edge by edge
def test_the_basin_kernel_with_the_filter_equals_the_model(n):
    """integrate_batch's screened, gathered filter gives the model's steps (fixed step)."""
    from k4_formation_agent.core import batch
    d = 0.75 * math.sqrt(PAPER_D2.min())
    p0 = safe_starts(np.random.default_rng(3), n, d)
    assert (n > batch._EDGEWISE) == (n == 2100)
    for law in ('gradient', 'virtual'):
        for esc in ('none', 'slide', 'orbit'):
            spec = FormationSpec(PAPER_D2, law=ControlLaw(law), safety_distance=d,
                                 safety_gain=40.0, deadlock_escape=esc)
            p, z = p0.copy(), np.ones(n)
            held = 0
            for _ in range(150):
                out = step(spec, p, np.zeros((n, 4)), z, 0.002)
                held += int(np.sum(out.active))
                p, z = out.robots, out.z
            sep = np.full(n, np.inf)
            q, zq, _, _ = batch.integrate_batch(spec, p0, np.ones(n), 0.002, 150,
                                                separation=sep)
            assert held > 100, (law, esc)                     # the filter was at work
            np.testing.assert_allclose(q, p, rtol=0, atol=1e-9 * spec.scale)
            np.testing.assert_allclose(zq, z, rtol=0, atol=1e-9 * spec.scale)
            assert np.min(sep) >= d * (1 - 1e-12)


def test_the_basin_kernel_with_the_filter_and_a_limit_equals_the_model():
    """limit_first in the batch kernel as in the model, fixed step (single integrators; the
    unicycles' kernel, a continuous hand-point flow, equals numpy's in test_jit.py)."""
    from k4_formation_agent.core import batch
    d = 0.25 * math.sqrt(PAPER_D2.min())
    n = 60
    p0 = safe_starts(np.random.default_rng(4), n, d)
    for law in ('gradient', 'virtual'):
        spec = FormationSpec(PAPER_D2, law=ControlLaw(law), safety_distance=d,
                             safety_gain=40.0, max_speed=0.5)
        assert spec.limit_first
        p, z = p0.copy(), np.ones(n)
        for _ in range(150):
            out = step(spec, p, np.zeros((n, 4)), z, 0.002)
            p, z = out.robots, out.z
        q, zq, _, _ = batch.integrate_batch(spec, p0, np.ones(n), 0.002, 150)
        np.testing.assert_allclose(q, p, rtol=0, atol=1e-9 * spec.scale)
        np.testing.assert_allclose(zq, z, rtol=0, atol=1e-9 * spec.scale)


@pytest.mark.parametrize('kinematics', ['single_integrator', 'unicycle'])
def test_limited_commands_are_filtered_only_near_a_collision(kinematics):
    """With a limit the filter sees what the robot would do (limit_first): a command of at
    most v cannot reach a barrier of a pair farther than r* = 2v/gamma + sqrt((2v/gamma)^2 +
    D^2) apart, so the filter never acts there; closer, it does (the test bites)."""
    from k4_formation_agent.core.model import velocities
    d, gamma, vmax = 0.4, 40.0, 0.22
    spec = FormationSpec(PAPER_D2, safety_distance=d, safety_gain=gamma, max_speed=vmax,
                         kinematics=kinematics, hand_offset=0.05,
                         max_turn_rate=2.8 if kinematics == 'unicycle' else 0.0)
    speed = math.hypot(vmax, 0.05 * 2.8) if kinematics == 'unicycle' else vmax
    r_star = 2 * speed / gamma + math.sqrt((2 * speed / gamma) ** 2 + d * d)
    rng = np.random.default_rng(8)
    p = rng.uniform(-3, 3, (4000, 4, 2))
    theta = rng.uniform(-np.pi, np.pi, (4000, 4))
    sep = pair_distances(p).min(axis=-1)
    out = velocities(spec, p, np.ones(4000), theta)
    far, near = sep > r_star, (sep > d) & (sep < r_star)
    assert np.sum(far) > 1000 and np.sum(near) > 10
    assert not np.any(out.active[far])
    assert np.any(out.active[near])
    old = velocities(replace(spec, max_speed=0.0, max_turn_rate=0.0), p, np.ones(4000))
    assert np.sum(old.active[far]) > 100          # filtered before the limit: far too


def test_the_basin_study_tells_a_deadlock_from_a_convergence():
    from k4_formation_agent.core.basin import classify, CONVERGED, DEADLOCK
    d = 0.75 * math.sqrt(HARD_D2.min())
    tol = 1e-4 * math.sqrt(HARD_D2.min())
    for esc, expected in (('none', DEADLOCK), ('slide', CONVERGED), ('orbit', CONVERGED)):
        spec = FormationSpec(HARD_D2, law=ControlLaw.GRADIENT, safety_distance=d,
                             safety_gain=40.0, deadlock_escape=esc)
        res = classify(spec, HARD_START[None], np.zeros(1), tol)
        assert res.outcome[0] == expected, esc
        assert res.min_separation[0] >= d * (1 - 1e-12)


def test_the_basin_study_does_not_call_a_slow_escape_a_deadlock():
    """
    Held for 2 checks is not held for good: on this thin shape (``bench_safety.py``'s random
    shape 18, virtual law, ``slide``, D = 0.75 d_min) 98 of 100 starts converge; judged at 2
    checks in a row, 13 were called deadlocks, 11 of which escape later and converge.
    """
    import zlib
    from dataclasses import replace
    from k4_formation_agent.core.basin import classify, CONVERGED
    from k4_formation_agent.core.checks import parse_spec
    from k4_formation_sim.basin_study import safe_starts
    d2 = [24.09802395715002, 21.886193553770326, 2.303207856374096, 2.6421695920066006,
          23.28196667548694, 16.78843836521202]
    spec = replace(parse_spec({'desired_squared_distances': d2, 'alpha': 1.0}),
                   virtual_agent=3, alpha=3.535952823610879)
    d = 0.75 * spec.shortest_distance
    case = replace(spec, safety_distance=d, safety_gain=40.0, deadlock_escape='slide')
    p0 = safe_starts(np.random.default_rng(zlib.crc32(b'random 18 0.75')), 100,
                     1.5 * spec.scale, d)
    res = classify(case, p0, np.full(100, spec.alpha), 1e-4 * spec.shortest_distance)
    assert res.fraction(CONVERGED) >= 0.97
    assert res.min_separation.min() >= d * (1 - 1e-12)


def test_the_basin_study_counts_a_formation_that_chatters_in_place_as_a_deadlock():
    """
    With ``slide`` this start ends in a held formation whose commands swing back and forth.

    Its shape changes at every step at a few thousandths of the rate the law asks (above
    the deadlock ratio) and not at all over a check's chunk of steps: judged per step it
    stayed unsettled through every extension (the study's longest tail); judged over the
    chunk, as the simulator judges the motion made, it is a deadlock.
    """
    from k4_formation_agent.core.basin import classify, DEADLOCK
    from k4_formation_agent.core.batch import integrate_batch
    from k4_formation_agent.core.model import velocities
    from k4_formation_agent.core.separation import DEADLOCK_RATIO, shape_rate
    d = 0.75 * math.sqrt(PAPER_D2.min())
    spec = FormationSpec(PAPER_D2, safety_distance=d, safety_gain=40.0,
                         deadlock_escape='slide')
    start = np.array([[0.579, -5.52], [2.962, 0.446], [-1.989, 3.37], [-2.299, -0.543]])
    res = classify(spec, start[None], np.ones(1), 1e-4 * math.sqrt(PAPER_D2.min()))
    assert res.outcome[0] == DEADLOCK and res.extensions == 0
    q, z, _, _ = integrate_batch(spec, start[None], np.ones(1), 0.0034, 3000, 0.078)
    later = integrate_batch(spec, q, z, 0.0034, 500, 0.078)[0]
    np.testing.assert_allclose(pair_distances(later), pair_distances(q), atol=1e-6)
    asked = velocities(spec, q, z)
    rate = shape_rate(q, asked.vel, asked.u_z)
    assert np.any(asked.held) and rate[0] > DEADLOCK_RATIO * asked.nominal_rate[0]


# --- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize('override,key,fragment', [
    ({'safety_distance': -0.1}, 'safety_distance', '>= 0'),
    ({'safety_distance': 2.3}, 'safety_distance', 'shortest desired distance'),
    ({'safety_distance': 0.5, 'safety_gain': 0.0}, 'safety_gain', '> 0'),
    ({'safety_distance': 0.5, 'safety_gain': 150.0}, 'safety_gain', '<= 1'),
    ({'safety_distance': 0.5, 'deadlock_escape': 'jump'}, 'deadlock_escape', 'jump'),
    ({'safety_distance': 1.0, 'initial_positions': [0.5, -1.2, 1.0, -1.2, -1.0, 2.0, 3.5, -0.5]},
     'initial_positions', 'agents 1 and 2'),
])
def test_bad_safety_keys_give_one_line_naming_the_key(override, key, fragment, tmp_path):
    from k4_testing import run_script, write_config
    path = write_config(tmp_path, **override)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', path], timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and key in lines[0] and fragment in lines[0], lines
    assert 'Traceback' not in proc.stderr


# --- the distributed system --------------------------------------------------------------------

def _model(params):
    cfg = parse(params)
    return cfg, simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                         cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                         record=True, headings=cfg.sim.headings)


HARD_PARAMS = {'desired_squared_distances': [float(x) for x in HARD_D2], 'alpha': 1.0,
               'initial_positions': [float(x) for x in HARD_START.ravel()],
               'safety_distance': 0.75 * math.sqrt(float(HARD_D2.min())),
               'max_steps': 3000}


@pytest.mark.parametrize('law', ['gradient', 'virtual', 'hybrid'])
@pytest.mark.parametrize('kinematics', ['single_integrator', 'unicycle'])
def test_lockstep_with_the_filter_equals_the_model(ros_context, law, kinematics):
    """deadlock_escape none: every step of the five nodes equals the centralised model."""
    from k4_testing import run_system
    params = paper_params(**HARD_PARAMS, control_law=law, deadlock_escape='none',
                          kinematics=kinematics, headings=[0.3, -1.2, 2.5, 0.9])
    if kinematics == 'unicycle':
        params.update(max_speed=1.0, max_turn_rate=3.0, hand_offset=0.1)
    cfg, ref = _model(params)
    assert ref.safety['safety_active_steps'] > 0                 # the filter acted
    run = run_system(ros_context, params, timeout=90)
    traj = run.trajectory
    assert traj.shape[0] == ref.trajectory.shape[0]
    np.testing.assert_allclose(traj[:, 2:10], ref.trajectory[:, :8], atol=1e-6)
    if kinematics == 'unicycle':
        np.testing.assert_allclose(traj[:, 17:21], ref.trajectory[:, 9:13], atol=1e-6)
    s = run.summary
    assert s['converged'] == ref.converged and s['steps'] == ref.steps
    assert s['deadlock'] == ref.deadlock
    assert s['safety_active_steps'] == ref.safety['safety_active_steps']
    assert s['min_separation'] == pytest.approx(ref.safety['min_separation'], abs=1e-6)
    # The step of the closest approach: a pair the barrier holds at D sits there for many
    # steps, equal to rounding, and the nodes (each in its own frame) and the model (in the
    # world's) round differently, so which of the tied steps is the minimum is not defined
    # (measured: steps 136 and 125 here, for one pair held at D).  What is: the same pair,
    # and at the run's step the model is at its minimum too.
    at, ref_at = s['min_separation_at'], ref.safety['min_separation_at']
    assert at['pair'] == ref_at['pair']
    i, j = (k - 1 for k in at['pair'])
    model = ref.trajectory[at['step'], :8].reshape(4, 2)
    assert np.linalg.norm(model[i] - model[j]) == pytest.approx(ref.safety['min_separation'],
                                                               abs=1e-9)
    assert ('min_robot_separation' in s) == (kinematics == 'unicycle')


@pytest.mark.parametrize('escape', ['tangent', 'slide', 'orbit', 'pass'])
def test_every_escape_runs_the_same_in_the_nodes_as_in_the_model(ros_context, escape):
    """The start where the filter alone deadlocks (pair 3-4): with each escape the held agent
    moves off (the run leaves the filter-alone trajectory), and every step of the five nodes,
    each agent escaping in its own frame, equals the centralised model."""
    from k4_testing import run_system
    # 600 steps: the filter alone deadlocks at 158; tangent, slide and orbit arrive within
    # 110; pass, without the metric, goes round and round here (its chatter: docs/safety.md)
    params = paper_params(**{**HARD_PARAMS, 'max_steps': 600}, control_law='gradient',
                          deadlock_escape=escape, headings=[0.3, -1.2, 2.5, 0.9])
    _, ref = _model(params)
    _, alone = _model({**params, 'deadlock_escape': 'none'})
    k = min(len(ref.trajectory), len(alone.trajectory))
    assert np.max(np.abs(ref.trajectory[:k, :8] - alone.trajectory[:k, :8])) > 1e-3
    run = run_system(ros_context, params, timeout=90)
    assert run.trajectory.shape[0] == ref.trajectory.shape[0]
    np.testing.assert_allclose(run.trajectory[:, 2:10], ref.trajectory[:, :8], atol=1e-6)
    s = run.summary
    assert s['converged'] == ref.converged and s['steps'] == ref.steps
    assert s['deadlock'] == ref.deadlock
    assert s['safety_active_steps'] == ref.safety['safety_active_steps']


def test_a_deadlocked_run_ends_with_status_1_and_says_so(ros_context):
    from k4_testing import run_system
    params = paper_params(**HARD_PARAMS, control_law='gradient', deadlock_escape='none')
    run = run_system(ros_context, params, timeout=60)
    s = run.summary
    assert not s['converged'] and run.sim.exit_code() == 1
    assert s['deadlock']['pairs'] == [[3, 4]] and s['steps'] == s['deadlock']['step'] < 3000
    assert 'deadlock' in s['note']
    assert s['min_separation'] >= HARD_PARAMS['safety_distance'] * (1 - 1e-12)
    from k4_formation_agent.core.report import format_summary
    assert 'DEADLOCK at step' in format_summary(s)


def test_without_a_deadlock_the_summary_says_null(ros_context):
    from k4_testing import run_system
    run = run_system(ros_context, paper_params(), timeout=60)
    s = run.summary
    assert s['converged'] and s['deadlock'] is None
    assert s['safety_active_steps'] == 0 and s['min_separation'] > 1.0
    assert s['min_separation_at']['pair'] in ([1, 4], [3, 4], [1, 2], [1, 3], [2, 3], [2, 4])


def test_the_safe_paper_example_converges_with_its_bodies_apart():
    """config/paper_example_safe.yaml: unicycles of radius 0.11 m, hand offset 0.05 m."""
    import os
    from k4_formation_agent.core.checks import load
    from k4_testing import ROOT
    cfg = load(os.path.join(ROOT, 'config', 'paper_example_safe.yaml'))
    res = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, headings=cfg.sim.headings)
    assert res.converged
    assert res.safety['min_separation'] >= cfg.spec.safety_distance * 0.99
    assert res.safety['min_robot_separation'] > 2 * 0.11            # the bodies never touch


def test_a_speed_limited_formation_far_from_its_shape_is_slow_not_deadlocked():
    """The watch compares the motion with what the law asks within the robots' speed.

    The MuJoCo example's robots (0.11 m/s, 1.4 rad/s, D 0.4 m) on the kinematic model, from a
    start where the unlimited law asks about 1,000 times faster than the hand points can go:
    compared with the unlimited law, the watch declared a deadlock at step 100 (measured on
    30 of 100 random starts); the run converges.
    """
    import os
    from dataclasses import replace
    from k4_formation_agent.core.model import velocities
    from k4_formation_agent.core.rosyaml import load_yaml
    from k4_formation_agent.core.world import controlled_points
    from k4_testing import ROOT
    params = load_yaml(os.path.join(ROOT, 'config', 'paper_example_mujoco.yaml'))
    params.update(world='kinematic', max_steps=8000,
                  initial_positions=[0.612, 2.076, 1.878, 2.879, -1.643, 2.905, 1.013, -2.109],
                  headings=[-3.126, -1.64, -0.297, 0.867])
    cfg = parse(params)
    spec, sim = cfg.spec, cfg.sim
    points = controlled_points(sim.initial_positions, sim.headings, spec.kinematics,
                               spec.hand_offset)
    asked = float(velocities(spec, points, sim.initial_virtual_z).nominal_rate)
    unlimited = float(velocities(replace(spec, max_speed=0.0, max_turn_rate=0.0), points,
                                 sim.initial_virtual_z).nominal_rate)
    fastest = 2 * math.sqrt(6) * math.hypot(spec.max_speed, spec.hand_offset * spec.max_turn_rate)
    assert asked < fastest and unlimited > 1000 * asked     # 0.41 m/s against 456 m/s
    res = simulate(spec, sim.initial_positions, sim.initial_virtual_z, sim.dt, sim.max_steps,
                   sim.convergence_tolerance, headings=sim.headings)
    assert res.deadlock is None and res.converged, res.deadlock
