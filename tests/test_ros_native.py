"""The system as a ROS 2 package: namespaces, /clock and use_sim_time, typed and live
parameters, unknown keys, scenario consistency, installed configs, QoS overrides."""

import json
import os
import subprocess
import time

import numpy as np
import pytest
import yaml
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.laws import agent_control
from k4_formation_agent.core.model import simulate
from k4_formation_agent.graphwatch import pid16_alive
from k4_testing import (Processes, ROOT, executable, make_system, paper_params, run_script,
                        run_system, spinning, write_config)

SHORT = dict(convergence_tolerance=0.0, max_steps=300)


def centralised(params):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True)


def spin_future(executor, future, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert future.done(), 'no answer from the parameter service'
    return future.result()


# --- time ----------------------------------------------------------------------------------

@pytest.mark.parametrize('use_sim_time', [True, False])
def test_lockstep_with_and_without_sim_time_equals_the_model(ros_context, use_sim_time):
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    params = paper_params(use_sim_time=use_sim_time, **SHORT)
    sim, agents = make_system(ros_context, params)
    ticks = []
    watcher = Node('k4_clock_watch', context=ros_context)
    watcher.create_subscription(Clock, topics.CLOCK, ticks.append, qos.clock_qos())
    with spinning(ros_context, [sim, *agents, watcher]) as executor:
        deadline = time.monotonic() + 60
        while not sim.finished() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert sim.finished(), f'stalled at step {sim.step}'
        ref = centralised(paper_params(**SHORT))
        np.testing.assert_allclose(sim.trajectory.array()[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
        assert sim.summary['steps'] == 300 and sim.exit_code() == 1   # tolerance 0: no stop
        # one clock tick per published step, the same time as the stamps (step * dt)
        assert ticks, 'no /clock message'
        stamps = [t.clock.sec * 10**9 + t.clock.nanosec for t in ticks]
        assert all(s % 10_000_000 == 0 for s in stamps) and max(stamps) <= 299 * 10_000_000
        assert max(stamps) >= 250 * 10_000_000          # best effort: a few may be lost
        for node in agents:
            assert node.get_parameter('use_sim_time').value is use_sim_time
            now = node.get_clock().now().nanoseconds
            if use_sim_time:          # the agents' clocks follow the simulated time
                assert now <= 299 * 10_000_000
            else:
                assert now > 10**18    # the system clock (2026)


@pytest.mark.realtime
@pytest.mark.parametrize('use_sim_time', [True, False])
def test_real_time_with_and_without_sim_time_converges(ros_context, use_sim_time):
    params = paper_params(use_sim_time=use_sim_time, lockstep=False, max_steps=3000)
    run = run_system(ros_context, params, timeout=60)
    assert run.summary['converged'], run.summary['note']
    assert run.summary['mode'] == 'realtime' and run.summary['rejected_messages'] == 0


@pytest.mark.realtime
@pytest.mark.slow
def test_script_honours_use_sim_time_from_the_yaml(tmp_path):
    cfg = write_config(tmp_path, use_sim_time=True)
    r = run_script(['./run_formation.sh', '--config', cfg, '--realtime', '--timeout', '60',
                    '--log-dir', str(tmp_path / 'logs')], timeout=150)
    assert r.returncode == 0, r.stderr[-2000:]
    assert 'CONVERGED' in r.stderr


# --- names -----------------------------------------------------------------------------------

SQUARE_D2 = [9.0, 18.0, 9.0, 9.0, 18.0, 9.0]


@pytest.mark.slow
def test_two_namespaced_formations_share_one_domain(tmp_path, domain_id):
    """Two shapes at once on the same --domain-id under /f1 and /f2: each its own result."""
    cfgs = {'f1': write_config(tmp_path, 'f1.yaml'),
            'f2': write_config(tmp_path, 'f2.yaml', desired_squared_distances=SQUARE_D2)}
    procs = {}
    for ns, cfg in cfgs.items():
        procs[ns] = subprocess.Popen(
            ['./run_formation.sh', '--config', cfg, '--namespace', ns, '--domain-id',
             str(domain_id), '--timeout', '90', '--summary', str(tmp_path / f'{ns}.json'),
             '--log-dir', str(tmp_path / ns)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    outs = {}
    for ns, p in procs.items():
        try:
            outs[ns] = p.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            for q in procs.values():
                q.kill()
            pytest.fail(f'{ns}: run_formation.sh did not finish')
    for ns in cfgs:
        assert procs[ns].returncode == 0, outs[ns][1][-2000:]
        assert f'namespace /{ns}' in outs[ns][1]
        s = json.loads((tmp_path / f'{ns}.json').read_text())
        assert s['converged'] and s['rejected_messages'] == 0
        params = paper_params() if ns == 'f1' else paper_params(
            desired_squared_distances=SQUARE_D2)
        ref = centralised(params)
        assert s['steps'] == ref.steps
        traj = np.loadtxt(tmp_path / f'{ns}_trajectory.csv', delimiter=',', skiprows=1)
        np.testing.assert_allclose(traj[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
    # the two formations reached two different shapes
    e1 = json.loads((tmp_path / 'f1.json').read_text())['positions']
    e2 = json.loads((tmp_path / 'f2.json').read_text())['positions']
    p2 = np.reshape(e2, (4, 2))
    assert np.linalg.norm(p2[0] - p2[2]) == pytest.approx(np.sqrt(18.0), abs=2e-3)
    assert not np.allclose(e1, e2, atol=0.1)


def test_agent_refuses_a_namespace_that_does_not_end_in_its_id(tmp_path):
    cfg = write_config(tmp_path)
    r = run_script([executable('k4_formation_agent', 'agent'), '--ros-args', '-r',
                    '__ns:=/f1/agent_2', '-p', 'agent_id:=1', '--params-file', cfg], timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'agent_1' in lines[0] and 'Traceback' not in r.stderr


# --- parameters ------------------------------------------------------------------------------

def test_descriptors_tell_the_truth(ros_context):
    from rcl_interfaces.msg import ParameterType
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient

    sim, agents = make_system(ros_context, paper_params())
    client_node = Node('k4_param_client', context=ros_context)
    with spinning(ros_context, [sim, *agents, client_node]) as executor:
        client = AsyncParameterClient(client_node, '/agent_1/agent')
        assert client.wait_for_services(timeout_sec=10.0)
        names = ['gain', 'alpha', 'agent_id', 'desired_squared_distances', 'agent_gains',
                 'control_law', 'lockstep', 'input_timeout', 'dt']
        got = {d.name: d for d in spin_future(executor, client.describe_parameters(names))
               .descriptors}
        assert got['gain'].type == ParameterType.PARAMETER_DOUBLE and not got['gain'].read_only
        assert got['gain'].floating_point_range[0].from_value == 0.0
        assert got['gain'].description
        assert got['alpha'].read_only and got['dt'].read_only and got['lockstep'].read_only
        assert got['control_law'].read_only and got['desired_squared_distances'].read_only
        assert got['agent_id'].type == ParameterType.PARAMETER_INTEGER
        assert got['agent_id'].read_only
        assert (got['agent_id'].integer_range[0].from_value,
                got['agent_id'].integer_range[0].to_value) == (1, 4)
        assert got['desired_squared_distances'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert not got['agent_gains'].read_only and not got['input_timeout'].read_only
        # the paper's integers were accepted and are stored as doubles
        values = spin_future(executor, client.get_parameters(
            ['desired_squared_distances', 'alpha'])).values
        assert values[0].type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert list(values[0].double_array_value) == [16.0, 25.0, 10.0, 17.0, 18.0, 5.0]
        assert values[1].type == ParameterType.PARAMETER_DOUBLE and values[1].double_value == 1.0
        sim_client = AsyncParameterClient(client_node, '/simulator')
        assert sim_client.wait_for_services(timeout_sec=10.0)
        d = spin_future(executor, sim_client.describe_parameters(
            ['command_timeout', 'initial_positions', 'gain'])).descriptors
        assert not d[0].read_only and d[1].read_only and d[2].read_only


class CommandProbe:
    """Plays the simulator for one agent: sends measurements, collects its commands."""

    def __init__(self, context, agent_id=1):
        from geometry_msgs.msg import PoseArray, TwistStamped
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        from rclpy.node import Node

        self.conv = conv
        self.agent_id = agent_id
        self.node = Node('k4_probe', context=context)
        self.pub = self.node.create_publisher(PoseArray, topics.measurements_topic(agent_id),
                                              qos.control_qos())
        self.commands = []
        self.node.create_subscription(
            TwistStamped, topics.cmd_vel_topic(agent_id),
            lambda m: self.commands.append(conv.command_from_msg(m, agent_id)),
            qos.control_qos())

    def command_for(self, executor, rel, step, timeout=10.0):
        self.pub.publish(self.conv.measurements_to_msg(self.agent_id, rel, step * 10_000_000))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for stamp, v in self.commands:
                if stamp == step * 10_000_000:
                    return v
            executor.spin_once(timeout_sec=0.02)
        raise AssertionError(f'no command for step {step}')


def test_live_gain_applies_from_the_next_command_and_bad_sets_change_nothing(ros_context):
    from k4_formation_agent.agent_node import AgentNode
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    # dt small enough that gain 2 and 3 stay inside the explicit-Euler bound (checked)
    params = {k: v for k, v in paper_params(control_law='gradient', dt=0.001).items()
              if k in ('desired_squared_distances', 'control_law', 'dt')}
    agent = AgentNode(context=ros_context, namespace='/agent_1', parameter_overrides=[
        Parameter(k, value=v) for k, v in {**params, 'agent_id': 1}.items()])
    probe = CommandProbe(ros_context)
    with spinning(ros_context, [agent, probe.node]) as executor:
        client = AsyncParameterClient(probe.node, '/agent_1/agent')
        assert client.wait_for_services(timeout_sec=10.0)
        deadline = time.monotonic() + 10
        while probe.pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rel = np.array([[4.2, 0.3], [2.5, 4.4], [0.8, 3.1]])
        u1 = probe.command_for(executor, rel, 0)
        expected, _ = agent_control(0, rel, None, np.array(params['desired_squared_distances'],
                                                            dtype=float), None)
        np.testing.assert_allclose(u1, expected, rtol=1e-12)

        def set_(name, value):
            res = spin_future(executor, client.set_parameters([Parameter(name, value=value)]))
            return res.results[0]

        assert set_('gain', 2.0).successful
        np.testing.assert_allclose(probe.command_for(executor, rel, 1), 2.0 * u1, rtol=1e-12)
        # refused, with a reason, and nothing changes
        for name, value, why in (('gain', -5.0, ''), ('gain', 'banana', 'type'),
                                 ('gain', 0.0, '> 0'), ('gain', 20.0, 'Euler'),
                                 ('agent_id', 3, 'read-only'), ('alpha', 2.0, 'read-only'),
                                 ('agent_gains', [1.0, -1.0, 1.0, 1.0], '> 0')):
            r = set_(name, value)
            assert not r.successful and r.reason and why in r.reason, (name, value, r.reason)
        assert agent.get_parameter('gain').value == 2.0
        np.testing.assert_allclose(probe.command_for(executor, rel, 2), 2.0 * u1, rtol=1e-12)
        # an integer is accepted for a double, and this agent's entry of agent_gains applies
        assert set_('gain', 3).successful
        assert agent.get_parameter('gain').value == 3.0
        assert set_('agent_gains', [0.5, 1.0, 1.0, 1.0]).successful
        np.testing.assert_allclose(probe.command_for(executor, rel, 3), 1.5 * u1, rtol=1e-12)
        # parameters set together are checked together: each alone is inside the Euler bound
        # (gain 10 with these agent_gains, or agent_gains 1.5 with gain 3), both are not
        together = [Parameter('gain', value=10.0), Parameter('agent_gains', value=[1.5] * 4)]
        r = spin_future(executor, client.set_parameters_atomically(together)).result
        assert not r.successful and 'Euler' in r.reason, r.reason
        assert agent.get_parameter('gain').value == 3.0
        np.testing.assert_allclose(probe.command_for(executor, rel, 4), 1.5 * u1, rtol=1e-12)


@pytest.mark.parametrize('exe', [('k4_formation_agent', 'agent'),
                                 ('k4_formation_sim', 'simulator')])
def test_unknown_keys_are_refused_by_every_node(tmp_path, exe):
    cfg = write_config(tmp_path, alfa=2.0)
    args = [executable(*exe), '--ros-args', '--params-file', cfg]
    if exe[1] == 'agent':
        args += ['-r', '__ns:=/agent_1', '-p', 'agent_id:=1']
    r = run_script(args, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'alfa: unknown key' in lines[0], r.stderr
    assert 'Traceback' not in r.stderr


def test_a_wrong_type_in_the_params_file_is_one_line(tmp_path):
    cfg = write_config(tmp_path, gain='fast')
    r = run_script([executable('k4_formation_agent', 'agent'), '--ros-args', '-r',
                    '__ns:=/agent_1', '-p', 'agent_id:=1', '--params-file', cfg], timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "gain: expected a number, got 'fast'" in lines[0], r.stderr


def test_nodes_with_different_scenarios_stop_with_status_2(tmp_path):
    sim_cfg = write_config(tmp_path, 'sim.yaml', dt=0.005)
    agent_cfg = write_config(tmp_path, 'agents.yaml', dt=0.01)
    procs = Processes(tmp_path)
    try:
        for i in range(1, 5):
            procs.agent(i, agent_cfg)
        t0 = time.monotonic()
        sim = procs.simulator(sim_cfg, str(tmp_path / 's.json'))
        rc = sim.wait(timeout=60)
        elapsed = time.monotonic() - t0
        log = procs.log('simulator')
        assert rc == 2, log
        assert 'scenario mismatch' in log and 'dt = 0.01' in log and 'dt = 0.005' in log, log
        assert elapsed < 30, elapsed         # discovery + at most a few seconds, no stall
        s = json.loads((tmp_path / 's.json').read_text())
        assert not s['converged'] and s['steps'] == 0 and 'scenario mismatch' in s['note']
    finally:
        procs.stop_all()


def test_a_pose_bridge_with_another_hand_offset_stops_the_run_with_status_2(tmp_path):
    sim_cfg = write_config(tmp_path, 'sim.yaml', kinematics='unicycle', publish_poses=True)
    bridge_cfg = write_config(tmp_path, 'bridge.yaml', kinematics='unicycle', hand_offset=0.2)
    procs = Processes(tmp_path)
    try:
        procs.start('bridge', [executable('k4_formation_agent', 'pose_bridge'), '--ros-args',
                               '--params-file', bridge_cfg])
        sim = procs.simulator(sim_cfg, str(tmp_path / 's.json'))
        rc = sim.wait(timeout=60)
        log = procs.log('simulator')
        assert rc == 2, log
        errors = [ln for ln in log.splitlines() if '[ERROR]' in ln]
        assert len(errors) == 1 and ('the pose bridge runs hand_offset = 0.2, the simulator '
                                     'hand_offset = 0.1') in errors[0], log
        s = json.loads((tmp_path / 's.json').read_text())
        assert s['steps'] == 0 and 'pose bridge' in s['note']
    finally:
        procs.stop_all()


# --- packaging -------------------------------------------------------------------------------

def test_configs_and_rviz_are_installed_into_share(tmp_path):
    from ament_index_python.packages import get_package_share_directory

    share = get_package_share_directory('k4_formation_sim')
    names = [os.path.relpath(os.path.join(d, f), os.path.join(ROOT, 'config'))
             for d, _, files in os.walk(os.path.join(ROOT, 'config')) for f in files]
    assert 'paper_example.yaml' in names and 'sweeps/safety.yaml' in names
    for name in names:
        with open(os.path.join(ROOT, 'config', name)) as a, \
                open(os.path.join(share, 'config', name)) as b:
            assert a.read() == b.read(), name
    installed = os.path.join(share, 'config', 'paper_example.yaml')
    r = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', installed],
                   timeout=60)
    assert r.returncode == 0 and 'valid' in r.stdout, r.stderr
    r = run_script(['./run_formation.sh', '--config', installed, '--timeout', '60',
                    '--log-dir', str(tmp_path / 'logs')], timeout=150)
    assert r.returncode == 0 and 'CONVERGED' in r.stderr, r.stderr[-2000:]


def test_control_topics_take_qos_overrides_by_parameter(ros_context):
    from rclpy.qos import ReliabilityPolicy

    pre = 'qos_overrides./agent_1/measurements.subscription.'
    sim, agents = make_system(ros_context, paper_params(), agent_extra={
        pre + 'reliability': 'best_effort', pre + 'depth': 1})
    with spinning(ros_context, [sim, *agents]) as executor:
        deadline = time.monotonic() + 10
        while sim.missing_agents() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        # (an earlier test's SIGKILLed nodes on this domain stay listed until their lease
        # ends: the live ones are what the override set)
        infos = [i for i in sim.get_subscriptions_info_by_topic('/agent_1/measurements')
                 if pid16_alive(int.from_bytes(bytes(i.endpoint_gid)[4:6], 'little'))]
        assert len(infos) == 1
        assert infos[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        # (depth is not on the graph: DDS does not announce history) the agent's own endpoint
        sub = [s for s in agents[0].subscriptions if s.topic_name == '/agent_1/measurements']
        assert sub[0].qos_profile.depth == 1
        other = sim.get_subscriptions_info_by_topic('/agent_2/measurements')
        assert other[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert agents[0].describe_parameter(pre + 'depth').read_only


@pytest.mark.slow
def test_colcon_test_runs_the_lint_tests(tmp_path):
    r = run_script(['colcon', 'test', '--base-paths', 'src', '--packages-select',
                    'k4_formation_msgs_py', '--test-result-base', str(tmp_path / 'results'),
                    '--event-handlers', 'console_direct+'], timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    assert '2 passed' in r.stdout, r.stdout[-3000:]
    assert 'Starting >>> k4_formation_agent' not in r.stdout      # that one package only


def test_params_yaml_sections_are_valid_for_rcl(tmp_path):
    """Every shipped config loads in every node's section order (no typo, no mixed list)."""
    from k4_formation_agent.core.rosyaml import load_yaml
    for name in os.listdir(os.path.join(ROOT, 'config')):
        if name.endswith('.yaml'):
            path = os.path.join(ROOT, 'config', name)
            assert parse(load_yaml(path))
            with open(path) as fh:
                assert '/**' in yaml.safe_load(fh)
