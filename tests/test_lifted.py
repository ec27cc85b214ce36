"""The lifted law: gradient first, lifted to the virtual law on a stall, distributed = model."""

from dataclasses import replace
import math
import re

import numpy as np
import pytest
from k4_formation_agent.core.analysis import time_lower_bound_opt
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.critical import find_critical_points
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.geometry import classical_mds
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.schedule import LIFT_DROP, LawSchedule
from k4_formation_agent.core.world import controlled_points
from k4_testing import PAPER_D2, paper_params, run_system

# A random shape of config/sweeps/arrival.yaml (seed 12, shape 5) at 0.5 m/s and D = 0.25 d_min
# with analyze's recommended virtual agent and alpha, gain margin 1, and one of the basin
# study's starts: the virtual law (and the hybrid, virtual first) lets z collapse to 1e-32
# while the filter and the limit hold the plane, and is not there after 20 T_opt.
SHAPE5 = {'desired_squared_distances': [25.217369702602195, 38.93335682953901,
                                        19.767513064653972, 1.5905260161737933,
                                        0.9217091121484619, 4.569525274882568],
          'desired_distances': None, 'alpha': 1.1725790135199072,
          'initial_virtual_z': 1.1725790135199072, 'virtual_agent': 2,
          'gain': 0.43387051120886955, 'safety_distance': 0.24, 'max_speed': 0.5,
          'initial_positions': [-5.5414, 3.6657, -1.2169, -1.2772, -5.6412, 2.1355,
                                4.1706, -4.2654]}
SHAPE5_T_OPT = 11.4506        # [s], time_lower_bound_opt of that start

# Random shape 3 of config/sweeps/arrival.yaml at 0.5 m/s, D = 0.75 d_min (0.906 m), the
# robots' default (analyze's per-agent gains at margin 1.5), basin sample 2: the filter holds
# a pair and the gradient law stalls; lifted there (step 601, the rule before the reach
# gate) the virtual law starved z against the same barrier and was not at the formation
# after 20 T_opt (10,432 steps); without the lift the gradient law slides off in 1,207.
SHAPE3 = {'desired_squared_distances': [20.884009798509904, 1.4602565245793901,
                                        7.385174656982475, 26.33797734654047,
                                        32.527086788831795, 2.4054948845559494],
          'desired_distances': None, 'alpha': 3.191281579415326,
          'initial_virtual_z': 3.191281579415326, 'virtual_agent': 3,
          'gain': 1.5630662891784495,
          'agent_gains': [1.0, 0.050000040254457125, 1.0, 0.6758380162714795],
          'safety_distance': 0.9063080574925431, 'max_speed': 0.5,
          'initial_positions': [-1.6869535226794543, -3.1911814462754173, 4.235991834112516,
                                -0.3044022304907976, -0.17030988860768126, 2.863728842646637,
                                -1.3473103474382766, -0.6323834106071233]}
SHAPE3_T_OPT = 5.2164         # [s]

# Random shape 16 of config/sweeps/arrival.yaml (the seed-12 draw, analyze's virtual agent and
# alpha) at 0.5 m/s and D = 0.25 d_min, the robots' law (lifted, preconditioner: jacobi, margin
# 1.5), basin sample 19 of the single integrators' cell.  With orbit it ends in a convoy:
# agents 1 and 4 held at D, agent 1 going round 4 to its right as fast as 4 runs away, all
# four at the speed limit in one direction and the shape frozen (a deadlock at step 1,825).
# With pass agent 1 goes round on its nominal's side, from step 876 on, and they arrive.
SHAPE16 = {'desired_squared_distances': [17.726218731203904, 27.685686280874553,
                                         0.2609396297297005, 1.1665302617397137,
                                         17.075857934030914, 27.08476716242121],
           'desired_distances': None, 'alpha': 1.668665113361284,
           'initial_virtual_z': 1.668665113361284, 'virtual_agent': 2,
           'control_law': 'lifted', 'preconditioner': 'jacobi', 'gain': 3.9090220820678234,
           'safety_distance': 0.12770562578878927, 'max_speed': 0.5,
           'initial_positions': [0.911312, -4.633554, -5.805459, -0.264434, 4.896595,
                                 -5.6433, -5.234259, -3.15257]}


def centralised(params, steps=None):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, steps or cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                    record=True, headings=cfg.sim.headings)


