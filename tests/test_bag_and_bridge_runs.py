"""run_formation.sh --bag (rosbag2, MCAP) and --pose-bridge, end to end."""

from __future__ import annotations

import json
import os
import time

from k4_testing import FAULT_PARAMS, ROOT, run_script, write_config
import numpy as np
import pytest
import yaml


def _read_bag(path):
    from rosbags.highlevel import AnyReader
    from pathlib import Path
    out: dict[str, list] = {}
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


@pytest.mark.slow
def test_lockstep_bag_holds_every_message_of_the_run(tmp_path):
    from k4_formation_sim.recording import read_csv
    bag, summary = tmp_path / 'run_bag', tmp_path / 's.json'
    proc = run_script(['./run_formation.sh', '--bag', str(bag), '--summary', str(summary),
                       '--plot', str(tmp_path / 'csv.png')], timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap' and meta['version'] == 9
    assert meta['ros_distro'] == 'jazzy'                  # as ros2 bag record writes it
    assert all(os.path.isfile(bag / f) for f in meta['relative_file_paths'])
    s = json.loads(summary.read_text())
    steps, dt_ns = s['steps'], 10_000_000
    msgs = _read_bag(bag)
    wanted = {f'/agent_{i}/{t}' for i in range(1, 5) for t in ('measurements', 'cmd_vel',
                                                                 'scenario')}
    wanted |= {'/formation/virtual_z', '/formation/state', '/formation/summary', '/clock'}
    assert wanted <= set(msgs)
    # every command of the run, from every agent: one per step (re-sends may repeat one)
    for i in range(1, 5):
        stamps = {_stamp(m) for _, m in msgs[f'/agent_{i}/cmd_vel']}
        assert stamps == {k * dt_ns for k in range(steps)}, f'agent {i}'
        assert {_stamp(m) for _, m in msgs[f'/agent_{i}/measurements']} == stamps
    # every virtual z: z(0) latched, then z(k+1) with each step's answer
    assert {_stamp(m) for _, m in msgs['/formation/virtual_z']} == {
        k * dt_ns for k in range(steps + 1)}
    assert {m.clock.sec * 10**9 + m.clock.nanosec for _, m in msgs['/clock']} == {
        k * dt_ns for k in range(steps)}
    assert json.loads(msgs['/formation/summary'][0][1].data)['steps'] == steps
    # the trajectory in the bag is the CSV's
    from k4_formation_sim.recorder import read_bag_states
    rows, csv = read_bag_states(str(bag)), read_csv(str(summary).replace('.json',
                                                                         '_trajectory.csv'))
    assert rows.shape == csv.shape == (steps + 1, 22)
    np.testing.assert_allclose(rows, csv, rtol=1e-9, atol=1e-9)
    # plot_run draws a run from the bag
    png = tmp_path / 'bag.png'
    proc = run_script([_exe('k4_formation_sim', 'plot_run'), '--bag', str(bag), '--out',
                       str(png), '--config', os.path.join(ROOT, 'config',
                                                          'paper_example.yaml')])
    assert proc.returncode == 0 and png.stat().st_size > 10_000, proc.stderr


def _exe(pkg, name):
    from k4_testing import executable
    return executable(pkg, name)


#: A summary subscriber (announced before its run subscriber) that says when it hears the run.
LISTENER = """
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from k4_formation_msgs_py import qos, topics
rclpy.init()
node = Node('summary_listener')
node.create_subscription(String, topics.SUMMARY, lambda m: None, qos.latched_qos())
node.create_subscription(String, topics.RUN, lambda m: print('run heard', flush=True),
                         qos.latched_qos())
while rclpy.ok():
    rclpy.spin_once(node, timeout_sec=0.1)
"""


def test_the_simulator_waits_for_its_summary_to_be_acknowledged(tmp_path):
    """
    A reliable sample lost on the way is re-sent only while its publisher lives, so the
    simulator waits (bounded) for the summary's acknowledgements before it exits, and says
    so when one never comes: here its one subscriber is frozen (SIGSTOP).
    """
    import signal
    from k4_formation_sim.outputs import SUMMARY_ACK_S
    from k4_testing import Processes, python, wait_for
    procs = Processes(tmp_path)
    listener = procs.start('listener', [python(), '-c', LISTENER])
    try:
        sim = procs.simulator(write_config(tmp_path, wall_timeout=120.0),
                              str(tmp_path / 's.json'))
        # the run heard: the simulator knows the listener's readers, the summary's first
        assert wait_for(lambda: 'run heard' in procs.log('listener'), 30), procs.log('listener')
        listener.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
        took, log = time.monotonic() - t0, procs.log('simulator')
        assert sim.returncode == 1 and (tmp_path / 's.json').exists(), log
        assert (f'summary not acknowledged by its 1 subscriber(s) within {SUMMARY_ACK_S:g} s'
                in log), log
        assert took >= SUMMARY_ACK_S, took
    finally:
        listener.send_signal(signal.SIGCONT)
        procs.stop_all()


def test_bag_folder_that_exists_is_refused(tmp_path):
    proc = run_script(['./run_formation.sh', '--bag', str(tmp_path)], timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith('run_formation.sh: error: --bag:')


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize('kinematics', ['single_integrator', 'unicycle'])
def test_pose_bridge_real_time_run_converges(tmp_path, kinematics):
    """
    simulator -> poses -> pose_bridge -> agents -> simulator in real time, recorded.

    The path is under test, not the machine.  No world reports the loop behind a bridge, so
    the agents do not compensate it: the law must tolerate late commands by itself.  The
    unicycles' speed limit caps what a late command does (at 50 Hz).  The unlimited cubic law
    at gain 1 (a = dt*gain*lambda_max = 1.45) tolerates no tick of delay: with a core busy,
    seven processes starting on a shared core answered their first measurements 18 ticks
    late and it diverged within 25 steps (once in three fresh-clone runs, at 50 Hz; at 100
    Hz once in two suite runs).  The single integrators therefore run the restart tests'
    formation (``FAULT_PARAMS``: a = 0.36, three ticks late tolerated), at 100 Hz.
    """
    extra = ({'kinematics': 'unicycle', 'hand_offset': 0.1, 'max_speed': 0.5,
              'max_turn_rate': 2.0, 'rate_hz': 50.0} if kinematics == 'unicycle'
             else {**FAULT_PARAMS, 'rate_hz': 100.0})
    cfg = write_config(tmp_path, **extra)
    bag, summary = tmp_path / 'bag', tmp_path / 's.json'
    proc = run_script(['./run_formation.sh', '--config', cfg, '--pose-bridge', '--realtime',
                       '--bag', str(bag), '--summary', str(summary), '--timeout', '120'],
                      timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s['converged'] and s['mode'] == 'realtime' and s['kinematics'] == kinematics
    msgs = _read_bag(bag)
    for i in range(1, 5):
        assert len(msgs[f'/robot_{i}/pose']) >= s['steps'] // 2     # poses are in the bag
        assert msgs[f'/robot_{i}/pose'][0][1].header.frame_id == 'world'
