"""Faults: lossy, late and noisy links, agents and simulator restarted, hostile messages.

Each test injects one fault and asserts the outcome; the figures they measure are in the
README's fault table.
"""

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.geometry import shape_error
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate
from k4_formation_msgs_py.isolation import mapped_paths
from k4_testing import (PAPER_REALIZATION, Monitor, FAULT_PARAMS, Processes, UDP_ONLY,
                        fifo_permitted, make_system, paper_params, run_script, run_system,
                        spinning, write_config)


def run(cfg, tmp_path, timeout=90):
    summary = tmp_path / f'summary_{time.monotonic_ns()}.json'
    proc = run_script(['./run_formation.sh', '--config', cfg, '--summary', str(summary),
                       '--timeout', str(timeout - 20)], timeout=timeout + 30)
    assert summary.exists(), proc.stderr[-3000:]
    return proc.returncode, json.loads(summary.read_text())


@pytest.mark.realtime
@pytest.mark.slow
def test_twenty_percent_measurement_loss_is_survived(tmp_path):
    cfg = write_config(tmp_path, lockstep=False, measurement_drop=0.2, seed=3,
                       realtime_priority=10)
    rc, s = run(cfg, tmp_path)
    assert rc == 0 and s['converged'] and s['max_abs_distance_error'] <= 1e-3
    sent = 4 * (s['steps'] + 1)
    assert 0.15 < s['dropped_measurements'] / sent < 0.25
    # the simulator's loop ran at SCHED_FIFO 10 (as asked) wherever that is permitted
    assert s['realtime_priority'] == (10 if fifo_permitted(10) else 0)


PRIORITY_PROBE = """
import errno, json, os, sys, threading
from k4_formation_agent.runtime import RealtimePriority
if sys.argv[2] == 'deny':            # as without the right: the second thread is refused
    real, calls = os.sched_setscheduler, []
    def refuse(tid, policy, param):
        calls.append(tid)
        if policy == os.SCHED_FIFO and len(calls) > 1:
            raise PermissionError(errno.EPERM, 'Operation not permitted')
        real(tid, policy, param)
    os.sched_setscheduler = refuse
idle = threading.Event()               # a second thread, there until the probe ends
threading.Thread(target=idle.wait, daemon=True).start()
lines = []
prio = RealtimePriority(int(sys.argv[1]), lines.append)
out = {}
def later():                         # a thread started while the priority is on
    out['later'] = os.sched_getscheduler(0)
t = threading.Thread(target=later)
t.start()
t.join()
def policies():
    seen = set()
    for tid in os.listdir('/proc/self/task'):
        try:
            seen.add(os.sched_getscheduler(int(tid)))
        except ProcessLookupError:   # a thread that ended after the listing
            pass
    return sorted(seen)
out.update(applied=prio.applied, lines=lines, all=policies())
prio.leave()
out['after'] = policies()
idle.set()
print(json.dumps(out))
"""