def _near_saddle(eps=1e-10):
    """The paper example's lowest incorrect critical point (v = 81.6), moved by eps [m]."""
    c = find_critical_points(PAPER_D2).incorrect[0]
    p = classical_mds(np.array(c.distances) ** 2)
    return (p + eps * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])).ravel().tolist()


def test_the_schedule_lifts_a_stall_once_and_switches_below_the_level():
    s = LawSchedule(lifted=True, level=10.0, window=5)
    assert s.gradient and s.gradient_at(0)
    v = 20.0
    for k in range(5):                         # v falls by less than LIFT_DROP: a stall
        assert s.decide(k, v) is None
        v *= 1 - LIFT_DROP / 10
    assert s.decide(5, v) == 'lift' and not s.gradient and s.lifted_at == 6
    assert s.gradient_at(5) and not s.gradient_at(6)
    for k in range(6, 40):                     # the virtual phase never lifts again
        assert s.decide(k, 30.0) is None
    assert s.decide(40, 9.9) == 'switch' and s.switched_at == 41 and s.final
    assert s.gradient_at(41) and not s.gradient_at(40)
    assert s.decide(41, 50.0) is None and s.gradient        # for good


def test_the_schedule_keeps_a_falling_gradient_phase_and_the_hybrid_never_lifts():
    s = LawSchedule(lifted=True, level=1.0, window=5)
    v = 100.0
    for k in range(200):                       # falls by 2 % per window: no stall
        assert s.decide(k, v) is None
        v *= (1 - 2 * LIFT_DROP) ** 0.2
    assert s.gradient and s.lifted_at is None
    assert s.decide(200, 0.5) is None and s.final and s.switched_at is None   # got there
    h = LawSchedule(lifted=False, level=1.0, window=5)
    assert all(h.decide(k, 50.0) is None for k in range(100)) and not h.gradient
    assert h.decide(100, 0.9) == 'switch' and h.gradient_at(101)
    assert LawSchedule(True, 1.0, 5).decide(0, None) is None                  # unknown v


def test_the_schedule_does_not_lift_a_stall_with_a_pair_near_the_barrier():
    s = LawSchedule(lifted=True, level=10.0, window=5)
    for k in range(5):
        assert s.decide(k, 20.0, near=True) is None
    assert s.decide(5, 20.0, near=True) is None and s.gradient      # held: no lift
    for k in range(6, 10):                     # the window starts again from step 5
        assert s.decide(k, 20.0) is None
    assert s.decide(10, 20.0) == 'lift' and s.lifted_at == 11      # released: a stall


def test_a_stall_the_barrier_makes_is_not_lifted_and_the_robots_arrive():
    steps = int(20 * SHAPE3_T_OPT / 0.01)
    res = centralised(paper_params(control_law='lifted', convergence_tolerance=1e-3, **SHAPE3),
                      steps)
    assert res.lifted_at_step is None and res.safety['safety_active_steps'] > 0
    assert res.converged and res.steps * 0.01 < 3.0 * SHAPE3_T_OPT
    assert res.safety['min_separation'] >= SHAPE3['safety_distance'] - 1e-9


@pytest.mark.slow
def test_a_start_where_the_virtual_law_lets_z_collapse_arrives_with_the_lifted_law():
    out = {}
    for law in ('virtual', 'lifted'):
        steps = int(20 * SHAPE5_T_OPT / 0.01)
        out[law] = centralised(paper_params(control_law=law, convergence_tolerance=1e-3,
                                            **SHAPE5), steps)
    v, lifted = out['virtual'], out['lifted']
    assert not v.converged and v.trajectory[:, 8].min() < 1e-20       # z collapsed
    assert lifted.converged and lifted.steps * 0.01 < 2.0 * SHAPE5_T_OPT
    assert lifted.lifted_at_step is None        # the gradient law got there without a stall
    d = np.linalg.norm(lifted.trajectory[:, :8].reshape(-1, 4, 1, 2)
                       - lifted.trajectory[:, :8].reshape(-1, 1, 4, 2), axis=-1)
    assert d[:, np.triu_indices(4, 1)[0], np.triu_indices(4, 1)[1]].min() >= 0.24 - 1e-9


