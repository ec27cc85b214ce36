"""The five nodes in one process (one Context per test, one EventsExecutor, bounded waits)."""

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.geometry import shape_error
from k4_formation_agent.core.model import simulate
from k4_testing import PAPER_REALIZATION, make_system, paper_params, run_system, spinning

LONG = dict(convergence_tolerance=0.0, max_steps=1200)


def centralised(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True)


def test_lockstep_equals_centralised_model_over_1200_steps(ros_context):
    params = paper_params(**LONG)
    run = run_system(ros_context, params, timeout=120)
    ref = centralised(params)
    assert run.summary['steps'] == 1200 == ref.steps
    assert run.trajectory.shape == (1201, 22)
    assert np.all(run.trajectory[:, 21] == 0.0)              # the virtual law throughout
    # columns: step, t, p (8), z, errors (6); every step, not just the last one
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], rtol=0, atol=1e-6)
    np.testing.assert_allclose(run.summary['positions'], ref.positions.ravel(), atol=1e-6)
    assert run.summary['virtual_z'] == pytest.approx(ref.virtual_z, abs=1e-6)
    # by step 1200 the paper example is essentially exact (and far from the start)
    assert run.summary['max_abs_distance_error'] < 1e-8
    assert shape_error(np.reshape(run.summary['positions'], (4, 2)), PAPER_REALIZATION) < 1e-8


def test_converges_on_the_paper_example_and_stops(ros_context):
    run = run_system(ros_context, paper_params(), timeout=60)
    s = run.summary
    assert s['converged'] is True and s['max_abs_distance_error'] <= 1e-3
    assert s['steps'] == centralised(paper_params()).steps
    assert len(s['positions']) == 8 and len(s['distance_errors']) == 6
    assert s['sim_time'] == pytest.approx(s['steps'] * 0.01)
    assert s['virtual_z'] > 0


@pytest.mark.slow
def test_world_trajectory_does_not_depend_on_the_agents_headings(ros_context):
    a = run_system(ros_context, paper_params(headings=[0.0, 0.0, 0.0, 0.0], **LONG), 120)
    b = run_system(ros_context, paper_params(headings=[0.3, -1.2, 2.5, 0.9], **LONG), 120)
    c = run_system(ros_context, paper_params(headings=[3.1, 1.0, -0.7, -2.9], **LONG), 120)
    world = slice(0, 17)                       # everything but the headings themselves
    np.testing.assert_allclose(a.trajectory[:, world], b.trajectory[:, world], atol=1e-9)
    np.testing.assert_allclose(a.trajectory[:, world], c.trajectory[:, world], atol=1e-9)
    np.testing.assert_array_equal(b.trajectory[:, 17:21], [[0.3, -1.2, 2.5, 0.9]] * len(b.trajectory))


@pytest.mark.parametrize('law,virtual_agent', [('gradient', 4), ('virtual', 3)])
def test_law_and_virtual_agent_are_selectable(ros_context, law, virtual_agent):
    # (virtual agent 2 would need ~100x more steps on this shape: see `analyze`)
    params = paper_params(control_law=law, virtual_agent=virtual_agent, max_steps=6000,
                          convergence_tolerance=1e-3)
    run = run_system(ros_context, params, timeout=120)
    ref = centralised(params)
    assert run.summary['converged'] and run.summary['steps'] == ref.steps
    assert run.summary['control_law'] == law
    assert np.all(run.trajectory[:, 21] == (1.0 if law == 'gradient' else 0.0))   # the law
    np.testing.assert_allclose(run.trajectory[:, 2:10], ref.trajectory[:, :8], atol=1e-6)
    if law == 'gradient':
        assert np.all(run.trajectory[:, 10] == 0.0)      # no virtual coordinate at all
    else:
        np.testing.assert_allclose(run.trajectory[:, 10], ref.trajectory[:, 8], atol=1e-6)


def test_per_agent_gains_run_distributed_equal_centralised(ros_context):
    params = paper_params(agent_gains=[0.372, 0.05, 0.637, 1.0], virtual_gain=0.497,
                          alpha=3.807, max_steps=3000)
    run = run_system(ros_context, params, timeout=120)
    ref = centralised(params)
    assert run.summary['converged'] and run.summary['steps'] == ref.steps
    assert run.summary['agent_gains'] == [0.372, 0.05, 0.637, 1.0]
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], atol=1e-6)


