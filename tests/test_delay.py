"""Latency: each agent compensates its own motion over the loop's delay.

The prediction itself, the delayed centralised model, the delayed lockstep run equal to it,
real time with measurement and command delays, the loop the summary reports, the analysis
of a delay, and the refusals.
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.latency import delay_lines, delay_verdict
from k4_formation_agent.core.linearization import delay_bound, delayed_loop_radius, linearize
from k4_formation_agent.core.model import simulate
from k4_formation_agent.core.prediction import CommandLog, compensate, predict_points
from k4_formation_agent.core.world import World
from k4_testing import ROOT, paper_params, run_script, run_system, write_config

DT_NS = 10_000_000
UNICYCLE_YAML = f'{ROOT}/config/paper_example_unicycle.yaml'
SAFE_YAML = f'{ROOT}/config/paper_example_safe.yaml'
#: The robots' example's law before the aligned one (lifted, the metric, pass).
LIFTED = {'control_law': 'lifted', 'gain': 4.6, 'preconditioner': 'jacobi',
          'deadlock_escape': 'pass'}


def _model(params, **kw):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                    record=True, headings=cfg.sim.headings, **kw)


# --- the prediction ---------------------------------------------------------------------

def test_the_command_log_gives_what_is_in_force_over_the_window():
    log = CommandLog(10 * DT_NS)
    for k in (0, 1, 2, 4, 5):                    # no command for step 3 (a lost measurement)
        log.add(k * DT_NS, np.array([k, -k], dtype=float))
    cmds, h = log.window(6 * DT_NS, 5 * DT_NS, DT_NS, 0.01)
    # [1, 6): c1 over [1, 2), c2 over [2, 4) (held over the gap), c4, c5
    np.testing.assert_array_equal(cmds[:, 0], [1, 2, 4, 5])
    np.testing.assert_allclose(h, [0.01, 0.02, 0.01, 0.01])
    assert h[0] == 0.01                          # exactly dt, not the ns rounding
    assert len(log.window(6 * DT_NS, 0, DT_NS, 0.01)[1]) == 0        # no delay, no window
    assert len(CommandLog(DT_NS).window(DT_NS, DT_NS)[1]) == 0       # nothing sent yet
    log.add(5 * DT_NS, np.zeros(2))              # the zero sent on stop replaces the answer
    assert np.all(log.window(6 * DT_NS, DT_NS, DT_NS, 0.01)[0] == 0)
    for k in range(6, 40):
        log.add(k * DT_NS, np.ones(2))
    assert len(log) <= 12                        # bounded by its horizon


def test_single_integrator_prediction_is_the_own_point_moved():
    rng = np.random.default_rng(1)
    rel = rng.normal(size=(3, 2))
    cmds, h = rng.normal(size=(4, 2)), np.full(4, 0.01)
    out = compensate(rel, cmds, h)
    np.testing.assert_allclose(out, rel - 0.01 * cmds.sum(axis=0), atol=1e-15)
    assert compensate(rel, np.zeros((0, 2)), np.zeros(0)) is rel     # no delay: untouched


def test_unicycle_prediction_equals_the_world_after_its_own_commands():
    """Measurements against the predicted hand point in the predicted frame are what the world
    gives once the agent alone has executed its pending commands."""
    rng = np.random.default_rng(2)
    robots, theta = rng.uniform(-3, 3, (4, 2)), rng.uniform(-np.pi, np.pi, 4)
    world = World(robots, theta, np.ones(6), 'unicycle', 0.1)
    rel = world.all_measurements()[0]
    cmds = np.column_stack([rng.uniform(-0.5, 0.5, 6), rng.uniform(-2, 2, 6)])
    for c in cmds:                                # agent 1 moves, the others stand still
        world.step(np.vstack([c, np.zeros((3, 2))]), 0.01)
    want = world.all_measurements()[0]
    got = compensate(rel, cmds, np.full(6, 0.01), unicycle=True, hand_offset=0.1)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the model's batch prediction, in the world frame, is the same point and heading
    points, th = predict_points(robots, theta, [np.vstack([c, np.zeros((3, 2))]) for c in cmds],
                                0.01, True, 0.1)
    np.testing.assert_allclose(points[0], world.p[0], atol=1e-12)
    np.testing.assert_allclose(th[0], world.headings[0], atol=1e-12)


# --- the model ----------------------------------------------------------------------------

@pytest.mark.parametrize('yaml_path', [None, UNICYCLE_YAML, SAFE_YAML])
def test_without_delay_compensation_changes_nothing_bit_for_bit(yaml_path):
    from k4_formation_agent.core.rosyaml import load_yaml
    params = paper_params() if yaml_path is None else load_yaml(yaml_path)
    on = _model({**params, 'delay_compensation': 'own_motion'})
    off = _model({**params, 'delay_compensation': 'off'})
    assert on.converged and on.steps == off.steps
    assert np.array_equal(on.trajectory, off.trajectory)


def test_the_delayed_model_diverges_uncompensated_and_converges_compensated():
    free = _model(paper_params())
    off = _model(paper_params(loop_delay_steps=5, delay_compensation='off'))
    own = _model(paper_params(loop_delay_steps=5))
    assert off.diverged and not off.converged
    assert own.converged and own.steps <= 1.1 * free.steps       # 332 against 321
    # commands act d steps late: nothing moves before step d, z does (it is not delayed)
    np.testing.assert_array_equal(own.trajectory[5, :8], own.trajectory[0, :8])
    assert own.trajectory[1, 8] != own.trajectory[0, 8]
    assert not np.array_equal(own.trajectory[6, :8], own.trajectory[0, :8])


def test_the_linearised_loop_agrees_with_the_bound_and_the_model():
    spec = parse(paper_params()).spec
    a = 0.01 * linearize(spec).lambda_max                          # 1.45
    for d in (1, 2, 5):
        assert (delayed_loop_radius(spec, 0.01, d, False) < 1) is (a < delay_bound(d))
        assert delayed_loop_radius(spec, 0.01, d, True) < 1
    slow = replace(spec, gain=0.25)                                # a = 0.36: d = 3 is fine
    assert delayed_loop_radius(slow, 0.01, 3, False) < 1 < delayed_loop_radius(slow, 0.01, 4,
                                                                                False)
    free = delayed_loop_radius(spec, 0.01, 0)
    assert free == pytest.approx(max(abs(1 - a), abs(1 - 0.01 * linearize(spec).lambda_min)))
    v = delay_verdict(spec, 0.01, 0.05)
    assert v.steps == 5 and not v.within_bound and v.radius_off > 1 > v.radius_own


def _per_decade(radius):
    return -1.0 / math.log10(radius)


def test_per_agent_gains_for_a_long_loop_make_it_as_fast_as_without_delay():
    """At 100 ms the paper's law is 2x slower; the proposed metric is not (and still faster)."""
    params = paper_params()
    spec = parse(params).spec
    v = delay_verdict(spec, 0.01, 0.1)
    assert _per_decade(v.radius_own) > 1.9 * _per_decade(v.radius_free)     # 307 vs 156
    g = v.gains
    assert g.margin == 0.6 and g.virtual_gain == 1.0 and min(g.agent_gains) == pytest.approx(0.05)
    assert _per_decade(g.radius_delayed) <= 1.1 * _per_decade(g.radius_free)  # 68 vs 63
    assert any('for this loop' in line and 'agent_gains: [0.05, 0.05' in line
               for line in delay_lines(v))
    limited = delay_verdict(parse(paper_params(max_speed=0.5)).spec, 0.01, 0.1)
    assert limited.gains is None and not any('for this loop' in x for x in delay_lines(limited))
    # whole runs of the model from the paper's start: the linearisation's word holds
    tuned = {**params, 'agent_gains': list(g.agent_gains), 'virtual_gain': g.virtual_gain,
             'gain': g.gain}
    paper = _model(params)
    free = _model(tuned)
    late = _model({**tuned, 'loop_delay_steps': 10})
    assert paper.converged and free.converged and late.converged
    assert late.steps <= 1.2 * free.steps                        # 206 against 175
    assert late.steps < 0.7 * paper.steps                        # against 321
    assert _model({**params, 'loop_delay_steps': 10}).steps > 1.5 * paper.steps   # 583


