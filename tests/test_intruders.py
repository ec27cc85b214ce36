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
from k4_testing import make_system, paper_params, Processes, write_config


class Spoofer:
    """A test node publishing well-formed measurements to agent 1 at 50 Hz, own executor."""

    def __init__(self, context, stamp) -> None:
        from geometry_msgs.msg import PoseArray
        from k4_formation_agent.runtime import make_executor
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        from rclpy.node import Node

        self.node = Node('spoofer', context=context)
        pub = self.node.create_publisher(PoseArray, topics.measurements_topic(1),
                                         qos.control_qos())
        rel = np.array([[3.0, 0.5], [1.0, 1.0], [-2.0, 2.0]])   # plausible, and wrong
        self.sent = 0

        def send():
            pub.publish(conv.measurements_to_msg(1, rel, stamp()))
            self.sent += 1

        self.node.create_timer(0.02, send)
        # its own executor: the EventsExecutor still calls a removed node's callbacks
        self.executor = make_executor(context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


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
    assert all(a.foreign.seen == [] for a in agents)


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
    params = paper_params(max_steps=20000)
    sim, agents = make_system(ros_context, params, {'foreign_publishers': 'hold'})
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


@pytest.mark.parametrize('policy', ['ignore', 'HOLD'])
def test_foreign_publishers_key_takes_warn_or_hold(tmp_path, policy):
    from k4_testing import executable, run_script
    cfg = write_config(tmp_path, foreign_publishers=policy)
    r = run_script([executable('k4_formation_sim', 'simulator'), '--ros-args', '--params-file',
                    cfg], timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert f"foreign_publishers: expected 'warn' or 'hold', got '{policy}'" in lines[0]