@pytest.mark.parametrize('ns', ['/', '/lab/f1'])
def test_agents_subscribe_only_to_their_own_measurements(ros_context, ns):
    """Names resolve in the formation namespace; with none they are exactly the old ones."""
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import topics

    sim, agents = make_system(ros_context, paper_params(), namespace=ns)
    with spinning(ros_context, [sim, *agents]) as executor:
        assert spin_until(executor, lambda: not sim.missing_agents(), 10.0)
        assert sim.get_fully_qualified_name() == topics.node_name(ns, 'simulator')
        z_topic = topics.resolve(ns, topics.VIRTUAL_Z)
        assert z_topic == ('/formation/virtual_z' if ns == '/' else
                           '/lab/f1/formation/virtual_z')
        sim_pubs = {name for name, _ in sim.get_publisher_names_and_types_by_node(
            'simulator', ns)}
        assert {topics.measurements_topic(i, ns) for i in range(1, 5)} <= sim_pubs
        assert topics.resolve(ns, topics.STATE) in sim_pubs and '/clock' in sim_pubs
        for i, agent in enumerate(agents, start=1):
            assert agent.get_fully_qualified_name() == f'{topics.agent_namespace(i, ns)}/agent'
            subs = {name for name, _ in sim.get_subscriber_names_and_types_by_node(
                topics.AGENT_NODE_NAME, topics.agent_namespace(i, ns))}
            pubs = {name for name, _ in sim.get_publisher_names_and_types_by_node(
                topics.AGENT_NODE_NAME, topics.agent_namespace(i, ns))}
            measurement_subs = {s for s in subs if s.endswith('/' + topics.MEASUREMENTS)}
            assert measurement_subs == {topics.measurements_topic(i, ns)}
            assert topics.cmd_vel_topic(i, ns) in pubs
            assert not any(topics.cmd_vel_topic(j, ns) in subs for j in range(1, 5))
            assert (z_topic in pubs) == (i == 4)
            assert (z_topic in subs) == (i != 4)
            assert topics.resolve(ns, topics.STATE) not in subs   # ground truth: monitoring


def test_malformed_and_foreign_commands_are_ignored(ros_context):
    """A foreign node publishes NaN, wrong-frame and 3-D commands on agent 1's topic."""
    import math

    from geometry_msgs.msg import TwistStamped
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import conversions as conv
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node

    params = paper_params(**LONG)
    sim, agents = make_system(ros_context, params)
    intruder = Node('intruder', context=ros_context)
    pub = intruder.create_publisher(TwistStamped, topics.cmd_vel_topic(1), qos.control_qos())
    with spinning(ros_context, [sim, *agents, intruder]) as executor:
        assert spin_until(executor, lambda: sim.step > 0, 10.0)
        bad = []
        for kind in ('nan', 'frame', 'spin'):
            msg = conv.command_to_msg(1, np.array([5.0, 5.0]), sim.step * 10_000_000)
            if kind == 'nan':
                msg.twist.linear.x = math.nan
            elif kind == 'frame':
                msg.header.frame_id = 'world'
            else:
                msg.twist.angular.z = 3.0
            bad.append(msg)
        for _ in range(20):
            for m in bad:
                pub.publish(m)
            executor.spin_once(timeout_sec=0.01)
        assert spin_until(executor, sim.finished, 120.0)
        assert sim.rejected >= 3
        ref = centralised(params)
        np.testing.assert_allclose(sim.trajectory.array()[:, 2:11], ref.trajectory[:, :9], atol=1e-6)


def test_rviz_markers_show_agents_edges_and_the_virtual_apex(ros_context):
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node
    from visualization_msgs.msg import Marker, MarkerArray

    sim, agents = make_system(ros_context, paper_params())
    viewer = Node('viewer', context=ros_context)
    got = []
    viewer.create_subscription(MarkerArray, topics.MARKERS, got.append, qos.monitoring_qos())
    with spinning(ros_context, [sim, *agents, viewer]) as executor:
        assert spin_until(executor, lambda: sim.out.marker_pub.get_subscription_count() > 0, 10)
        assert spin_until(executor, sim.finished, 60.0)
        spin_until(executor, lambda: False, 0.3)      # let the final markers arrive
        assert got, 'no MarkerArray received'
        markers = {m.id: m for m in got[-1].markers}
        p = np.reshape(sim.summary['positions'], (4, 2))
        for i in range(4):
            assert markers[i].type == Marker.SPHERE and markers[i].header.frame_id == 'world'
            assert markers[i].pose.position.x == pytest.approx(p[i, 0])
            assert markers[i].pose.position.y == pytest.approx(p[i, 1])
        edges = markers[4]
        assert edges.type == Marker.LINE_LIST and len(edges.points) == 12
        assert all(c.g > 0.9 for c in edges.colors)      # converged: every edge green
        assert markers[5].pose.position.z == pytest.approx(sim.summary['virtual_z'])


def test_lockstep_run_that_loses_an_agent_stalls_then_times_out(ros_context):
    """Agent 3 falls silent mid-run: lockstep cannot advance; wall_timeout ends it."""
    from k4_formation_agent.runtime import spin_until

    sim, agents = make_system(ros_context, paper_params(max_steps=100000,
                                                        convergence_tolerance=0.0),
                              sim_extra={'wall_timeout': 3.0, 'resend_period': 0.2})
    with spinning(ros_context, [sim, *agents]) as executor:
        assert spin_until(executor, lambda: sim.step > 5, 10.0)
        agents[2]._send = lambda cmd, stamp: None      # agent 3 stops answering
        stalled_at = sim.step
        assert spin_until(executor, sim.finished, 20.0)
        assert sim.step <= stalled_at + 1
        assert sim.summary['converged'] is False and sim.summary['steps'] > 5
        assert 'stalled at step' in sim.summary['note']