@pytest.mark.parametrize('law', ['hybrid', 'lifted'])
def test_a_switching_law_is_judged_at_the_target_on_the_gradient_law(law):
    """At the target a hybrid or lifted law runs the gradient law: its loop is judged."""
    spec = parse(paper_params(control_law=law)).spec
    got = delay_verdict(spec, 0.01, 0.05)
    grad = delay_verdict(parse(paper_params(control_law='gradient')).spec, 0.01, 0.05)
    virt = delay_verdict(parse(paper_params()).spec, 0.01, 0.05)
    assert got.radius_own == grad.radius_own and got.radius_free == grad.radius_free
    assert got.radius_own != virt.radius_own          # not the virtual law's loop


# --- lockstep through the nodes == the delayed model ----------------------------------------

CASES = {
    'single_integrator_own_motion': (lambda: paper_params(loop_delay_steps=5)),
    'single_integrator_off': (lambda: paper_params(loop_delay_steps=2, gain=0.3,
                                                   delay_compensation='off', max_steps=6000)),
    'unicycle_own_motion': (lambda: {**_yaml(UNICYCLE_YAML), 'loop_delay_steps': 6}),
    'unicycle_off': (lambda: {**_yaml(UNICYCLE_YAML), 'loop_delay_steps': 2,
                              'delay_compensation': 'off'}),
    'safety_filter_own_motion': (lambda: {**_yaml(SAFE_YAML), 'loop_delay_steps': 5}),
    'lifted_safety_filter_own_motion': (lambda: {**_yaml(SAFE_YAML), **LIFTED,
                                                 'loop_delay_steps': 5}),
    # uncompensated, d = 2 needs dt*gain*lambda_max < 2 sin(pi/10) = 0.62: below the lifted
    # law's 4.6 (1.49 with its block Jacobi metric; it chatters and never converges there)
    'lifted_safety_filter_off': (lambda: {**_yaml(SAFE_YAML), **LIFTED, 'loop_delay_steps': 2,
                                          'gain': 1.5, 'delay_compensation': 'off'}),
}


