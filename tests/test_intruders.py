"""Intruders: foreign publishers on the formation's topics are named, and ``hold`` stops them.

rclpy 7.1.6 gives no publisher identity per message, so the graph is the evidence: a node
that is not one of the formation's and publishes on a topic the formation reads is named in
the logs and the summary, and with ``foreign_publishers: hold`` the formation is held still
while it is there.
"""

import json
import signal
import time

import numpy as np
import pytest
from k4_testing import (HOLD, hold_system, make_system, none_of, own_context, paper_params,
                        Processes, record_integrations, run_system, spin_with, Spoofer, Teleop,
                        write_config)


def test_foreign_publishers_are_not_reported_in_a_clean_run(ros_context):
    from k4_formation_agent.runtime import spin_until
    from k4_testing import spinning
    sim, agents = make_system(ros_context, paper_params())
    with spinning(ros_context, [sim, *agents]) as ex:
        assert spin_until(ex, sim.finished, 60.0)
        time.sleep(0.6)
        for _ in range(20):                # the agents' watch polls every 0.5 s
            ex.spin_once(timeout_sec=0.05)
    assert sim.summary['converged'] and sim.summary['foreign_publishers'] == []
    assert all(a.inputs.watch.seen == [] for a in agents)


def test_a_spoofer_on_an_agents_measurements_is_named_in_logs_and_summary(ros_context,
                                                                         tmp_path):
    """warn (the default): the spoofer is named once by the agent and the simulator."""
    cfg = write_config(tmp_path, convergence_tolerance=0.0, max_steps=10 ** 7)
    summary = tmp_path / 'summary.json'
    procs = Processes(tmp_path)
    spoofer = None
    try:
        for i in range(1, 5):
            procs.agent(i, cfg)
        sim = procs.simulator(cfg, str(summary))
        deadline = time.monotonic() + 30
        while 'all agents up' not in procs.log('simulator') and time.monotonic() < deadline:
            time.sleep(0.05)
        assert 'all agents up' in procs.log('simulator'), procs.log('simulator')
        spoofer = Spoofer(ros_context, lambda: 0)
        name = 'foreign publisher: /spoofer on /agent_1/measurements'
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not (
                name in procs.log('simulator') and name in procs.log('agent_1')):
            spoofer.executor.spin_once(timeout_sec=0.02)
        for who in ('simulator', 'agent_1'):
            lines = [ln for ln in procs.log(who).splitlines() if name in ln]
            assert len(lines) == 1 and '[WARN]' in lines[0], procs.log(who)[-3000:]
        assert name not in procs.log('agent_2')     # not its input
        sim.send_signal(signal.SIGINT)
        assert sim.wait(timeout=30) == 1
        s = json.loads(summary.read_text())
        assert s['foreign_publishers'] == ['/spoofer on /agent_1/measurements']
        assert s['foreign_hold_s'] == 0.0
        assert 'FOREIGN PUBLISHERS (1): /spoofer on /agent_1/measurements' in procs.log(
            'simulator')
    finally:
        if spoofer is not None:
            spoofer.close()
        procs.stop_all()


def test_hold_keeps_the_formation_still_while_a_spoofer_publishes(ros_context):
    from k4_formation_agent.runtime import spin_until
    from k4_testing import spinning
    # every node reads the same params file: the agents hold too (with warn, agent 1 answers
    # the spoofed measurements, and its second answer for a step is named as well)
    params = paper_params(max_steps=20000, foreign_publishers='hold')
    with own_context() as context:              # the clean run: a participant of its own
        clean = run_system(context, params)
    sim, agents = make_system(ros_context, params, agent_extra=HOLD)
    with spinning(ros_context, [sim, *agents]) as ex:
        assert spin_until(ex, lambda: sim.step >= 100, 30.0), sim.step
        spoofer = Spoofer(ros_context, lambda: sim.step * 10_000_000)   # the current step

        def spin_both(until, timeout):
            deadline = time.monotonic() + timeout
            while not until() and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.005)
                spoofer.executor.spin_once(timeout_sec=0.005)
            return until()

        try:
            assert spin_both(lambda: sim.holding, 10.0)
            step, p = sim.step, sim.world.p.copy()
            sent = spoofer.sent
            spin_both(lambda: False, 2.0)                  # it keeps publishing: 2 s
            assert spoofer.sent > sent + 50
            assert sim.holding and sim.step == step
            np.testing.assert_array_equal(sim.world.p, p)  # not moved at all
        finally:
            spoofer.close()
        assert spin_until(ex, lambda: not sim.holding, 10.0)
        assert spin_until(ex, sim.finished, 60.0), sim.step
    s = sim.summary
    assert s['converged'] and s['steps'] > step
    assert s['foreign_publishers'] == ['/spoofer on /agent_1/measurements']
    assert s['foreign_hold_s'] >= 2.0
    # held, drained and asked again, the lockstep run is the clean one
    np.testing.assert_allclose(sim.trajectory.array(), clean.trajectory, rtol=0, atol=1e-9)


