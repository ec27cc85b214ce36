"""The hybrid law: c* from the critical points of v, the certified switch, distributed = model."""

import json

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.critical import (find_critical_points, gradient_potential,
                                              potential_gradient_hessian)
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import simulate
from k4_testing import PAPER_D2, paper_params, run_system


def centralised(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True,
                    headings=cfg.sim.headings)


def _saddle_start():
    """Positions near the paper example's lowest incorrect critical point (v = 81.6)."""
    from k4_formation_agent.core.geometry import classical_mds
    c = find_critical_points(PAPER_D2).incorrect[0]
    p = classical_mds(np.array(c.distances) ** 2)
    return (p + 0.01 * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])).ravel().tolist()


def test_paper_example_critical_value_matches_the_measurement():
    search = find_critical_points(PAPER_D2)
    assert search.critical_value == pytest.approx(81.6, abs=0.05)     # the documented figure
    assert search.starts >= 400 and len(search.points) >= 5
    correct = [c for c in search.points if c.correct]
    assert len(correct) == 1 and correct[0].value < 1e-20 and correct[0].inertia == (0, 3, 5)
    # each a genuine critical point of v, classified (the all-at-one-point one, v = 404.75,
    # has only the two translations as zero modes)
    for c in search.incorrect:
        assert c.value >= search.critical_value and sum(c.inertia) == 8 and c.inertia[1] >= 2


@pytest.mark.parametrize('start', ['paper', 'saddle', 'unicycle'])
def test_hybrid_lockstep_equals_the_centralised_model_switch_step_included(ros_context, start):
    extra = {'saddle': {'initial_positions': _saddle_start()},
             'unicycle': {'kinematics': 'unicycle', 'max_speed': 0.5, 'max_turn_rate': 2.0}
             }.get(start, {})
    params = paper_params(control_law='hybrid', convergence_tolerance=0.0, max_steps=400,
                          **extra)
    ref = centralised(params)
    assert ref.switched_at_step is not None and 0 < ref.switched_at_step < 400
    run = run_system(ros_context, params, timeout=120)
    s = run.summary
    assert s['control_law'] == 'hybrid' and s['steps'] == 400
    assert s['switched_at_step'] == ref.switched_at_step
    assert s['switch_level'] == pytest.approx(81.583, abs=1e-3) and s['switch_margin'] == 0.9
    assert run.trajectory.shape == (401, 22)
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.trajectory[:, 21], ref.trajectory[:, 13])   # the law
    k = ref.switched_at_step
    assert run.trajectory[k - 1, 21] == 0.0 and run.trajectory[k, 21] == 1.0
    assert np.all(run.trajectory[k:, 10] == run.trajectory[k, 10])    # z frozen after it


def test_hybrid_config_resolves_c_star_or_takes_it_given():
    spec = parse(paper_params(control_law='hybrid')).spec
    assert spec.hybrid and spec.virtual_index == 3           # the virtual phase first
    assert spec.critical_value == pytest.approx(81.583, abs=1e-3)
    assert spec.switch_potential == pytest.approx(0.9 * spec.critical_value)
    given = parse(paper_params(control_law='hybrid', critical_value=50.0,
                               switch_margin=0.5)).spec
    assert given.critical_value == 50.0 and given.switch_potential == 25.0


@pytest.mark.parametrize('margin', [0.0, 1.5, -0.2])
def test_switch_margin_outside_0_1_is_refused(margin):
    with pytest.raises(ConfigError, match='switch_margin'):
        parse(paper_params(control_law='hybrid', switch_margin=margin))


def test_hybrid_is_refused_where_no_incorrect_critical_point_is_found(monkeypatch):
    from k4_formation_agent.core import checks, critical
    monkeypatch.setattr(checks, 'find_critical_points',      # the search the checks run
                        lambda d2: critical.CriticalSearch(536, ()))
    with pytest.raises(ConfigError, match=r'control_law: hybrid needs an incorrect critical '
                                          r'point .* none was found from 536 starts'):
        parse(paper_params(control_law='hybrid'))


def test_dt_past_the_certified_bound_is_warned_with_the_largest_safe_dt():
    from k4_formation_agent.core.checks import config_warnings
    from k4_formation_agent.core.linearization import hybrid_dt_bound
    spec = parse(paper_params(control_law='hybrid')).spec
    curvature, dt_max = hybrid_dt_bound(spec)
    # the bound is real: below the level there are points of that curvature
    assert curvature > 144.0 and dt_max == pytest.approx(2.0 / curvature)
    assert any('largest safe dt' in w for w in config_warnings(spec, 1.01 * dt_max))
    assert not any('largest safe dt' in w for w in config_warnings(spec, 0.99 * dt_max))
    # ... and v keeps falling under the gradient law's Euler steps below the level there
    p = np.array(_saddle_start()).reshape(4, 2)
    res = simulate(spec, p, 1.0, 0.99 * dt_max, 3000, 1e-9, record=True)
    k = res.switched_at_step
    v = gradient_potential(res.trajectory[k:, :8].reshape(-1, 4, 2), PAPER_D2)
    assert np.all(np.diff(v) <= 1e-12)


