"""After a declared deadlock, the next escape (``deadlock_then``): every agent by itself, at once.

The case: SHAPE16 with ``orbit``, whose model run ends in a convoy declared at step 1,825
(pair 1-4, ``tests/test_watch.py``).
"""

import functools

import numpy as np
import pytest
from k4_formation_agent.core.basin import classify, CONVERGED, DEADLOCK
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.separation import DEADLOCK_STEPS
from k4_formation_agent.halting import DeadlockHalt
from k4_testing import make_agent, paper_params, ROOT, run_system
from test_lifted import centralised, SHAPE16
from test_watch import _measured, DT_NS

DECLARED = 1825                  # orbit's convoy, the model's watch
HELD = [[1, 4]]


def _params(then, **extra):
    return paper_params(convergence_tolerance=1e-3, deadlock_escape='orbit',
                        deadlock_then=then, **{**SHAPE16, **extra})


@functools.lru_cache(maxsize=None)
def _model(then: tuple[str, ...]):
    return centralised(_params(list(then)), 6000)


def test_the_key_is_read_and_bad_escapes_are_refused_in_one_line():
    assert parse(_params(['pass', 'none'])).spec.deadlock_then == ('pass', 'none')
    assert parse(paper_params(**SHAPE16)).spec.deadlock_then == ()
    for bad, word in ((['fly'], "'fly'"), ('none', "'none'"), ([''], "['']")):
        with pytest.raises(ConfigError) as err:
            parse(_params(bad))
        text = str(err.value)
        assert text.startswith('deadlock_then:') and word in text and '\n' not in text


def test_a_mixed_list_in_a_params_file_is_refused_in_one_line(tmp_path):
    from k4_formation_agent.core.checks import load
    text = open(f'{ROOT}/config/paper_example_safe.yaml').read()
    path = tmp_path / 'mixed.yaml'
    path.write_text(text.replace('deadlock_then: [orbit, none]', 'deadlock_then: [orbit, 3]'))
    with pytest.raises(ConfigError) as err:
        load(str(path))
    assert str(err.value).startswith('deadlock_then:') and 'holds text only' in str(err.value)


def test_escapes_without_the_filter_are_warned_about():
    from k4_formation_agent.core.checks import config_warnings
    spec = parse(paper_params(deadlock_then=['none'])).spec
    assert any(w.startswith('deadlock_then:') and 'safety_distance: 0' in w
               for w in config_warnings(spec, 0.01))
    filtered = parse(_params(['none'])).spec
    assert not any('deadlock_then' in w for w in config_warnings(filtered, 0.01))


def test_the_model_takes_the_next_escape_at_the_declared_step_and_arrives():
    """orbit -> none: the convoy breaks and the formation arrives, never closer than D."""
    res = _model(('none',))
    assert res.converged and res.deadlock is None and res.steps == 1903
    assert res.safety['deadlock_switches'] == [{'step': DECLARED, 'pairs': HELD,
                                                'escape': 'none'}]
    assert res.safety['min_separation'] >= SHAPE16['safety_distance'] - 1e-9
    # the same run up to the declaration: the escape changes nothing before it
    alone = centralised(_params([]), 6000)
    assert alone.deadlock == {'step': DECLARED, 'pairs': HELD}
    np.testing.assert_array_equal(res.trajectory[:DECLARED + 1], alone.trajectory)


def test_escapes_are_taken_in_turn_and_a_deadlock_after_the_last_ends_the_run():
    two = _model(('pass', 'none'))
    assert [s['escape'] for s in two.safety['deadlock_switches']] == ['pass', 'none']
    assert [s['step'] for s in two.safety['deadlock_switches']] == [DECLARED, 1925]
    assert two.converged
    one = _model(('pass',))                       # pass holds it again: no escape left
    assert not one.converged and one.deadlock == {'step': 1925, 'pairs': HELD}