def test_the_model_lifts_a_stalled_gradient_phase_resets_z_and_switches_back():
    res = centralised(paper_params(control_law='lifted', lift_window=0.1,
                                   initial_positions=_near_saddle(), max_steps=2000,
                                   convergence_tolerance=1e-3))
    k, s = res.lifted_at_step, res.switched_at_step
    assert res.converged and k == 11 and s > k
    law = res.trajectory[:, 13]
    assert np.all(law[:k] == 1.0) and np.all(law[k:s] == 0.0) and np.all(law[s:] == 1.0)
    z = res.trajectory[:, 8]
    assert np.all(z[:k] == 1.0) and z[k] == 1.0 and z[k + 1] != 1.0   # from z0 again
    # the default window: the paper example's gradient phase escapes the saddle on its own
    plain = centralised(paper_params(control_law='lifted', initial_positions=_near_saddle(),
                                     convergence_tolerance=1e-3))
    assert plain.converged and plain.lifted_at_step is None and plain.switched_at_step is None
    # unicycles at 0.5 m/s, D = 0.45 m: the same stall has a pair within the filter's reach
    held = paper_params(control_law='lifted', lift_window=0.1, initial_positions=_near_saddle(),
                        max_steps=300, kinematics='unicycle', max_speed=0.5, max_turn_rate=2.0,
                        safety_distance=0.45)
    spec = parse(held).spec
    assert centralised(held).lifted_at_step is None
    assert centralised({**held, 'safety_distance': 0.4}).lifted_at_step == 11   # beyond r*
    a = 2 * math.hypot(0.5, spec.hand_offset * 2.0) / spec.safety_gain
    assert spec.filter_reach == pytest.approx(a + math.sqrt(a * a + 0.45 ** 2))


def test_a_convoy_that_orbit_holds_arrives_with_pass():
    """The robots' escape: orbit drives a held pair off in a rigid convoy, pass lets it through."""
    params = paper_params(convergence_tolerance=1e-3, **SHAPE16)
    steps = 2500
    orbit = centralised({**params, 'deadlock_escape': 'orbit'}, steps)
    assert not orbit.converged and orbit.deadlock['pairs'] == [[1, 4]]
    tr = orbit.trajectory
    vel = (tr[-1, :8] - tr[-51, :8]).reshape(4, 2) / 0.5           # the last 50 steps [m/s]
    assert np.allclose(np.linalg.norm(vel, axis=1), 0.5, atol=1e-3)     # at the limit, ...
    assert np.ptp(vel, axis=0).max() < 1e-3                           # ... all one way
    passed = centralised({**params, 'deadlock_escape': 'pass'}, steps)
    assert passed.converged and passed.steps < 1600
    assert passed.safety['min_separation'] >= SHAPE16['safety_distance'] - 1e-9


@pytest.mark.parametrize('case', ['single_integrator', 'unicycle', 'unicycle_filter'])
def test_lifted_lockstep_equals_the_centralised_model_lift_and_switch_included(ros_context,
                                                                               case):
    extra = {'unicycle': {'kinematics': 'unicycle', 'max_speed': 0.5, 'max_turn_rate': 2.0},
             'unicycle_filter': {'kinematics': 'unicycle', 'max_speed': 0.5,
                                 'max_turn_rate': 2.0, 'safety_distance': 0.4}
             }.get(case, {})
    params = paper_params(control_law='lifted', lift_window=0.1, convergence_tolerance=0.0,
                          max_steps=300, initial_positions=_near_saddle(), **extra)
    ref = centralised(params)
    assert ref.lifted_at_step == 11 and 11 < ref.switched_at_step < 300
    if case == 'unicycle_filter':                       # the filter is in the loop
        assert ref.safety['safety_active_steps'] > 0
    run = run_system(ros_context, params, timeout=120)
    s = run.summary
    assert s['control_law'] == 'lifted' and s['steps'] == 300
    assert s['lifted_at_step'] == ref.lifted_at_step
    assert s['switched_at_step'] == ref.switched_at_step
    if extra:                                   # speed-limited: timed against T_opt
        cfg = parse(params)
        start = controlled_points(cfg.sim.initial_positions, cfg.sim.headings,
                                  cfg.spec.kinematics, cfg.spec.hand_offset)
        assert s['time_lower_bound_opt'] == pytest.approx(time_lower_bound_opt(cfg.spec, start))
        assert s['time_over_t_opt'] is None     # convergence_tolerance 0: never converged
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.trajectory[:, 21], ref.trajectory[:, 13])   # the law