@pytest.mark.parametrize('law', ['virtual', 'hybrid'])
def test_step_0_waits_until_every_agent_hears_the_agents_it_needs(ros_context, law):
    """Agents 1-3 without the virtual agent: joined, but not ready; step 0 waits for it."""
    from k4_formation_agent.agent_node import AGENT_KEYS, AgentNode
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import topics
    from rclpy.parameter import Parameter

    params = paper_params(control_law=law, lockstep=False, max_steps=100000)
    sim, agents = make_system(ros_context, params)
    late = agents.pop()                       # agent 4, the virtual agent: not on the graph
    late.destroy_node()
    with spinning(ros_context, [sim, *agents]) as executor:
        needs = [f'agent {i} to hear the virtual z publisher' for i in (1, 2, 3)]
        assert spin_until(executor, lambda: all(n in sim.start_gate.missing() for n in needs),
                          10.0), sim.start_gate.missing()
        assert all(a.run_id == sim.run_id for a in agents)        # they have joined the run
        spin_until(executor, lambda: False, 0.5)
        assert sim.step == 0 and not sim._started
        keys = {k: v for k, v in params.items() if k in AGENT_KEYS}
        agent_4 = AgentNode(context=ros_context, namespace=topics.agent_namespace(4),
                            parameter_overrides=[Parameter(k, value=v) for k, v in
                                                 {**keys, 'agent_id': 4}.items()])
        # agent 1 keeps saying it cannot hear the virtual agent: the others are not enough
        agents[0].announcer.waiting_for = lambda: ['the virtual z publisher']
        executor.add_node(agent_4)
        try:
            assert spin_until(executor, lambda: sim.start_gate.missing() == [needs[0]], 15.0), \
                sim.start_gate.missing()
            spin_until(executor, lambda: False, 0.5)
            assert sim.step == 0 and not sim._started
            del agents[0].announcer.waiting_for          # it hears it now
            assert spin_until(executor, lambda: sim.step > 0, 15.0), sim.start_gate.missing()
            assert all(a.announcer.waiting_for() == [] for a in (*agents, agent_4))
            assert spin_until(executor, sim.finished, 60.0)
            assert sim.summary['converged']
        finally:
            executor.remove_node(agent_4)
            agent_4.destroy_node()


def test_real_time_integrates_step_0_only_once_every_agent_has_answered_it(ros_context):
    """Agent 2's commands are held back: the world stands at step 0 and sends it again; once
    they flow, the first integration carries all four agents' first commands."""
    from k4_formation_agent.runtime import spin_until
    from k4_testing import record_integrations

    sim, agents = make_system(ros_context, paper_params(lockstep=False, rate_hz=50.0,
                                                        max_steps=10),
                              sim_extra={'resend_period': 0.2})
    integrated = record_integrations(sim)
    publish, muted = agents[1]._cmd_pub.publish, [True]
    agents[1]._cmd_pub.publish = lambda msg: None if muted[0] else publish(msg)
    with spinning(ros_context, [sim, *agents]) as executor:
        assert spin_until(executor, lambda: sim._first.resends >= 2, 20.0), sim.missing_agents()
        assert sim.step == 0 and integrated == [] and sim._first.silent() == [2]
        muted[0] = False                           # it answers the next re-send of step 0
        assert spin_until(executor, sim.finished, 20.0)
    assert sim.summary['steps'] == 10
    assert np.all(np.linalg.norm(integrated[0], axis=1) > 0.01), integrated[0]


def test_real_time_gives_up_on_an_agent_that_never_answers_step_0():
    """The first answers' wait: re-sent every resend_period, ended after the limit."""
    from k4_formation_sim.run import HeldCommands
    from k4_formation_sim.startup import FirstAnswers

    held = HeldCommands(1.0, lambda level, text: None)
    sent, notes = [], []
    first = FirstAnswers(held, 0.5, 3.0, lambda: sent.append(1), notes.append)
    for i in (1, 2, 4):
        held.command(i, 0, np.ones(2), now_ns=0, step=0)
    waits = [first.poll(10.0 + 0.25 * k, 10.0) for k in range(13)]       # to 13 s
    assert all(waits) and len(sent) == first.resends == 6 and notes == []
    assert first.poll(13.25, 10.0) and notes == [
        'agent(s) 3 sent no command 3 s after step 0 (real time integrates step 0 once every '
        'agent has answered it)']
    held.command(3, 0, np.ones(2), now_ns=0, step=0)
    assert not first.poll(13.3, 10.0) and not first.waiting
    held.forget()                                  # a hold later: the run has begun anyway
    assert not first.poll(13.4, 10.0)