def test_the_basin_takes_the_escape_at_the_models_step():
    """The basin run as the model steps (chunk 1, every step judged) converges at its step."""
    cfg = parse(_params(['none']))
    spec, sim = cfg.spec, cfg.sim
    p0 = np.array(sim.initial_positions, dtype=float)[None]
    args = dict(chunk=1, max_move=None, step=sim.dt * spec.gain, horizon_steps=6000,
                max_extensions=0, deadlock_every=1, held_checks=DEADLOCK_STEPS)
    res = classify(spec, p0, np.array([sim.initial_virtual_z]), 1e-3, **args)
    assert res.outcome[0] == CONVERGED and res.decided_at[0] == 1903
    assert res.escapes_taken.tolist() == [1]
    alone = classify(parse(_params([])).spec, p0, np.array([sim.initial_virtual_z]), 1e-3,
                     **args)
    assert alone.outcome[0] == DEADLOCK and alone.decided_at[0] == DECLARED
    assert alone.escapes_taken is None


@pytest.mark.parametrize('index', [0, 1, 2, 3])
def test_every_agent_switches_by_itself_at_the_models_step(index):
    """Each agent's own watch, its frame turning at random, takes none at step 1,825."""
    res = _model(('none',))
    logged = []
    halt = DeadlockHalt(parse(_params(['none'])).spec, index, DT_NS, logged.append)
    turns = np.random.default_rng(index).uniform(-np.pi, np.pi, len(res.trajectory))
    escapes = []
    for k, rel, row in _measured(res.trajectory, index, turns):
        assert not halt.halted(k * DT_NS, rel, row[8], row[13] == 1.0, lambda: None)
        escapes.append(halt.command_spec.deadlock_escape)
    assert escapes == ['orbit'] * DECLARED + ['none'] * (len(escapes) - DECLARED)
    assert logged == [f'deadlock at step {DECLARED}: the safety filter holds pair(s) 1-4: '
                      'going on with escape none']
    halt.reset()
    assert halt.command_spec.deadlock_escape == 'orbit'


def test_an_agent_in_lockstep_watches_only_with_escapes_to_go_on_with(ros_context):
    for then, watches in (([], False), (['none'], True)):
        agent = make_agent(ros_context, {**_params(then), 'lockstep': True}, 1)
        try:
            assert (agent.halt is not None) == watches
        finally:
            agent.destroy_node()


def test_the_emulation_takes_the_escape_as_the_model():
    from k4_formation_sim.emulation import emulate
    from k4_formation_sim.worlds import make_world
    cfg = parse({**_params(['none']), 'max_steps': 6000})
    summary, _ = emulate(cfg, make_world(cfg))
    assert summary['converged'] and summary['steps'] == 1903
    assert summary['deadlock_switches'] == [{'step': DECLARED, 'pairs': HELD, 'escape': 'none'}]
    assert summary['deadlock_escape'] == 'orbit' and summary['deadlock_then'] == ['none']


@pytest.mark.slow
def test_lockstep_takes_the_escape_as_the_model(ros_context):
    """The five processes: each agent switches by itself at the model's step; they arrive."""
    params = {**_params(['none']), 'max_steps': 6000}
    ref = _model(('none',))
    run = run_system(ros_context, params, timeout=240)
    s = run.summary
    assert s['converged'] and s['steps'] == ref.steps
    assert s['deadlock_switches'] == ref.safety['deadlock_switches']
    # each step is booked after its publish (the final one before the summary): all of it
    assert s['min_separation'] == pytest.approx(ref.safety['min_separation'], abs=1e-9)
    assert s['min_separation_at'] == ref.safety['min_separation_at']
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)


def test_the_aligned_law_with_the_filter_arrives_and_no_agents_watch_declares():
    """The aligned law, unicycles, the barrier at work: it arrives, every agent's watch quiet."""
    params = paper_params(control_law='aligned', gain=20.0, kinematics='unicycle',
                          max_speed=0.5, max_turn_rate=2.0, safety_distance=2.0,
                          deadlock_escape='tangent', deadlock_then=['orbit', 'none'],
                          convergence_tolerance=1e-3, max_steps=3000)
    res = centralised(params)
    assert res.converged and res.safety['deadlock_switches'] == []
    assert res.safety['safety_active_steps'] > 0            # the barrier is at work
    assert res.safety['min_separation'] >= 2.0 - 1e-9
    spec = parse(params).spec
    for index in range(4):
        halt = DeadlockHalt(spec, index, DT_NS, lambda line: pytest.fail(line))
        turns = np.linspace(0.0, 2.0, len(res.trajectory))      # its frame turning
        for k, rel, row in _measured(res.trajectory, index, turns):
            assert not halt.halted(k * DT_NS, rel, row[8], False, lambda: None)
        assert halt.command_spec.deadlock_escape == 'tangent'