def _probe_priority(priority, mode):
    proc = subprocess.run([sys.executable, '-c', PRIORITY_PROBE, str(priority), mode],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


SETTLE_PROBE = """
import gc, json, sys
from rclpy.node import Node
from k4_formation_agent.runtime import run_node
seen = {}
class Probe(Node):
    def __init__(self):
        super().__init__('settle_probe')
        self.built = [[i] for i in range(20000)]     # made with the node
        self.polls = 0
    def finished(self):
        seen['frozen'] = gc.get_freeze_count()
        self.polls += 1
        return self.polls > 2
    def exit_code(self):
        return 0
    def request_stop(self, reason):
        pass
code = run_node(Probe, 'probe', [sys.argv[0]])
print(json.dumps({'code': code, **seen}))
"""


def test_a_node_process_keeps_what_it_was_built_from_out_of_the_collector():
    """run_node freezes the heap once the node is built (no collection walks it in a loop)."""
    proc = subprocess.run([sys.executable, '-c', SETTLE_PROBE], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out['code'] == 0 and out['frozen'] >= 20000, out


@pytest.mark.parametrize('mode', ['as_is', 'deny'])
def test_the_loop_priority_is_taken_where_permitted_and_one_line_where_not(mode):
    """Every thread at SCHED_FIFO, later ones too, back after leave(); refused: one line."""
    fifo, other = os.SCHED_FIFO, os.SCHED_OTHER
    out = _probe_priority(10, mode)
    if mode == 'as_is' and fifo_permitted(10):
        assert out['applied'] == 10 and out['lines'] == []
        assert out['all'] == [fifo] and out['later'] == fifo
    else:                            # refused part way: the threads already set go back
        assert out['applied'] == 0 and out['all'] == [other] and out['later'] == other
        assert len(out['lines']) == 1, out['lines']
        assert out['lines'][0].startswith('realtime_priority 10: not permitted ('), out
    assert out['after'] == [other]
    off = _probe_priority(0, mode)       # 0: the scheduling left alone, nothing said
    assert off['applied'] == 0 and off['lines'] == [] and off['all'] == [other]


@pytest.mark.realtime
@pytest.mark.slow
def test_jittered_20ms_delay_is_survived_at_reduced_gain(tmp_path):
    # uncompensated (the paper's law as measured): dt 0.01 at 100 Hz, gain 0.25:
    # dt*gain*lambda_max = 0.36 < 2 sin(pi/14) = 0.445, the bound for a command applied up
    # to three steps late
    cfg = write_config(tmp_path, lockstep=False, measurement_delay=0.02,
                       measurement_jitter=0.005, gain=0.25, max_steps=8000,
                       delay_compensation='off')
    rc, s = run(cfg, tmp_path, timeout=120)
    assert rc == 0 and s['converged']


@pytest.mark.realtime
@pytest.mark.parametrize('delay,compensation,converges', [
    (0.005, 'off', True), (0.03, 'off', False), (0.03, 'own_motion', True)])
@pytest.mark.slow
def test_delay_bound_at_full_gain(tmp_path, delay, compensation, converges):
    """Gain 1, dt 0.01: uncompensated, dt*gain*lambda_max = 1.45 only tolerates commands
    applied at the next tick (< 2); a delay that pushes them one tick later needs < 1: it
    fails.  Compensated (the default), the agents predict their own motion over the loop the
    world reports, and the same delay converges.

    The bound counts ticks, not seconds: the ticks here are 20 ms apart (50 Hz), so 5 ms lands
    before the next tick and 30 ms one tick later with a wide margin either way, even on a
    loaded machine (at 100 Hz, 5 ms left 5 ms minus the round trip: a CI machine missed it).
    """
    cfg = write_config(tmp_path, lockstep=False, measurement_delay=delay, rate_hz=50.0,
                       max_steps=1000,          # 20 s of wall time; 332 steps converge
                       delay_compensation=compensation)
    rc, s = run(cfg, tmp_path)
    assert s['converged'] is converges, s['note']
    if not converges:
        assert rc == 1 and (s['max_abs_distance_error'] > 0.1 or 'diverged' in s['note'])


def noisy_run(context, sigma, steps=3000):
    """A lockstep run of the five nodes in one process (the simulator adds the noise, seeded):
    the tail's mean shape error [m] and the centroid's drift [m/s]."""
    params = paper_params(measurement_noise=sigma, convergence_tolerance=0.0, max_steps=steps,
                          seed=7)
    out = run_system(context, params, timeout=120.0)
    assert not out.summary['converged'] and out.summary['steps'] == steps   # tolerance 0
    tail = out.trajectory[steps // 2:]
    shape_err = float(np.mean(np.max(np.abs(tail[:, 11:17]), axis=1)))
    centroid = tail[:, 2:10].reshape(-1, 4, 2).mean(axis=1)
    drift = float(np.linalg.norm(centroid[-1] - centroid[0]) / (tail[-1, 1] - tail[0, 1]))
    return shape_err, drift


@pytest.mark.slow
def test_measurement_noise_gives_bounded_shape_error_and_drift(ros_context):
    scale = parse(paper_params()).spec.scale
    clean_err, clean_drift = noisy_run(ros_context, 0.0)
    results = {s: noisy_run(ros_context, s) for s in (0.001, 0.01)}
    assert clean_err < 1e-9 and clean_drift < 1e-12        # no noise: exact, no drift at all
    for sigma, (err, drift) in results.items():
        assert 0 < err < 10 * sigma * scale                  # bounded by the noise level
        assert drift > 0
    (e1, d1), (e2, d2) = results[0.001], results[0.01]
    assert 3 < e2 / e1 < 30 and d2 > d1                      # grows with sigma
    print(f'noise figures: {results}')


def _stamp(line):
    """The rcutils wall stamp [s] of a node's log line."""
    return float(line.split('] [')[1].split(']')[0])


def _wait_log(procs, name, text, timeout=30.0):
    """Wait until ``text`` appears in a node's log; return the wall time it was logged."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in procs.log(name).splitlines():
            if text in line:
                return _stamp(line)
        time.sleep(0.05)
    # the other nodes' last lines too: who stopped is often in another log
    others = ''.join(f'\n--- {n}:\n{procs.log(n)[-800:]}' for n in procs.procs if n != name)
    raise AssertionError(f'{name} never logged {text!r}:\n{procs.log(name)[-2000:]}{others}')


def _start_all(procs, cfg, summary, sim_cfg=None):
    procs.shm_clean()
    for i in range(1, 5):
        procs.agent(i, cfg)
    procs.simulator(sim_cfg or cfg, summary)
    _wait_log(procs, 'simulator', 'all agents up')
    # well into the run (the faults below need it past the first 20 steps, and every agent
    # holding a z): the simulator's first progress line comes progress_period (1 s) in
    _wait_log(procs, 'simulator', ' max|e|=')
    assert procs.procs['simulator'].poll() is None


def _restart(procs, i, cfg, wait=15.0):
    """Start agent ``i`` again, as a supervisor does; return (name, start wall time)."""
    name = f'agent_{i}_again'
    started = time.time()
    procs.agent(i, cfg, name=name)
    _wait_log(procs, name, 'joined run', timeout=wait)
    return name, started


def _wait_exit(procs, name, timeout=60.0):
    proc = procs.procs[name]
    proc.wait(timeout=timeout)
    return proc.returncode


def _wait_error_below(procs, tolerance, timeout=60.0):
    """Wait for a simulator progress line with max|e| <= ``tolerance`` [m]; return it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in procs.log('simulator').splitlines():
            if ' max|e|=' in line and float(line.split(' max|e|=')[1].split()[0]) <= tolerance:
                return line
        assert procs.procs['simulator'].poll() is None, procs.log('simulator')[-2000:]
        time.sleep(0.1)
    log = procs.log('simulator')[-2000:]
    raise AssertionError(f'max|e| never reached {tolerance:g}:\n{log}')


def test_the_fault_formation_tolerates_three_late_ticks_and_converges_fast():
    """What ``FAULT_PARAMS`` claims: a = dt*gain*lambda_max below the three-tick delay bound
    (no more than the gain 0.25 it replaced), and the same 1e-5 reached in under a fifth of the
    paper's steps at that gain."""
    from k4_formation_agent.core.linearization import delay_bound
    fast, slow = parse(paper_params(**FAULT_PARAMS)), parse(paper_params(gain=0.25))
    a_fast, a_slow = (c.sim.dt * c.spec.gain * linearize(c.spec).lambda_max
                      for c in (fast, slow))
    assert a_fast <= a_slow and a_fast < delay_bound(3)
    steps = [simulate(c.spec, c.sim.initial_positions, c.sim.initial_virtual_z, c.sim.dt,
                      20000, 1e-5).steps for c in (fast, slow)]
    assert steps[0] < steps[1] / 5, steps


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize('policy', ['warn', 'hold'])
def test_agent_killed_and_restarted_rejoins(tmp_path, policy):
    # The three others reach the shape around the frozen agent 2 while it is down; the run
    # must not end there (it did, measured: the restarted agent then found no run to join).
    # hold: the killed process's endpoints stay on the graph (its DDS lease: 20 s), beside
    # the new ones under the same name; the GID tells they are a dead process's, and the
    # restarted agent is the formation's own (graphwatch: "A restarted node").
    cfg = write_config(tmp_path, lockstep=False, max_steps=100000, convergence_tolerance=1e-5,
                       foreign_publishers=policy, **FAULT_PARAMS)
    procs = Processes(tmp_path, UDP_ONLY)           # a SIGKILL ahead
    summary = str(tmp_path / 'summary.json')
    try:
        _start_all(procs, cfg, summary)
        # no shared memory that a SIGKILL could leave wedged: no node maps a port
        mapped = mapped_paths(q.pid for q in procs.procs.values())
        ports = [p for p in mapped if '/fastrtps_port' in p]
        assert not ports, ports
        procs.kill('agent_2')          # what a supervisor does
        # the simulator's watchdog holds agent 2 still; the others keep running
        _wait_log(procs, 'simulator', 'agent 2 silent')
        # ... and reach the shape around it, which does not end the run
        _wait_log(procs, 'simulator', 'within tolerance, but agent(s) 2 held still')
        time.sleep(1.0)
        assert all(procs.procs[n].poll() is None for n in ('agent_1', 'agent_3', 'agent_4',
                                                           'simulator'))
        name, restarted = _restart(procs, 2, cfg)
        rejoin = _wait_log(procs, name, 'first measurements') - restarted
        back = _wait_log(procs, 'simulator', 'agent 2 is commanding again')
        assert _wait_exit(procs, 'simulator') == 0
        s = json.loads(open(summary).read())
        assert s['converged'] and s['max_abs_distance_error'] <= 1e-5
        assert s['foreign_publishers'] == []
        assert _wait_log(procs, 'simulator', 'CONVERGED after') >= back
        print(f'agent 2 restart: first measurements {rejoin:.2f} s after the process started; '
              f'commands up to {s["max_command_lag_steps"]} steps late')
    finally:
        procs.stop_all()


@pytest.mark.realtime
@pytest.mark.slow
def test_virtual_agent_restart_reinitialises_z_and_others_hold_still(tmp_path):
    # No convergence stop: agents 1-3 hold still by commanding zero (stale z), which the
    # simulator cannot tell from a command, so a run with a tolerance could end around one
    # that has not heard the new z yet.  The test ends the run once the shape is reached.
    cfg = write_config(tmp_path, lockstep=False, max_steps=100000, input_timeout=0.3,
                       convergence_tolerance=0.0, **FAULT_PARAMS)
    procs = Processes(tmp_path, UDP_ONLY)           # a SIGKILL ahead
    summary = str(tmp_path / 'summary.json')
    try:
        _start_all(procs, cfg, summary)
        procs.kill('agent_4')
        for i in (1, 2, 3):       # watchdog: no fresh z, so hold still
            _wait_log(procs, f'agent_{i}', 'commanding zero velocity', timeout=10)
        assert procs.procs['simulator'].poll() is None
        name, restarted = _restart(procs, 4, cfg)
        t_init = _wait_log(procs, name, f'virtual z initialised to {FAULT_PARAMS["alpha"]:g} ')
        resumed = max(_wait_log(procs, f'agent_{i}', 'resuming') for i in (1, 2, 3))
        line = _wait_error_below(procs, 1e-5)
        assert _stamp(line) >= resumed
        procs.procs['simulator'].terminate()
        _wait_exit(procs, 'simulator', timeout=10)
        s = json.loads(open(summary).read())
        assert s['max_abs_distance_error'] <= 1e-5 and abs(s['virtual_z']) > 0.5
        print(f'agent 4 restart: z re-initialised {t_init - restarted:.2f} s after start; '
              f'commands up to {s["max_command_lag_steps"]} steps late')
    finally:
        procs.stop_all()


@pytest.mark.realtime
@pytest.mark.slow
def test_simulator_restart_agents_idle_then_resume(ros_context, tmp_path):
    cfg = write_config(tmp_path, lockstep=False, max_steps=100000)
    endless = write_config(tmp_path, 'endless.yaml', lockstep=False, max_steps=100000,
                           convergence_tolerance=0.0)
    procs = Processes(tmp_path, UDP_ONLY)           # a SIGKILL ahead
    mon = Monitor(ros_context)
    try:
        _start_all(procs, cfg, str(tmp_path / 'first.json'), sim_cfg=endless)
        procs.kill('simulator')
        mon.spin_until(lambda: False, 2.0)           # drain what was in flight
        heard = sum(len(c) for c in mon.commands.values())
        mon.spin_until(lambda: False, 1.0)
        # agents idle safely: alive, and silent once measurements stop
        assert all(procs.procs[f'agent_{i}'].poll() is None for i in range(1, 5))
        assert sum(len(c) for c in mon.commands.values()) == heard
        second = tmp_path / 'second.json'
        procs.simulator(cfg, str(second), name='simulator_again')
        assert _wait_exit(procs, 'simulator_again') == 0
        s = json.loads(second.read_text())
        assert s['converged']
        assert shape_error(np.reshape(s['positions'], (4, 2)), PAPER_REALIZATION) < 1e-2
        _wait_log(procs, 'agent_4', 'simulator restarted')
        # once per run (real time has no resend: the first sample seen may be step 0 or 1)
        assert procs.log('agent_4').count('virtual z initialised to 1 at t = ') == 2
    finally:
        mon.close()
        procs.stop_all()


def _model(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True)


def _spin_to_step(sim, step, executor, own):
    """Spin both executors until the simulator reaches ``step`` (30 s), then shut ``own`` down.

    ``own`` runs the node that is about to die: rclpy 7.1.6's EventsExecutor still calls the
    callbacks of a node removed from it, so the "process" that dies takes its executor along.
    """
    deadline = time.monotonic() + 30.0
    while sim.step < step and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.001)
        own.spin_once(timeout_sec=0.001)
    assert sim.step >= step, sim.step
    own.shutdown()


def test_simulator_restarted_alone_mid_run_starts_its_own_run(ros_context):
    """The agents keep running; the new simulator's run starts at its own step 0, with its own
    z, and equals its centralised model in lockstep (the old run's latched z is ignored)."""
    from k4_formation_agent.runtime import make_executor, spin_until
    from k4_formation_sim.sim_node import SimulatorNode
    from rclpy.parameter import Parameter

    params = paper_params(max_steps=6000)
    # another start, so the old run's z would show if it were used
    second = {**params, 'initial_positions': [1.0, -1.0, 2.0, 3.0, -1.5, 2.5, 3.0, -1.0]}
    sim, agents = make_system(ros_context, params)
    # the first simulator on an executor of its own (its graph watch, called after removal,
    # raised InvalidHandle on a destroyed node in one suite run under load)
    own = make_executor(ros_context)
    own.add_node(sim)
    with spinning(ros_context, agents) as executor:
        _spin_to_step(sim, 150, executor, own)
        first_run = sim.run_id
        sim.destroy_node()                           # killed mid-run; the agents keep running
        sim2 = SimulatorNode(context=ros_context, keep_trajectory=True, parameter_overrides=[
            Parameter(k, value=v) for k, v in second.items()])
        executor.add_node(sim2)
        try:
            assert spin_until(executor, sim2.finished, 60.0), sim2.step
            assert sim2.run_id != first_run
            assert [a.run_id for a in agents] == [sim2.run_id] * 4
            ref = _model(second)
            s = sim2.summary
            assert s['converged'] and s['run_id'] == sim2.run_id
            assert s['steps'] == len(ref.trajectory) - 1
            np.testing.assert_allclose(sim2.trajectory.array()[:, 2:11], ref.trajectory[:, :9],
                                       rtol=0, atol=1e-9)
        finally:
            executor.remove_node(sim2)
            sim2.destroy_node()


def test_agent_restarted_mid_run_rejoins_and_the_run_equals_the_model(ros_context):
    from k4_formation_agent.agent_node import AGENT_KEYS, AgentNode
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import topics
    from rclpy.parameter import Parameter

    from k4_formation_agent.runtime import make_executor

    params = paper_params(max_steps=6000)
    sim, agents = make_system(ros_context, params)
    # agent 2 on an executor of its own (_spin_to_step)
    own = make_executor(ros_context)
    own.add_node(agents[1])
    with spinning(ros_context, [sim, agents[0], agents[2], agents[3]]) as executor:
        _spin_to_step(sim, 150, executor, own)
        agents[1].destroy_node()                     # its last words: one zero command
        agent_params = {k: v for k, v in params.items() if k in AGENT_KEYS}
        again = AgentNode(context=ros_context, namespace=topics.agent_namespace(2),
                          parameter_overrides=[Parameter(k, value=v) for k, v in
                                               {**agent_params, 'agent_id': 2}.items()])
        executor.add_node(again)
        try:
            assert spin_until(executor, sim.finished, 60.0), sim.step
            assert again.run_id == sim.run_id and again.measurements_seen > 0
            assert sim.summary['converged']
            ref = _model(params)
            np.testing.assert_allclose(sim.trajectory.array()[:, 2:11], ref.trajectory[:, :9],
                                       rtol=0, atol=1e-9)
        finally:
            executor.remove_node(again)
            again.destroy_node()


def test_z_inbox_uses_only_the_joined_run():
    from k4_formation_agent.zinbox import ZInbox
    box = ZInbox(size=8)
    box.join(11, 0)
    assert box.put(11, 100, (1.0, False), 5) and box.latest == (1.0, False)
    assert not box.put(22, 0, (9.0, False), 6)       # a new run's z before its announcement
    assert box.at(0) is None and box.latest == (1.0, False) and box.other_runs == 1
    box.join(22, 7)
    assert box.at(0) == (9.0, False) and box.at(100) is None and box.latest == (9.0, False)
    for k in range(20):
        box.put(22, k, (float(k), False), 8)
    assert len(box._samples) == 8 and box.at(19) == (19.0, False) and box.at(0) is None
    box.forget_after(15)
    assert box.at(16) is None and box.at(15) == (15.0, False)


def test_z_inbox_keeps_the_newest_stamps_as_a_full_scan_would():
    """The inbox drops its oldest stamp when full (kept in a heap, not found by a scan):
    random stamps, repeats, two runs, joins and a simulator going back all keep the same
    samples as the plain rule "drop the smallest stamp" (ties: the smaller run id)."""
    from k4_formation_agent.zinbox import ZInbox
    rng = np.random.default_rng(5)
    box, ref = ZInbox(size=16), {}
    box.join(1, 0)
    for k in range(3000):
        r = rng.random()
        if r < 0.01:
            run = int(rng.integers(1, 3))
            box.join(run, 0)
            ref = {key: v for key, v in ref.items() if key[0] == run}
            continue
        if r < 0.02:
            stamp = int(rng.integers(0, k + 1))
            box.forget_after(stamp)
            ref = {key: v for key, v in ref.items() if key[0] != box.run or key[1] <= stamp}
            continue
        run, stamp = int(rng.integers(1, 3)), int(k - rng.integers(0, 40))
        box.put(run, stamp, (float(k), False), 0)
        ref[(run, stamp)] = (float(k), False)
        while len(ref) > 16:
            del ref[min(ref, key=lambda key: (key[1], key[0]))]
        assert box._samples == ref


def test_hostile_measurements_never_reach_a_command(ros_context):
    from geometry_msgs.msg import PoseArray
    from k4_formation_agent.runtime import spin_until
    from k4_formation_msgs_py import conversions as conv
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node

    params = paper_params(convergence_tolerance=0.0, max_steps=400)
    sim, agents = make_system(ros_context, params)
    intruder = Node('intruder', context=ros_context)
    pub = intruder.create_publisher(PoseArray, topics.measurements_topic(1), qos.control_qos())
    with spinning(ros_context, [sim, *agents, intruder]) as executor:
        assert spin_until(executor, lambda: sim.step > 0, 10.0)
        for bad in ('nan', 'size', 'frame'):
            msg = conv.measurements_to_msg(1, np.ones((3, 2)), sim.step * 10_000_000)
            if bad == 'nan':
                msg.poses[0].position.x = math.nan
            elif bad == 'size':
                msg.poses = msg.poses[:2]
            else:
                msg.header.frame_id = 'agent_2'
            for _ in range(5):
                pub.publish(msg)
                executor.spin_once(timeout_sec=0.01)
        assert spin_until(executor, sim.finished, 60.0)
        assert agents[0].rejected >= 3
        cfg = parse(params)
        ref = simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                       cfg.sim.dt, cfg.sim.max_steps, 0.0, record=True)
        np.testing.assert_allclose(sim.trajectory.array()[:, 2:11], ref.trajectory[:, :9], atol=1e-6)


def test_delay_bound_formula_matches_the_linearisation():
    """README's bound: a command applied d ticks late is stable iff
    dt*gain*lambda_max < 2 sin(pi / (2 (2d + 1)))."""
    lam = linearize(parse(paper_params()).spec).lambda_max
    for d, gain, stable in ((0, 1.0, True), (1, 1.0, False), (1, 0.5, True), (2, 0.5, False),
                            (2, 0.25, True)):
        a = 0.01 * gain * lam
        x = [1.0] * (d + 1)
        for _ in range(3000):
            x.append(x[-1] - a * x[-1 - d])
        assert (abs(x[-1]) < 1e-3) is stable
        assert (a < 2 * math.sin(math.pi / (2 * (2 * d + 1)))) is stable


def test_a_run_is_not_converged_while_an_agent_is_held_for_want_of_commands():
    from k4_formation_sim.run import HeldCommands, StopRules
    said = []
    held = HeldCommands(0.2, lambda level, text: said.append(text))
    stop = StopRules(tolerance=1e-5, max_steps=1000, wall_timeout=0.0, scale=1.0)
    s = 1_000_000_000
    for i in range(1, 5):
        held.command(i, 0, np.ones(2), now_ns=0)
    held.command(2, 0, np.ones(2), now_ns=0)
    v = held.velocities(int(0.1 * s))
    assert held.held() == () and np.all(v == 1)
    assert stop.verdict(10, 1e-6, 0.1, held=held.held()) == (True, 'max |distance error| <= '
                                                                   '1e-05 m')
    for i in (1, 3, 4):                   # agent 2 goes silent
        held.command(i, 1, np.ones(2), now_ns=int(0.3 * s))
    v = held.velocities(int(0.35 * s))
    assert held.held() == (2,) and np.all(v[1] == 0) and np.all(v[[0, 2, 3]] == 1)
    assert any('agent 2 silent' in t for t in said)
    assert stop.verdict(10, 1e-6, 0.35, held=held.held()) is None     # the shape, not the end
    assert stop.verdict(1000, 1e-6, 0.35, held=(2,)) == (False, 'max_steps 1000 reached')
    held.command(2, 2, np.ones(2), now_ns=int(0.4 * s))
    held.velocities(int(0.45 * s))
    assert held.held() == () and 'agent 2 is commanding again' in said
    assert stop.verdict(11, 1e-6, 0.45, held=held.held())[0]


def test_held_commands_measure_how_late_each_command_arrives():
    from k4_formation_sim.run import HeldCommands
    dt_ns = 10_000_000
    held = HeldCommands(0.2, lambda level, text: None, dt_ns)
    for i in range(1, 5):
        held.command(i, 5 * dt_ns, np.ones(2), now_ns=0, step=5)   # answers step 5: on time
    assert held.lag_summary() == {'max_command_lag_steps': 0, 'late_commands': 0,
                                  'overtaken_commands': 0}
    held.command(1, 5 * dt_ns, np.ones(2), now_ns=1, step=6)       # one step late
    held.command(2, 3 * dt_ns, np.ones(2), now_ns=1, step=7)       # from a backlog
    for _ in range(20):                  # a held command is not late again at every tick
        held.velocities(2)
    assert held.lag_summary() == {'max_command_lag_steps': 4, 'late_commands': 2,
                                  'overtaken_commands': 1}     # older than the one held