def _yaml(path):
    from k4_formation_agent.core.rosyaml import load_yaml
    return load_yaml(path)


@pytest.mark.parametrize('case', sorted(CASES))
def test_delayed_lockstep_equals_the_delayed_model(ros_context, case):
    params = CASES[case]()
    ref = _model(params)
    run = run_system(ros_context, params, timeout=240)
    s = run.summary
    assert ref.converged and s['converged'] and s['steps'] == ref.steps, s['note']
    assert s['loop_delay_steps'] == params['loop_delay_steps']
    scale = parse(params).spec.scale
    z = parse(params).spec.virtual_index is not None          # the aligned law has no z
    np.testing.assert_allclose(run.trajectory[:, 2:10 + z], ref.trajectory[:, :8 + z], rtol=0,
                               atol=1e-9 * scale)
    np.testing.assert_allclose(run.trajectory[:, 17:21], ref.trajectory[:, 9:13], rtol=0,
                               atol=1e-9)
    if parse(params).spec.safe:
        assert s['min_separation'] == pytest.approx(ref.safety['min_separation'], abs=1e-9)
        assert s['min_separation'] >= parse(params).spec.safety_distance


def test_centralized_runs_the_delayed_model(tmp_path):
    cfg = write_config(tmp_path, loop_delay_steps=5)
    proc = run_script(['./ros2run.sh', 'k4_formation_sim', 'centralized', '--config', cfg,
                       '--summary', str(tmp_path / 's.json')], timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / 's.json').read_text())['steps'] == _model(
        paper_params(loop_delay_steps=5)).steps