def test_the_model_switches_once_from_the_step_after_v_falls_below_the_level():
    spec = parse(paper_params(control_law='hybrid')).spec
    cfg = parse(paper_params(control_law='hybrid'))
    res = simulate(spec, cfg.sim.initial_positions, 1.0, 0.01, 20000, 1e-3, record=True)
    v = gradient_potential(res.trajectory[:, :8].reshape(-1, 4, 2), PAPER_D2)
    k = res.switched_at_step
    assert np.all(v[:k - 1] >= spec.switch_potential) and v[k - 1] < spec.switch_potential
    law = res.trajectory[:, 13]
    assert np.all(law[:k] == 0.0) and np.all(law[k:] == 1.0)      # once, for good


def test_basin_study_of_the_hybrid_law_converges_everywhere_and_reports_the_switch(tmp_path):
    from k4_formation_sim.basin_study import main as basin_main
    from k4_testing import PAPER_YAML
    out = tmp_path / 'b.json'
    assert basin_main(['--config', PAPER_YAML, '--law', 'all', '--samples', '1000',
                       '--json', str(out)]) == 0
    res = json.loads(out.read_text())
    assert res['hybrid']['converged_fraction'] == 1.0
    assert res['hybrid']['switched_fraction'] == 1.0
    # the hybrid settles about as fast as the gradient law, far faster than the virtual law
    med = {law: res[law]['median_settling_time'] for law in ('gradient', 'virtual', 'hybrid')}
    assert med['hybrid'] < 1.2 * med['gradient'] and med['hybrid'] < med['virtual'] / 3


def test_analyze_reports_the_critical_points_and_the_hybrid_steps(tmp_path):
    from k4_formation_sim.analyze import main as analyze_main
    from k4_testing import PAPER_YAML
    out = tmp_path / 'a.json'
    assert analyze_main(['--config', PAPER_YAML, '--json', str(out)]) == 0
    hy = json.loads(out.read_text())['hybrid']
    assert hy['critical_value'] == pytest.approx(81.583, abs=1e-3) and hy['starts'] == 536
    assert len(hy['critical_points']) >= 5
    for c in hy['critical_points']:
        assert len(c['distances']) == 6 and c['v'] >= hy['critical_value']
        assert sum(c['hessian_inertia'].values()) == 8
    assert hy['simulated']['converged'] and hy['simulated']['steps'] == 27
    assert hy['simulated']['switched_at_step'] == 6


def test_plot_marks_the_switch(tmp_path):
    from k4_formation_sim.plots import plot_run
    from k4_formation_sim.recording import Trajectory
    cfg = parse(paper_params(control_law='hybrid'))
    res = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 200, 1e-3, record=True)
    traj = Trajectory()
    for k, row in enumerate(res.trajectory):
        p = row[:8].reshape(4, 2)
        traj.append(k, 0.01 * k, p, row[8], np.zeros(6) + 1e-3, row[9:13], row[13])
    png = tmp_path / 'h.png'
    plot_run(traj.array(), str(png), 'hybrid', 3)
    assert png.stat().st_size > 10_000


def test_edge_potential_and_law_flag_messages_round_trip():
    from geometry_msgs.msg import PointStamped
    from k4_formation_msgs_py import conversions as conv
    from rclpy.serialization import deserialize_message
    data = conv.edge_potential_to_cdr(2, 12.5, 123)
    msg = deserialize_message(data, PointStamped)
    assert msg.header.frame_id == 'agent_2' and msg.point.x == 12.5
    assert conv.edge_potential_from_cdr(data) == (2, 123, 12.5)
    with pytest.raises(conv.MessageError, match='>= 0'):
        conv.edge_potential_from_cdr(conv.edge_potential_to_cdr(2, -1.0, 0))
    z = conv.virtual_z_to_cdr(4, 1.5, 77, gradient=True)
    assert conv.virtual_z_law_from_cdr(z, 4) == (77, 1.5, True)
    assert conv.virtual_z_from_cdr(z, 4) == (77, 1.5)
    assert deserialize_message(z, PointStamped).point.x == 1.0
    assert conv.virtual_z_law_from_cdr(conv.virtual_z_to_cdr(4, 1.5, 77), 4)[2] is False


def test_the_agents_shares_sum_to_twice_the_potential():
    from k4_formation_agent.core.geometry import EDGES, neighbours
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 2))
    total = 0.0
    for i in range(4):
        rel = np.array([p[j] - p[i] for j in neighbours(i)])
        d2 = [PAPER_D2[EDGES.index(tuple(sorted((i, j))))] for j in neighbours(i)]
        e = np.sum(rel * rel, axis=1) - d2
        total += 0.25 * float(e @ e)
    assert 0.5 * total == pytest.approx(float(gradient_potential(p, PAPER_D2)))


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['--lockstep',
                                  pytest.param('--realtime', marks=pytest.mark.realtime)])