def test_pass_lockstep_equals_the_centralised_model(ros_context):
    """The five processes run pass as the model does, through its left turns (step 876 on)."""
    params = paper_params(convergence_tolerance=0.0, max_steps=1000, deadlock_escape='pass',
                          **SHAPE16)
    ref = centralised(params)
    assert ref.safety['safety_active_steps'] > 0
    run = run_system(ros_context, params, timeout=150)
    assert run.summary['steps'] == 1000 and run.summary['deadlock_escape'] == 'pass'
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)


def test_the_agents_and_the_emulation_keep_the_rule_at_the_barrier(ros_context):
    """The virtual agent judges the reach on its own measurements: with a pair within r* the
    nodes in lockstep and the emulation do not lift, as the model; beyond it, they lift."""
    from k4_formation_sim.emulation import emulate     # start-up: the emulation pulls in more
    from k4_formation_sim.worlds import make_world
    held = paper_params(control_law='lifted', lift_window=0.1, convergence_tolerance=0.0,
                        max_steps=200, initial_positions=_near_saddle(), kinematics='unicycle',
                        max_speed=0.5, max_turn_rate=2.0, safety_distance=0.45)
    ref = centralised(held)
    assert ref.lifted_at_step is None
    run = run_system(ros_context, held, timeout=120)
    assert run.summary['lifted_at_step'] is None and run.summary['steps'] == 200
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    for d, lifted in ((0.45, None), (0.4, 11)):
        cfg = parse({**held, 'safety_distance': d})
        summary, _ = emulate(cfg, make_world(cfg))
        assert summary['lifted_at_step'] == lifted, d


@pytest.mark.parametrize('value', [0.0, -1.0])
def test_a_lift_window_that_is_not_positive_is_refused(value):
    with pytest.raises(ConfigError, match=rf'lift_window.*{value}'):
        parse(paper_params(control_law='lifted', lift_window=value))


def test_the_paper_case_is_untouched_by_the_lifted_law_keys():
    base = centralised(paper_params())
    with_key = centralised(paper_params(lift_window=0.3))     # read only by the lifted law
    assert base.lifted_at_step is None and base.switched_at_step is None
    np.testing.assert_array_equal(base.trajectory, with_key.trajectory)


def test_analyze_times_the_configured_lifted_law_against_t_opt(tmp_path):
    """The robots' example under the lifted law: analyze runs it too, beside both plain laws."""
    import json
    from k4_formation_agent.core.checks import load
    from k4_testing import executable, ROOT, run_script
    text = open(f'{ROOT}/config/paper_example_safe.yaml').read()
    for key, value in (('control_law', 'lifted'), ('gain', '4.6'), ('preconditioner', 'jacobi'),
                       ('deadlock_escape', 'pass')):
        text, n = re.subn(rf'^(\s+{key}:) *\S+', rf'\g<1> {value}', text, flags=re.M)
        assert n <= 1
        if not n:
            text = text.replace('    dt: 0.01', f'    {key}: {value}\n    dt: 0.01')
    path = tmp_path / 'lifted.yaml'
    path.write_text(text)
    out = tmp_path / 'a.json'
    proc = run_script([executable('k4_formation_sim', 'analyze'), '--config', str(path),
                       '--json', str(out)])
    assert proc.returncode == 0, proc.stderr
    rb = json.loads(out.read_text())['robots']
    cfg = load(str(path))
    assert cfg.spec.lifted and cfg.spec.jacobi and cfg.spec.deadlock_escape == 'pass'
    ref = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, headings=cfg.sim.headings)
    assert rb['lifted']['steps'] == ref.steps and rb['lifted']['converged']
    assert rb['lifted']['ratio_to_t_opt'] == pytest.approx(
        ref.steps * cfg.sim.dt / rb['time_lower_bound_opt'])
    assert 'lifted    converged' in proc.stdout
    # the robots' law (the aligned one) is run from the same start
    law = rb['robots_law']
    robots = replace(cfg.spec, law=ControlLaw.ALIGNED, gain=law['gain'], preconditioner='none',
                     deadlock_escape=law['deadlock_escape'],
                     deadlock_then=tuple(law['deadlock_then']))
    ref = simulate(robots, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, headings=cfg.sim.headings)
    assert rb['aligned']['steps'] == ref.steps and ref.converged
    assert rb['aligned']['steps'] < rb['lifted']['steps']
    assert 'aligned   converged' in proc.stdout