# --- real time ----------------------------------------------------------------------------

def _realtime(tmp_path, name, **kw):
    cfg = write_config(tmp_path, f'{name}.yaml', lockstep=False, max_steps=3000,
                       command_timeout=0.5, input_timeout=1.0, seed=4, **kw)
    summary = tmp_path / f'{name}.json'
    proc = run_script(['./run_formation.sh', '--config', cfg, '--summary', str(summary),
                       '--timeout', '90'], timeout=150)
    assert summary.exists(), proc.stderr[-3000:]
    return proc.returncode, json.loads(summary.read_text())


@pytest.mark.realtime
@pytest.mark.slow
def test_a_delayed_real_time_run_converges_compensated_where_off_diverges(tmp_path):
    """50 ms of loop (25 ms each way, +- 5 ms each), 10 % of the measurements lost, gain 1:
    uncompensated the paper's example diverges; compensated it converges about as fast as
    without any delay (321 steps).

    At 50 Hz (dt 0.01 s as ever: a = dt*gain*lambda_max = 1.45): the loop is 2-4 ticks, and a
    loaded machine's stall of the agents counts half as many ticks as at 100 Hz (measured at
    100 Hz with every core busy: a stall made commands 10 ticks late, against 5 compensated,
    and the run diverged).  The link's figures below are wall time, the loop delay ticks."""
    faults = dict(measurement_delay=0.025, measurement_jitter=0.005, command_delay=0.025,
                  command_jitter=0.005, measurement_drop=0.1, rate_hz=50.0)
    rc_off, off = _realtime(tmp_path, 'off', delay_compensation='off', **faults)
    rc_on, on = _realtime(tmp_path, 'on', **faults)
    assert rc_off == 1 and not off['converged'], off['note']
    assert rc_on == 0 and on['converged'], on['note']
    assert on['steps'] < 2 * 321
    assert off['delay_compensation'] == 'off' and on['delay_compensation'] == 'own_motion'
    loop = on['loop']
    assert loop['delay_compensation'] == 'own_motion'
    for i in range(1, 5):
        a = loop[f'agent_{i}']
        for kind in ('measurement_age_ms', 'command_latency_ms', 'loop_delay_ms'):
            assert set(a[kind]) == {'p50', 'p99', 'max', 'count'} and a[kind]['count'] > 100
            assert a[kind]['p50'] <= a[kind]['p99'] <= a[kind]['max'] + 0.1
        # 25 +- 5 ms of link each way, and up to a tick of the world's own lateness: it
        # releases a held measurement at its 1 ms timer and integrates a command at its tick,
        # both later on a loaded machine (measured: a median age of 31.3 ms with one core
        # kept busy, 26.5 ms in the next such run)
        assert 20 <= a['measurement_age_ms']['p50'] <= 51
        assert 20 <= a['command_latency_ms']['p50'] <= 51
        # the whole loop in ticks, each integrating dt = 10 ms: 50-70 ms of wall are 2-3 ticks
        assert 20 <= a['loop_delay_ms']['p50'] <= 40


def test_loop_reports_keep_the_first_delay_of_a_held_command():
    """A command held over a lost successor does not lengthen the reported loop."""
    from k4_formation_sim.loop import loop_reports, LoopStats
    from k4_formation_sim.run import HeldCommands
    held = HeldCommands(1.0, lambda level, text: None, DT_NS)
    stats = LoopStats()
    assert loop_reports(held, 3, DT_NS, stats, 0.0) == [(i, 4 * DT_NS, True) for i in range(4)]
    for step in range(5, 9):                        # commands answer step - 5, except 7 - 5
        if step != 7:
            for i in range(1, 5):
                held.command(i, (step - 5) * DT_NS, np.ones(2), now_ns=step * DT_NS, step=step)
        held.velocities(step * DT_NS, step)
        assert loop_reports(held, step, DT_NS, stats, 0.0) == [(i, 5 * DT_NS, False)
                                                              for i in range(4)]
    held.command(1, 1 * DT_NS, np.ones(2), now_ns=9 * DT_NS, step=9)      # overtaken: ignored
    assert held.lag_summary()['overtaken_commands'] == 1