@pytest.mark.parametrize('node', ['simulator', 'agent'])
@pytest.mark.parametrize('policy', ['ignore', 'HOLD'])
def test_foreign_publishers_key_takes_warn_or_hold(tmp_path, policy, node):
    from k4_testing import executable, run_script
    cfg = write_config(tmp_path, foreign_publishers=policy)
    exe = (['k4_formation_sim', 'simulator'] if node == 'simulator'
           else ['k4_formation_agent', 'agent'])
    extra = [] if node == 'simulator' else ['-r', '__ns:=/agent_1', '-p', 'agent_id:=1']
    r = run_script([executable(*exe), '--ros-args', *extra, '--params-file', cfg], timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert f"foreign_publishers: expected 'warn' or 'hold', got '{policy}'" in lines[0]


# --- fail closed: an intruder that is there before the run ---------------------------------

#: A real-time run that never ends by itself (the tests stop it).
ENDLESS = {'lockstep': False, 'max_steps': 10 ** 6, 'convergence_tolerance': 0.0}

def _teleop_name(stolen: bool) -> str:
    return ('2 publishers as /agent_2/agent on /agent_2/cmd_vel' if stolen
            else '/teleop on /agent_2/cmd_vel')


def _run_with_teleop_first(ros_context, params: dict, stolen: bool, hold_s: float = 1.5):
    """
    Start the intruder, then the formation under ``hold``; check that step 0 waits and that
    nothing moves while the intruder is there, then let it go and run to the end.
    """
    from k4_testing import spinning
    teleop = Teleop(ros_context, stolen)
    sim, agents = make_system(ros_context, params, HOLD, agent_extra=HOLD)
    integrated = record_integrations(sim)
    # there before the run: discovered by the simulator (matched) before it spins at all
    assert teleop.matched(sim._cmd_subs[1])
    with spinning(ros_context, [sim, *agents]) as ex:
        try:
            # the formation is up (its agents announced this run), but step 0 waits
            assert spin_with(ex, teleop, lambda: sim.start_gate.missing() == [], 20.0), \
                sim.start_gate.missing()
            p0 = sim.world.p.copy()
            spin_with(ex, teleop, lambda: False, hold_s)
            assert teleop.sent > 20
            assert not sim._started and sim.step == 0 and integrated == []
            assert any('only the formation\'s own publishers' in m
                       for m in sim.missing_agents()), sim.missing_agents()
            np.testing.assert_array_equal(sim.world.p, p0)
            assert _teleop_name(stolen) in sim.foreign.seen
        finally:
            teleop.close()
        assert spin_with(ex, None, sim.finished, 60.0), sim.step
    assert none_of(integrated)
    return sim


@pytest.mark.parametrize('stolen', [False, True], ids=['teleop', 'stolen_name'])
def test_hold_lockstep_an_intruder_there_first_integrates_nothing(ros_context, stolen):
    """Lockstep: step 0 waits; the run after it leaves equals the intruder-free run."""
    params = paper_params()
    with own_context() as context:              # the clean run: a participant of its own
        clean = run_system(context, params, sim_extra=HOLD,
                           agent_extra=HOLD)
    sim = _run_with_teleop_first(ros_context, params, stolen)
    s = sim.summary
    assert s['converged'] and s['steps'] == clean.summary['steps']
    np.testing.assert_allclose(sim.trajectory.array(), clean.trajectory, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s['positions'], clean.summary['positions'], rtol=0, atol=1e-9)
    assert abs(s['virtual_z'] - clean.summary['virtual_z']) <= 1e-9
    assert s['foreign_publishers'] == [_teleop_name(stolen)]
    assert s['conflicting_answers'] == 0


@pytest.mark.parametrize('stolen', [False, True], ids=['teleop', 'stolen_name'])
def test_hold_realtime_no_robot_moves_while_an_intruder_is_there(ros_context, stolen):
    """Real time: nothing moves while it is there; no command of it is ever integrated."""
    sim = _run_with_teleop_first(ros_context, paper_params(lockstep=False), stolen)
    s = sim.summary
    assert s['converged'] and s['foreign_publishers'] == [_teleop_name(stolen)]


@pytest.mark.parametrize('stolen', [False, True], ids=['teleop', 'stolen_name'])
def test_warn_names_an_intruder_that_is_there_first_before_step_0(ros_context, stolen):
    from k4_testing import spinning
    teleop = Teleop(ros_context, stolen)
    sim, agents = make_system(ros_context, paper_params(max_steps=50))
    assert teleop.matched(sim._cmd_subs[1])     # there before the run
    named_at_step_0 = []
    publish_step = sim._publish_step

    def first_step():
        if not named_at_step_0:
            named_at_step_0.append(list(sim.foreign.seen))
        publish_step()

    sim._publish_step = first_step
    with spinning(ros_context, [sim, *agents]) as ex:
        try:
            assert spin_with(ex, teleop, sim.finished, 60.0), sim.step
        finally:
            teleop.close()
    assert named_at_step_0 == [[_teleop_name(stolen)]]
    # warn does not protect: its answers race the agent's, and two different answers for one
    # step are named as well
    assert sim.summary['foreign_publishers'][0] == _teleop_name(stolen)
    assert set(sim.summary['foreign_publishers'][1:]) <= {
        'a second sender on /agent_2/cmd_vel (two different answers for a step)'}


def test_hold_realtime_an_intruder_mid_run_gets_no_command_integrated(ros_context):
    """Its first command holds the formation at once: not one of them reaches the world."""
    from k4_testing import spinning
    sim, agents = hold_system(ros_context, **ENDLESS)
    integrated = record_integrations(sim)
    with spinning(ros_context, [sim, *agents]) as ex:
        assert spin_with(ex, None, lambda: sim.step >= 50, 30.0), sim.step
        teleop = Teleop(ros_context, stolen=False)
        try:
            assert spin_with(ex, teleop, lambda: sim.holding, 10.0)
            step, p = sim.step, sim.world.p.copy()
            spin_with(ex, teleop, lambda: False, 1.0)
            assert sim.holding and teleop.sent > 20
            np.testing.assert_array_equal(sim.world.p, p)   # the step count goes on, no motion
            assert sim.step > step
        finally:
            teleop.close()
        assert spin_with(ex, None, lambda: not sim.holding, 10.0)
        assert spin_with(ex, None, lambda: sim.world.p is not None and not np.array_equal(
            sim.world.p, p), 10.0)
        sim.request_stop('test')
    assert none_of(integrated)
    assert sim.summary['foreign_publishers'] == ['/teleop on /agent_2/cmd_vel']


def test_hold_realtime_an_intruder_gone_before_its_messages_are_read_gets_none_used(
        ros_context):
    """A hit-and-run intruder (``ros2 topic pub --once``): matched, published, gone, all while
    the simulator was busy; its queued commands (stamped ahead) are dropped, never used."""
    from k4_testing import spinning
    sim, agents = hold_system(ros_context, **ENDLESS)
    integrated = record_integrations(sim)
    with spinning(ros_context, [sim, *agents]) as ex:
        assert spin_with(ex, None, lambda: sim.step >= 50, 30.0), sim.step
        teleop = Teleop(ros_context, stolen=False, stamp=lambda: (sim.step + 5) * 10_000_000)
        try:
            assert teleop.matched(sim._cmd_subs[1])
            spin_with(teleop.executor, None, lambda: teleop.sent >= 3, 2.0)   # formation idle
            assert teleop.sent >= 3
        finally:
            teleop.close()                    # gone before the simulator read a message
        step = sim.step
        assert spin_with(ex, None, lambda: sim.step >= step + 50, 30.0), sim.step
        sim.request_stop('test')
    assert none_of(integrated)
    named = sim.summary['foreign_publishers']      # as the graph happened to show it
    assert any(n == '/teleop on /agent_2/cmd_vel' or n.endswith(' on /agent_2/cmd_vel, gone '
                                                                   'before it was named')
               or n == '1 writer(s) gone before they were listed on /agent_2/cmd_vel'
               for n in named), named


def test_hold_realtime_an_agent_with_a_foreign_input_commands_zero_and_holds(ros_context):
    """The agents fail closed too: a spoofer on agent 1's measurements -> one zero, silence."""
    from k4_testing import spinning
    sim, agents = hold_system(ros_context, **ENDLESS)
    agent = agents[0]
    sent = []
    send = agent._send

    def recording(cmd, stamp):
        sent.append(np.array(cmd, dtype=float))
        send(cmd, stamp)

    agent._send = recording
    with spinning(ros_context, [sim, *agents]) as ex:
        assert spin_with(ex, None, lambda: sim.step >= 50, 30.0), sim.step
        spoofer = Spoofer(ros_context, lambda: sim.step * 10_000_000)
        try:
            assert spin_with(ex, spoofer, lambda: agent.inputs.stale, 10.0)
            n = len(sent)
            spin_with(ex, spoofer, lambda: False, 1.0)
            assert np.array_equal(sent[n - 1], np.zeros(2))        # the zero
            assert all(not np.any(c) for c in sent[n:]), sent[n:]  # then no motion
            n = len(sent)
        finally:
            spoofer.close()
        assert spin_with(ex, None, lambda: not agent.inputs.stale, 10.0)
        assert spin_with(ex, None, lambda: len(sent) > n, 10.0)    # commanding again
        sim.request_stop('test')
    assert sim.summary['foreign_publishers'] == ['/spoofer on /agent_1/measurements']


@pytest.mark.parametrize('policy', ['warn', 'hold'])
def test_lockstep_a_second_different_answer_is_counted_named_and_held(ros_context, policy):
    """
    A forged answer for step 10 comes before agent 2's own: two different answers for one
    step are evidence of a second sender.  ``hold`` drops the step's answers, holds, and asks
    again: the run equals the clean one.  ``warn`` keeps the first (the forged one).
    """
    from k4_formation_msgs_py import conversions as conv
    from k4_testing import spinning
    params = paper_params(foreign_publishers=policy)
    extra = {'foreign_publishers': policy}
    with own_context() as context:              # the clean run: a participant of its own
        clean = run_system(context, params, agent_extra=extra)
    sim, agents = make_system(ros_context, params, agent_extra=extra)
    publish_step = sim._publish_step

    def with_a_forged_answer():
        publish_step()
        if sim.step == 10 and sim.intruders.conflicting_answers == 0:
            sim._on_command(2, conv.command_to_cdr(2, np.array([0.3, -0.2]), 10 * sim._dt_ns,
                                                   False))

    sim._publish_step = with_a_forged_answer
    held_at = []
    with spinning(ros_context, [sim, *agents]) as ex:
        deadline = time.monotonic() + 60
        while not sim.finished() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
            if sim.holding and not held_at:
                held_at.append(sim.step)
        assert sim.finished()
    s = sim.summary
    assert s['conflicting_answers'] == 1 and s['converged']
    assert s['foreign_publishers'] == [
        'a second sender on /agent_2/cmd_vel (two different answers for a step)']
    if policy == 'hold':
        assert held_at == [10]
        np.testing.assert_allclose(sim.trajectory.array(), clean.trajectory, rtol=0, atol=1e-9)
    else:
        assert held_at == [] and not np.allclose(sim.trajectory.array()[11],
                                                 clean.trajectory[11], rtol=0, atol=1e-9)


def test_the_hold_watch_lets_its_nodes_go_when_the_context_shuts_down(ros_context):
    """Its matched-status handles hold the subscriptions: at shutdown they are given up, so
    a destroyed node leaves the graph then, not when the garbage collector runs."""
    import gc
    import os

    from k4_formation_agent.graphwatch import ForeignWatch
    from k4_formation_msgs_py import qos, topics
    from k4_testing import close_context
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from std_msgs.msg import String

    def listed(timeout, there):
        deadline = time.monotonic() + timeout
        while (bool(observer.get_subscriptions_info_by_topic(topic)) != there
               and time.monotonic() < deadline):
            time.sleep(0.02)
        return bool(observer.get_subscriptions_info_by_topic(topic))

    topic = topics.agent_topic(1, topics.CMD_VEL)
    observer = Node('observer', context=ros_context)
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    gc.disable()                           # only an explicit release may free them here
    try:
        node = Node('watched', context=context)
        sub = node.create_subscription(String, topic, lambda m: None,
                                       qos.reader(qos.control_qos()))
        watch = ForeignWatch(node, '/', lambda t: None, lambda t: None, strict=True)
        watch.add(topic, topics.CMD_VEL, 1, sub=sub)
        assert listed(10, True)
        node.destroy_node()
        assert listed(1, False), 'the status handle no longer holds its subscription'
        close_context(context)
        assert not listed(10, False)
    finally:
        gc.enable()
        observer.destroy_node()