def test_run_formation_runs_the_hybrid_config(tmp_path, mode):
    import os
    from k4_testing import ROOT, run_script
    summary, png = tmp_path / 's.json', tmp_path / 'run.png'
    cfg = os.path.join(ROOT, 'config', 'paper_example_hybrid.yaml')
    proc = run_script(['./run_formation.sh', '--config', cfg, mode, '--summary', str(summary),
                       '--plot', str(png)], timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(summary.read_text())
    assert s['converged'] and s['control_law'] == 'hybrid'
    assert 0 < s['switched_at_step'] < s['steps'] and s['switch_margin'] == 0.9
    traj = np.loadtxt(str(summary).replace('.json', '_trajectory.csv'), delimiter=',',
                      skiprows=1)
    law = traj[:, 21]
    assert law[0] == 0.0 and law[-1] == 1.0
    assert int(traj[np.argmax(law == 1.0), 0]) == s['switched_at_step']
    if mode == '--lockstep':
        ref = centralised(paper_params(control_law='hybrid', dt=0.008))
        assert s['steps'] == ref.steps and s['switched_at_step'] == ref.switched_at_step
    assert png.stat().st_size > 10_000


def test_rounded_distances_under_the_hybrid_law_are_judged_against_the_gradient_fit():
    from k4_formation_agent.core.checks import fit_tolerance
    from k4_formation_agent.core.linearization import law_fit
    d = [round(float(x), 2) for x in np.sqrt(PAPER_D2)]
    params = paper_params(control_law='hybrid', desired_distances=d, convergence_tolerance=1e-6)
    del params['desired_squared_distances']
    cfg = parse(params)
    final = law_fit(cfg.spec.with_law(ControlLaw.GRADIENT))[2]
    assert cfg.sim.convergence_tolerance == pytest.approx(1.1 * final)
    res = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.008, 20000,
                   cfg.sim.convergence_tolerance)
    assert res.converged and res.switched_at_step is not None
    assert fit_tolerance(cfg.spec, 1.0)[1] is None          # a large tolerance stays as it is


@pytest.mark.realtime
def test_real_time_switch_is_never_decided_on_stale_shares(ros_context):
    """The virtual agent uses the others' latest shares only if at most 2 steps old."""
    from k4_formation_agent.agent_node import AGENT_KEYS, AgentNode
    from k4_formation_agent.switch import HybridSwitch, SHARE_MAX_AGE_STEPS
    from k4_formation_msgs_py import topics
    from rclpy.parameter import Parameter
    params = paper_params(control_law='hybrid', lockstep=False)
    keys = {k: v for k, v in params.items() if k in AGENT_KEYS}
    node = AgentNode(context=ros_context, namespace=topics.agent_namespace(4),
                     parameter_overrides=[Parameter(k, value=v) for k, v in
                                          {**keys, 'agent_id': 4}.items()])
    try:
        sent = []
        node._publish_z = lambda z, stamp, gradient=False: sent.append((stamp, gradient))
        dt = node._dt_ns
        k = 100 * dt
        # the node's switch decides in real time, at the spec's level
        assert not node.switch.lockstep
        assert node.switch.level == parse(params).spec.switch_potential

        def decide(share_age_steps):
            node.switch = HybridSwitch(4, dt, node.switch.level, lockstep=False)
            for i in (1, 2, 3):
                node.switch.other(i, k - share_age_steps * dt, 0.0, None)
            node._publish_decision(node.switch.own(k, 0.0, 1.0))
            return sent[-1]
        # shares of v = 0 (far below the level): fresh ones switch, stale ones do not
        assert decide(SHARE_MAX_AGE_STEPS) == (k + dt, True)
        assert decide(SHARE_MAX_AGE_STEPS + 1) == (k + dt, False)
    finally:
        node.destroy_node()


def test_the_basin_follows_a_slow_virtual_phase_to_the_budget_not_four_doublings():
    """A switching law's horizon follows the gradient law; a virtual phase far slower than
    it (the paper's shape with agent 2 virtual: kappa 1e4) is followed to the step budget."""
    from k4_formation_agent.core.basin import (classify, CONVERGED, DEFAULT_MARGIN,
                                               horizon_steps_needed, UNSETTLED)
    spec = parse(paper_params(control_law='hybrid', virtual_agent=2)).spec
    rng = np.random.default_rng(3)
    p0 = rng.uniform(-4.0, 4.0, (12, 4, 2))
    z0 = np.full(12, spec.alpha)
    tol = 1e-3
    e0 = max(float(np.max(np.abs(np.linalg.norm(p[:, None] - p[None], axis=-1)[
        np.triu_indices(4, 1)] - np.sqrt(spec.d2)))) for p in p0)
    base = horizon_steps_needed(spec, e0, tol, DEFAULT_MARGIN)
    short = classify(spec, p0, z0, tol, max_extensions=4, max_horizon_steps=1.01 * base)
    assert short.fraction(UNSETTLED) > 0           # the gradient law's horizon is not enough
    full = classify(spec, p0, z0, tol, max_extensions=0, max_horizon_steps=4e6)
    assert full.fraction(CONVERGED) == 1.0   # no doublings asked, yet followed to the budget