def test_the_real_time_loop_delay_is_the_mean_of_the_reports():
    """The latest report says nothing of the next command's loop when it flips between L and
    L + 1 steps: the mean does; before its first command is integrated, the exact report."""
    from k4_formation_agent.ownmotion import OwnMotion
    own = OwnMotion(replace(_agent_settings(), lockstep=False), DT_NS, lambda text: None)
    rel = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    for k in range(10):
        own.sent(k * DT_NS, np.ones(2))
    assert own.delay_ns(10 * DT_NS) == 0                   # nothing reported, no loop_delay
    own.report(8 * DT_NS, 8 * DT_NS, none_yet=True)        # state 8 lacks all of them
    assert own.delay_ns(10 * DT_NS) == 10 * DT_NS          # ... and so does state 10
    for d in (3, 4, 3, 4):
        own.report(10 * DT_NS, d * DT_NS)
    assert own.delay_ns(10 * DT_NS) == 35 * DT_NS // 10
    np.testing.assert_allclose(own.seen(10 * DT_NS, rel), rel - 0.035)   # 3.5 steps of (1, 1)


def test_nonsense_loop_reports_are_logged_and_never_acted_on():
    from k4_formation_agent.ownmotion import OwnMotion
    said = []
    own = OwnMotion(replace(_agent_settings(), lockstep=False), DT_NS, said.append)
    for k in range(10):
        own.sent(k * DT_NS, np.ones(2))
    rel = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    own.report(10 * DT_NS, -DT_NS)                          # in the future: taken as 0
    np.testing.assert_array_equal(own.seen(10 * DT_NS, rel), rel)
    own.report(11 * DT_NS, 10 ** 12)                        # 1000 s: beyond the horizon
    moved = own.seen(11 * DT_NS, rel)
    assert own.last_delay_ns <= own.horizon_ns and np.all(np.isfinite(moved))
    assert len(said) == 2 and 'future' in said[0] and 'beyond' in said[1]


def _agent_settings():
    from k4_formation_agent.core.checks import parse_agent
    return parse_agent(paper_params())


# --- check_config, analyze, refusals at the nodes -----------------------------------------

def test_check_config_and_analyze_judge_the_declared_and_a_measured_delay(tmp_path):
    cfg = write_config(tmp_path, loop_delay_steps=5)
    proc = check = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', cfg],
                              timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'a loop of 50 ms (loop_delay_steps 5) = 5 step(s)' in proc.stdout
    assert 'BEYOND the delay bound' in proc.stdout and 'unstable' in proc.stdout
    assert 'own_motion: spectral radius 0.98' in proc.stdout
    plain = write_config(tmp_path, 'plain.yaml', gain=0.25)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', plain,
                       '--loop-delay', '0.02'], timeout=60)
    assert 'given with --loop-delay' in proc.stdout and 'is within the delay bound' in proc.stdout
    out = tmp_path / 'a.json'
    proc = run_script(['./ros2run.sh', 'k4_formation_sim', 'analyze', '--config', cfg,
                       '--json', str(out)], timeout=120)
    assert proc.returncode == 0, proc.stderr
    delay = json.loads(out.read_text())['delay']
    assert delay['steps'] == 5 and not delay['uncompensated_within_bound']
    assert delay['radius_off'] > 1 > delay['radius_own_motion']
    assert delay['gains_for_the_loop']['margin'] == 0.8           # 50 ms: 49.7 / 46.9 steps
    assert 'for this loop (own_motion; per-agent gains' in check.stdout
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', plain,
                       '--loop-delay', '-1'], timeout=60)
    assert proc.returncode == 2 and '--loop-delay' in proc.stderr


