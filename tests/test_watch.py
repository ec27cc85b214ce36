"""The deadlock watch on one agent's measurements, and every agent's halt (real time)."""

import functools

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.watch import MeasuredWatch, own_points
from k4_testing import make_agent, paper_params
from test_lifted import centralised, SHAPE16

DT_NS = 10_000_000


def _rotation(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _measured(trajectory, index, turns):
    """Agent ``index``'s measurements of every recorded step, its frame turned by ``turns``."""
    for k, row in enumerate(trajectory):
        p = row[:8].reshape(4, 2)
        yield k, (np.delete(p, index, axis=0) - p[index]) @ _rotation(turns[k]).T, row


@functools.lru_cache(maxsize=1)
def _convoy():
    """SHAPE16 with orbit: the model's deadlock (a convoy) at step 1,825, pair 1-4."""
    params = paper_params(convergence_tolerance=1e-3, deadlock_escape='orbit', **SHAPE16)
    res = centralised(params, 2500)
    assert res.deadlock == {'step': 1825, 'pairs': [[1, 4]]}
    return params, res


@pytest.fixture
def convoy():
    return _convoy()


@pytest.mark.parametrize('index', [0, 1, 3])
def test_the_watch_on_one_agents_measurements_equals_the_models(convoy, index):
    """Any agent's own measurements, its frame turning at random, declare the model's deadlock."""
    params, res = convoy
    watch = MeasuredWatch(parse(params).spec)
    turns = np.random.default_rng(index).uniform(-np.pi, np.pi, len(res.trajectory))
    found = None
    for k, rel, row in _measured(res.trajectory, index, turns):
        found = watch.update(k, own_points(index, rel), row[8], row[13] == 1.0, 0.01)
        if found is not None:
            break
    assert found == res.deadlock and k == 1825
    watch.reset()
    assert watch.deadlock is None


def test_the_watch_never_declares_a_formation_that_arrives():
    params = paper_params(convergence_tolerance=1e-3, deadlock_escape='pass', **SHAPE16)
    res = centralised(params, 2500)
    assert res.converged and res.safety['safety_active_steps'] > 100
    watch = MeasuredWatch(parse(params).spec)
    turns = np.zeros(len(res.trajectory))
    for k, rel, row in _measured(res.trajectory, 1, turns):
        assert watch.update(k, own_points(1, rel), row[8], row[13] == 1.0, 0.01) is None


@pytest.mark.parametrize('law, agent_id', [('lifted', 2), ('gradient', 1)])
def test_the_agent_halts_a_convoy_and_falls_silent(ros_context, law, agent_id):
    """Real time, the filter on: at the declared step one zero command, then no command, no z.

    The lifted law's virtual agent (2) halts the formation; under the gradient law, which has
    no z, each agent (here 1) halts itself.  The lifted run never lifts: the same trajectory.
    """
    from k4_formation_msgs_py import conversions as conv
    params, res = _convoy()
    agent = make_agent(ros_context, {**params, 'lockstep': False, 'control_law': law}, agent_id)
    try:
        sent, zs = [], []
        send, publish_z = agent._send, agent._publish_z
        agent._send = lambda cmd, stamp: (sent.append((stamp, np.array(cmd))), send(cmd, stamp))
        agent._publish_z = lambda z, stamp, gradient=False: (zs.append(stamp),
                                                             publish_z(z, stamp, gradient))
        turns = np.full(len(res.trajectory), 0.7)
        rows = list(_measured(res.trajectory, agent_id - 1, turns))
        for k, rel, _ in rows + [(1826 + j, rows[-1][1], None) for j in range(20)]:
            agent._on_measurement(conv.measurements_to_cdr(agent_id, rel, k * DT_NS))
        assert agent.halt.deadlock == {'step': 1825, 'pairs': [[1, 4]]}
        stamps = [s for s, _ in sent]
        assert stamps == list(range(0, 1826 * DT_NS, DT_NS))       # one command per step ...
        assert np.linalg.norm(sent[-2][1]) > 0.1 and not np.any(sent[-1][1])   # ... the last 0
        assert (max(zs) <= 1825 * DT_NS) if law == 'lifted' else not zs   # no z after it
    finally:
        agent.destroy_node()


def test_an_agent_that_holds_z_halts_itself_without_the_z_watchdog(ros_context):
    """Agent 1 of the lifted law, input_timeout 0: its own watch stops it, not the virtual agent.

    Fed z (as the virtual agent publishes it) and its measurements up to the declared step,
    then measurements alone (the virtual agent has halted: no more z, and no watchdog to see
    it), it sends one zero command at the model's step and nothing after.
    """
    from k4_formation_msgs_py import conversions as conv
    params, res = _convoy()
    agent = make_agent(ros_context, {**params, 'lockstep': False, 'input_timeout': 0.0}, 1)
    try:
        sent = []
        send = agent._send
        agent._send = lambda cmd, stamp: (sent.append((stamp, np.array(cmd))), send(cmd, stamp))
        rows = list(_measured(res.trajectory, 0, np.full(len(res.trajectory), -1.1)))
        for k, rel, row in rows:
            agent._on_z(conv.virtual_z_to_cdr(2, row[8], k * DT_NS, row[13] == 1.0))
            agent._on_measurement(conv.measurements_to_cdr(1, rel, k * DT_NS))
        for j in range(20):
            agent._on_measurement(conv.measurements_to_cdr(1, rows[-1][1], (1826 + j) * DT_NS))
        assert agent.halt.deadlock == {'step': 1825, 'pairs': [[1, 4]]}
        assert [s for s, _ in sent] == list(range(0, 1826 * DT_NS, DT_NS))
        assert np.linalg.norm(sent[-2][1]) > 0.1 and not np.any(sent[-1][1])
    finally:
        agent.destroy_node()


@pytest.mark.parametrize('agent_id, extra, watches', [
    (2, {'lockstep': True}, False), (2, {'lockstep': False, 'safety_distance': 0.0}, False),
    (1, {'lockstep': False}, True), (2, {'lockstep': False}, True),
    (1, {'lockstep': False, 'control_law': 'gradient'}, True),
    (1, {'lockstep': True, 'control_law': 'gradient'}, False)])
def test_every_agent_watches_only_in_real_time_with_the_filter(
        ros_context, agent_id, extra, watches):
    params, _ = _convoy()
    agent = make_agent(ros_context, {**params, **extra}, agent_id)
    try:
        assert (agent.halt is not None) == watches
    finally:
        agent.destroy_node()