def test_an_agent_refuses_a_loop_delay_past_its_input_timeout(tmp_path):
    cfg = write_config(tmp_path, loop_delay=0.6)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'agent', '--ros-args', '-r',
                       '__ns:=/agent_1', '-p', 'agent_id:=1', '--params-file', cfg], timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2 and len(lines) == 1 and 'loop_delay' in lines[0], proc.stderr
    assert 'Traceback' not in proc.stderr


def test_no_delay_means_no_prediction():
    """With D = 0 the measurements reach the law as they came (the paper's law exactly)."""
    from k4_formation_agent.ownmotion import OwnMotion
    own = OwnMotion(_agent_settings(), DT_NS, lambda text: None)
    rel = np.ones((3, 2))
    own.sent(0, np.ones(2))
    assert own.seen(DT_NS, rel) is rel
    assert math.isclose(own.delay_ns(DT_NS), 0)


# --- the basin of the delayed loop --------------------------------------------------------

def test_the_delayed_basin_converges_compensated_and_not_uncompensated():
    """Robots at 0.5 m/s from random starts, commands five steps late: compensated every start
    converges; uncompensated none does (the limit keeps them from diverging: they chatter)."""
    from k4_formation_agent.core.basin import CONVERGED, UNSETTLED
    from k4_formation_agent.core.basin_delay import classify_delayed
    spec = replace(parse(paper_params()).spec, max_speed=0.5, loop_delay_steps=5)
    rng = np.random.default_rng(3)
    p0 = rng.uniform(-0.75 * spec.scale, 0.75 * spec.scale, (24, 4, 2))
    z0 = np.ones(24)
    own = classify_delayed(spec, p0, z0, 1e-3, 0.01, max_extensions=0)
    off = classify_delayed(replace(spec, delay_compensation='off'), p0, z0, 1e-3, 0.01,
                           max_extensions=0)
    assert np.all(own.outcome == CONVERGED)
    assert np.all(off.outcome == UNSETTLED)
    free = classify_delayed(replace(spec, loop_delay_steps=0), p0, z0, 1e-3, 0.01,
                            max_extensions=0)
    assert np.all(free.outcome == CONVERGED)      # d = 0 here is the undelayed fixed-step law
    assert np.nanmedian(own.settling_time) <= 1.2 * np.nanmedian(free.settling_time)


def test_loop_reports_go_every_few_steps_staggered_and_every_step_before_the_first_command():
    """Real time samples the loop (REPORT_EVERY), one agent a step; one never integrated: all."""
    from k4_formation_sim.loop import loop_reports, LoopStats, REPORT_EVERY
    from k4_formation_sim.run import HeldCommands
    assert REPORT_EVERY > 1
    held = HeldCommands(1.0, lambda level, text: None, DT_NS)
    stats = LoopStats()
    heard = {i: [] for i in range(4)}
    for step in range(1, 4 * REPORT_EVERY + 1):
        for i in range(1, 4):                       # agent 4 never commands
            held.command(i, (step - 1) * DT_NS, np.ones(2), now_ns=step * DT_NS, step=step)
        held.velocities(step * DT_NS, step)
        for i, delay, none_yet in loop_reports(held, step, DT_NS, stats, 0.0, REPORT_EVERY):
            heard[i].append((step, delay // DT_NS, none_yet))
    steps = range(1, 4 * REPORT_EVERY + 1)
    for i in range(3):                              # agent index i at (k + i) % REPORT_EVERY == 0
        assert heard[i] == [(s, 1, False) for s in steps if (s + i) % REPORT_EVERY == 0]
        assert len(heard[i]) == 4
    sampled = [s for i in range(3) for s, _, _ in heard[i]]
    assert len(sampled) == len(set(sampled))        # never two of them in one step
    assert heard[3] == [(s, s + 1, True) for s in steps]
    # the statistics still count every command's first integration
    assert stats.summary('own_motion')['agent_1']['loop_delay_ms']['count'] == 4 * REPORT_EVERY
