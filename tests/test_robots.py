"""Robots: speed limits, unicycles through hand points, zero on stop."""

from __future__ import annotations

from dataclasses import replace
import math
import os
import time

from k4_testing import paper_params, PAPER_D2, ROOT, run_system
import numpy as np
import pytest

from k4_formation_agent.core.analysis import time_lower_bound, time_lower_bound_opt
from k4_formation_agent.core.checks import load, parse
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.kinematics import (hand_points, limit_speed, speed_factor,
                                                unicycle_command, unicycle_euler)
from k4_formation_agent.core.laws import centralized_velocity, ControlLaw, potential
from k4_formation_agent.core.linearization import linearize, target_state
from k4_formation_agent.core.model import euler_step, simulate
from k4_formation_agent.core.world import rotation

UNICYCLE_YAML = os.path.join(ROOT, 'config', 'paper_example_unicycle.yaml')


def spec_of(**overrides):
    return parse(paper_params(**overrides)).spec


def test_limit_speed_keeps_direction_and_caps_the_norm():
    rng = np.random.default_rng(1)
    u = rng.normal(scale=3.0, size=(100, 4, 2))
    lim = limit_speed(u, 1.5)
    n, m = np.linalg.norm(u, axis=-1), np.linalg.norm(lim, axis=-1)
    assert np.all(m <= 1.5 * (1 + 1e-12))
    np.testing.assert_allclose(m, np.minimum(n, 1.5))
    # one positive factor per agent: the same direction
    np.testing.assert_allclose(lim, u * (m / n)[..., None])
    assert np.all(speed_factor(u, 1.5) > 0)
    assert limit_speed(u, 0.0) is not None and np.array_equal(limit_speed(u, 0.0), u)


def test_unicycle_command_scales_v_and_omega_by_one_factor():
    u = np.array([[2.0, 0.3], [0.1, 0.0], [-0.4, -0.5], [0.0, 0.0]])
    cmd = unicycle_command(u, 0.1, max_speed=0.5, max_turn_rate=2.0)
    raw = np.stack([u[:, 0], u[:, 1] / 0.1], axis=-1)
    s = np.array([min(1, 0.5 / 2.0, 2.0 / 3.0), 1.0, min(1, 2.0 / 5.0), 1.0])
    np.testing.assert_allclose(cmd, raw * s[:, None])
    assert np.all(np.abs(cmd[:, 0]) <= 0.5 + 1e-12) and np.all(np.abs(cmd[:, 1]) <= 2 + 1e-12)


def test_hand_point_is_a_single_integrator_in_continuous_time():
    rng = np.random.default_rng(2)
    p, theta = rng.normal(size=(4, 2)), rng.uniform(-np.pi, np.pi, 4)
    u_body = rng.normal(size=(4, 2))
    cmd = unicycle_command(u_body, 0.2)
    h0 = hand_points(p, theta, 0.2)
    for dt in (1e-4, 1e-5):
        p1, t1 = unicycle_euler(p, theta, cmd, dt)
        rate = (hand_points(p1, t1, 0.2) - h0) / dt
        world = np.einsum('iab,ib->ia', rotation(theta), u_body)
        np.testing.assert_allclose(rate, world, atol=20 * dt * np.max(np.abs(cmd)) ** 2)


def test_speed_limit_keeps_every_equilibrium_and_the_descent():
    spec, limited = spec_of(), spec_of(max_speed=0.3)
    rng = np.random.default_rng(3)
    p = rng.normal(scale=3.0, size=(200, 4, 2))
    z = rng.normal(size=200)
    # a positive factor per agent: limited motion is zero exactly where unlimited motion is
    u, _ = centralized_velocity(p, z, spec.target_d2, spec.virtual_index)
    step_u, _ = euler_step(spec, p, z, 0.01)
    step_l, _ = euler_step(limited, p, z, 0.01)
    move_u, move_l = step_u - p, step_l - p
    ratio = np.linalg.norm(move_l, axis=-1) / np.linalg.norm(move_u, axis=-1)
    assert np.all(ratio > 0) and np.all(ratio <= 1 + 1e-12)
    cos = np.sum(move_l * move_u, -1) / (np.linalg.norm(move_l, axis=-1)
                                         * np.linalg.norm(move_u, axis=-1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    assert np.all(np.linalg.norm(move_l, axis=-1) <= 0.01 * 0.3 * (1 + 1e-12))
    # at the target both stand still; near it the limit is inactive: the same map
    p_star, z_star = target_state(limited)
    for s in (spec, limited):
        p1, z1 = euler_step(s, p_star, z_star, 0.01)
        np.testing.assert_allclose(p1, p_star, atol=1e-12)
    near = p_star + 1e-4 * rng.normal(size=(4, 2))
    np.testing.assert_array_equal(euler_step(spec, near, z_star, 0.01)[0],
                                  euler_step(limited, near, z_star, 0.01)[0])
    # the potential never rises along a limited run (small dt)
    cfg = parse(paper_params(max_speed=0.3))
    res = simulate(limited, cfg.sim.initial_positions, 1.0, 0.002, 40000, 1e-3, record=True)
    assert res.converged
    traj = res.trajectory
    v = potential(traj[:, :8].reshape(-1, 4, 2), traj[:, 8], limited.target_d2, 3)
    assert np.all(np.diff(v) <= 1e-12 * v[0])


@pytest.mark.parametrize('extra', [
    {'max_speed': 0.5},
    {'kinematics': 'unicycle', 'hand_offset': 0.1, 'max_speed': 0.5, 'max_turn_rate': 2.0}])
def test_speed_limit_basin_study_still_converges_everywhere(extra):
    from k4_formation_agent.core.basin import classify, CONVERGED
    free, limited = spec_of(), spec_of(**extra)
    rng = np.random.default_rng(4)
    n = 300
    p0 = rng.uniform(-5.8, 5.8, size=(n, 4, 2))
    theta0 = rng.uniform(-np.pi, np.pi, size=(n, 4))
    res = classify(limited, p0, np.ones(n), 1e-3, theta0=theta0)
    assert res.fraction(CONVERGED) == 1.0
    # the limit is applied: no sample settles before the physical bound, most settle later
    ref = classify(free, p0, np.ones(n), 1e-3)
    assert np.median(res.settling_time) > 2 * np.median(ref.settling_time)
    d0 = np.linalg.norm(p0[:, [0, 0, 0, 1, 1, 2]] - p0[:, [1, 2, 3, 2, 3, 3]], axis=-1)
    t_lb = np.max(np.abs(d0 - np.sqrt(PAPER_D2)), axis=-1) / (2 * 0.5)
    assert np.all(res.settling_time >= t_lb - 0.5)   # resolved to a 50-step chunk


def test_unicycle_example_converges_in_the_model_with_its_limits():
    cfg = load(UNICYCLE_YAML)
    spec = cfg.spec
    assert spec.unicycle and spec.max_speed == 0.5 and spec.max_turn_rate == 2.0
    res = simulate(spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z, cfg.sim.dt,
                   cfg.sim.max_steps, cfg.sim.convergence_tolerance, record=True,
                   headings=cfg.sim.headings)
    assert res.converged and res.max_abs_distance_error <= 1e-3
    # the formation is that of the hand points, 0.1 m ahead of the robots
    np.testing.assert_allclose(res.positions, hand_points(res.robot_positions, res.headings,
                                                          0.1), atol=1e-12)
    # the robots turned (they start at the configured headings)
    np.testing.assert_allclose(res.trajectory[0, 9:13], cfg.sim.headings)
    assert not np.allclose(res.headings, cfg.sim.headings)
    # every command respected the limits: |dp| <= dt v_max, |dtheta| <= dt w_max
    centres = res.trajectory[:, :8].reshape(-1, 4, 2) - 0.1 * np.stack(
        [np.cos(res.trajectory[:, 9:13]), np.sin(res.trajectory[:, 9:13])], -1)
    assert np.max(np.linalg.norm(np.diff(centres, axis=0), axis=-1)) <= 0.01 * 0.5 + 1e-12
    assert np.max(np.abs(np.diff(res.trajectory[:, 9:13], axis=0))) <= 0.01 * 2.0 + 1e-12


@pytest.mark.parametrize('key,value,needle', [
    ('kinematics', 'tank', "kinematics: expected 'single_integrator' or 'unicycle'"),
    ('max_speed', -1.0, 'max_speed: must be >= 0'),
    ('hand_offset', 0.0, 'hand_offset: must be > 0'),
    ('max_turn_rate', 1.0, 'max_turn_rate: 1.0 applies to kinematics: unicycle only'),
])
def test_robot_keys_are_validated(key, value, needle):
    with pytest.raises(ConfigError, match=needle.replace('(', r'\(')):
        parse(paper_params(**{key: value}))


def _centralised(params, **kw):
    cfg = parse(params)
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance,
                    record=True, headings=cfg.sim.headings)


def test_lockstep_with_a_speed_limit_equals_the_centralised_model(ros_context):
    params = paper_params(max_speed=0.8)
    ref = _centralised(params)
    run = run_system(ros_context, params, timeout=120)
    assert run.summary['converged'] and run.summary['steps'] == ref.steps
    np.testing.assert_allclose(run.trajectory[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
    speeds = np.linalg.norm(np.diff(run.trajectory[:, 2:10].reshape(-1, 4, 2), axis=0), axis=-1)
    assert speeds.max() <= 0.01 * 0.8 * (1 + 1e-9)
    assert run.summary['max_speed'] == 0.8


@pytest.mark.parametrize('law', ['virtual', 'gradient'])
def test_unicycle_lockstep_equals_the_centralised_model(ros_context, law):
    rng = np.random.default_rng(5 if law == 'virtual' else 6)
    from k4_formation_agent.core.rosyaml import load_yaml
    params = {**load_yaml(UNICYCLE_YAML), 'control_law': law,
              'headings': [float(x) for x in rng.uniform(-np.pi, np.pi, 4)]}
    ref = _centralised(params)
    run = run_system(ros_context, params, timeout=120)
    s = run.summary
    assert s['converged'] and s['steps'] == ref.steps and ref.converged
    np.testing.assert_allclose(run.trajectory[:, 2:10], ref.trajectory[:, :8], atol=1e-6)
    if law == 'virtual':
        np.testing.assert_allclose(run.trajectory[:, 10], ref.trajectory[:, 8], atol=1e-6)
    np.testing.assert_allclose(run.trajectory[:, 17:21], ref.trajectory[:, 9:13], atol=1e-6)
    np.testing.assert_allclose(s['headings'], ref.headings, atol=1e-6)
    np.testing.assert_allclose(s['robot_positions'], ref.robot_positions.ravel(), atol=1e-6)
    np.testing.assert_allclose(s['positions'], ref.positions.ravel(), atol=1e-6)
    assert s['kinematics'] == 'unicycle' and s['hand_offset'] == 0.1
    assert len(s['headings']) == 4 and len(s['robot_positions']) == 8


# --- zero on stop, measurement watchdog ----------------------------------------------------

class _Probe:
    """Test node: publishes agent 1's measurements, records its commands (stamp, (2,))."""

    def __init__(self, context, unicycle: bool = False) -> None:
        from geometry_msgs.msg import PoseArray, TwistStamped
        from k4_formation_agent.runtime import make_executor
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        from rclpy.node import Node

        self.conv = conv
        self.node = Node('k4_test_probe', context=context)
        self.commands: list[tuple[float, int, np.ndarray]] = []
        # depth 1000 both ways: a burst of measurements and its answers all get through
        self.pub = self.node.create_publisher(PoseArray, topics.measurements_topic(1),
                                              qos.reader(qos.control_qos()))
        self.sub = self.node.create_subscription(
            TwistStamped, topics.cmd_vel_topic(1),
            lambda m: self.commands.append((time.monotonic(),
                                            *conv.command_from_msg(m, 1, unicycle))),
            qos.reader(qos.control_qos()))
        self.executor = make_executor(context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float) -> bool:
        from k4_testing import Monitor
        return Monitor.spin_until(self, predicate, timeout)    # the same bounded loop

    def measure(self, stamp_ns: int) -> None:
        rel = np.array([[2.0, 0.5], [1.0, 3.0], [-1.5, 2.0]])   # far from the target
        self.pub.publish(self.conv.measurements_to_msg(1, rel, stamp_ns))

    def first_command(self, timeout: float = 20.0) -> np.ndarray:
        """Publish measurements until the agent answers (discovery); return its command."""
        deadline = time.monotonic() + timeout
        k = 0
        while time.monotonic() < deadline and not self.commands:
            if self.pub.get_subscription_count() > 0:
                self.measure(k * 10_000_000)
                k += 1
            self.spin_until(lambda: bool(self.commands), 0.2)
        assert self.commands, 'the agent never answered'
        return self.commands[-1][2]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _agent_1(context, params):
    """Agent 1 with ``params`` (overrides) in ``context`` and its own EventsExecutor."""
    from k4_formation_agent.agent_node import AgentNode
    from k4_formation_agent.runtime import make_executor
    from rclpy.parameter import Parameter
    agent = AgentNode(context=context, namespace='/agent_1',
                      parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    ex = make_executor(context)
    ex.add_node(agent)
    return agent, ex


@pytest.mark.parametrize('signame', ['SIGINT', 'SIGTERM'])
def test_agent_publishes_one_zero_command_when_signalled(ros_context, tmp_path, signame):
    import signal
    from k4_testing import Processes, write_config
    cfg = write_config(tmp_path, control_law='gradient', max_speed=0.7, lockstep=False)
    procs = Processes(tmp_path)
    probe = _Probe(ros_context)
    try:
        agent = procs.agent(1, cfg)
        u = probe.first_command()
        assert np.linalg.norm(u) == pytest.approx(0.7)        # limited, nonzero
        n = len(probe.commands)
        agent.send_signal(getattr(signal, signame))
        assert probe.spin_until(lambda: any(np.all(c[2] == 0) for c in probe.commands[n:]),
                                10.0), procs.log('agent_1')
        assert agent.wait(timeout=10) == 0
        zeros = [c for c in probe.commands[n:] if np.all(c[2] == 0)]
        assert len(zeros) == 1
    finally:
        probe.close()
        procs.stop_all()


def test_agent_publishes_zero_when_its_node_is_destroyed(ros_context):
    params = {**paper_params(control_law='gradient', kinematics='unicycle', lockstep=False),
              'agent_id': 1}
    probe = _Probe(ros_context, unicycle=True)
    agent, ex = _agent_1(ros_context, params)
    try:
        deadline = time.monotonic() + 20
        k = 0
        while not probe.commands and time.monotonic() < deadline:
            if probe.pub.get_subscription_count() > 0:
                probe.measure(k)
                k += 1
            for _ in range(5):
                ex.spin_once(timeout_sec=0.01)
                probe.executor.spin_once(timeout_sec=0.01)
        assert probe.commands and np.any(probe.commands[-1][2] != 0)
        n = len(probe.commands)
        ex.shutdown()
        agent.destroy_node()
        assert probe.spin_until(lambda: len(probe.commands) > n, 10.0)
        assert np.all(probe.commands[n][2] == 0)
    finally:
        probe.close()


@pytest.mark.realtime
def test_real_time_agent_holds_still_when_measurements_stop(ros_context):
    """input_timeout guards the measurements too: one zero command, then silence."""
    params = {**paper_params(control_law='gradient', lockstep=False, input_timeout=0.3),
              'agent_id': 1}
    probe = _Probe(ros_context)
    agent, ex = _agent_1(ros_context, params)
    ex.add_node(probe.node)
    try:
        # measurements until the first answer; under load an answer can come after the
        # watchdog's zero (0.3 s after a measurement), so answers and the zero are told apart
        # by their value, not by their count (counting raced the watchdog)
        sent, t_sent = 0, 0.0
        deadline = time.monotonic() + 20
        while not probe.commands and time.monotonic() < deadline:
            if probe.pub.get_subscription_count() > 0 and probe.sub.get_publisher_count() > 0:
                probe.measure(sent)
                sent, t_sent = sent + 1, time.monotonic()
            end = time.monotonic() + 0.5
            while time.monotonic() < end and not probe.commands:
                ex.spin_once(timeout_sec=0.02)
        assert probe.commands and np.any(probe.commands[0][2] != 0)

        def zero(c) -> bool:
            return bool(np.all(c[2] == 0))
        # the measurements have stopped: wait for a zero and then 0.5 s of silence
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
            if (probe.commands and zero(probe.commands[-1])
                    and time.monotonic() - probe.commands[-1][0] > 0.5):
                break
        cmds = probe.commands
        assert cmds and zero(cmds[-1]), 'no zero command after the timeout'
        assert cmds[-1][0] - t_sent >= 0.3 - 0.05   # not before input_timeout after the last
        # once, not a stream: never two zeros in a row, and nothing after the last
        assert not any(zero(a) and zero(b) for a, b in zip(cmds, cmds[1:]))
        n = len(cmds) - 1
        # fresh measurements again: it commands again
        probe.measure(10**9)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(probe.commands) == n + 1:
            ex.spin_once(timeout_sec=0.02)
        assert np.any(probe.commands[-1][2] != 0)
    finally:
        ex.shutdown()
        agent.destroy_node()
        probe.node.destroy_node()


@pytest.mark.parametrize('lockstep', [False, True])
def test_an_agent_that_fell_behind_answers_only_the_newest_measurement(ros_context, lockstep):
    """Real time: 30 measurements queued while the agent did not run: one answer, the newest
    (a junk message behind it is still rejected); lockstep answers every one."""
    # input_timeout far beyond the test's window: the watchdog's zero command (stamped like
    # the last answer) must not count as a second answer (it did once in two suite runs)
    params = {**paper_params(control_law='gradient', lockstep=lockstep, input_timeout=60.0),
              'agent_id': 1}
    probe = _Probe(ros_context)
    agent, ex = _agent_1(ros_context, params)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (probe.pub.get_subscription_count() > 0
                                                   and probe.sub.get_publisher_count() > 0):
            probe.executor.spin_once(timeout_sec=0.02)
        for k in range(30):                     # the agent's executor does not run meanwhile
            probe.measure(k * 10_000_000)
        rel = np.array([[2.0, 0.5], [1.0, 3.0], [-1.5, 2.0]])
        probe.pub.publish(probe.conv.measurements_to_msg(2, rel, 31 * 10_000_000))  # junk
        time.sleep(0.5)
        want = 30 if lockstep else 1
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(probe.commands) < want:
            ex.spin_once(timeout_sec=0.01)
            probe.executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5            # and nothing more comes
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
            probe.executor.spin_once(timeout_sec=0.01)
        stamps = [c[1] for c in probe.commands]
        assert stamps == ([k * 10_000_000 for k in range(30)] if lockstep else [290_000_000])
        assert agent.rejected == 1
    finally:
        ex.shutdown()
        agent.destroy_node()
        probe.close()


# --- pose bridge ---------------------------------------------------------------------------

def _bridge(context, params, namespace='/'):
    from k4_formation_agent.pose_bridge import BRIDGE_KEYS, PoseBridgeNode
    from rclpy.parameter import Parameter
    keys = {k: v for k, v in params.items() if k in BRIDGE_KEYS or k == 'use_sim_time'}
    return PoseBridgeNode(context=context, namespace=namespace,
                          parameter_overrides=[Parameter(k, value=v) for k, v in keys.items()])


@pytest.mark.parametrize('kinematics', ['single_integrator', 'unicycle'])
def test_lockstep_through_the_pose_bridge_equals_the_centralised_model(ros_context, kinematics):
    """simulator -> poses -> pose_bridge -> agents -> simulator, exactly the model's run."""
    from k4_testing import make_system, spinning
    from k4_formation_agent.core.rosyaml import load_yaml
    from k4_formation_agent.runtime import spin_until
    rng = np.random.default_rng(7)
    base = load_yaml(UNICYCLE_YAML) if kinematics == 'unicycle' else paper_params()
    params = {**base, 'headings': [float(x) for x in rng.uniform(-np.pi, np.pi, 4)]}
    ref = _centralised(params)
    sim, agents = make_system(ros_context, params, {'publish_poses': True})
    bridge = _bridge(ros_context, params)
    with spinning(ros_context, [sim, bridge, *agents]) as ex:
        assert spin_until(ex, sim.finished, 120), f'stalled at step {sim.step}'
        traj = sim.trajectory.array()
        assert sim.summary['converged'] and sim.summary['steps'] == ref.steps
        np.testing.assert_allclose(traj[:, 2:11], ref.trajectory[:, :9], atol=1e-6)
        np.testing.assert_allclose(traj[:, 17:21], ref.trajectory[:, 9:13], atol=1e-6)
        assert bridge.rounds >= ref.steps and bridge.rejected == 0


@pytest.mark.realtime
@pytest.mark.parametrize('poses', [False, True])
def test_no_world_reports_the_loop_behind_a_pose_bridge(ros_context, poses):
    """Behind a pose bridge (the path of real robots) the agents hear no loop report and
    take the configured loop_delay; with the simulator's own measurements they hear it."""
    from k4_testing import make_system, spinning
    from k4_formation_agent.runtime import spin_until
    params = paper_params(lockstep=False, rate_hz=100.0, loop_delay=0.02)
    sim, agents = make_system(ros_context, params, {'publish_poses': poses})
    nodes = [sim, *agents] + ([_bridge(ros_context, params)] if poses else [])
    with spinning(ros_context, nodes) as ex:
        assert spin_until(ex, lambda: sim.finished() or sim.step >= 60, 60), \
            f'stalled at step {sim.step}'
        heard = [a.own.reported for a in agents]
        if poses:
            assert heard == [0, 0, 0, 0]
            assert {a.own.delay_ns(sim.step * 10**7) for a in agents} == {2 * 10**7}
        else:
            assert all(n > 0 for n in heard), heard


def test_pose_bridge_measurements_follow_the_simulator_contract(ros_context):
    """Same frames, neighbour order and stamps as the simulator's own measurements."""
    from geometry_msgs.msg import PoseArray, PoseStamped
    from k4_formation_agent.core.world import World
    from k4_formation_agent.runtime import make_executor
    from k4_formation_msgs_py import conversions as conv
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node
    params = paper_params(kinematics='unicycle', hand_offset=0.25,
                          pose_topics=[f'/mocap/body{i}/pose' for i in (1, 2, 3, 4)])
    bridge = _bridge(ros_context, params, '/lab')
    probe = Node('k4_test_mocap', context=ros_context)
    got: dict[int, PoseArray] = {}
    pubs = [probe.create_publisher(PoseStamped, f'/mocap/body{i}/pose', qos.control_qos())
            for i in (1, 2, 3, 4)]
    for i in (1, 2, 3, 4):
        probe.create_subscription(PoseArray, topics.measurements_topic(i, '/lab'),
                                  lambda m, i=i: got.__setitem__(i, m), qos.control_qos())
    ex = make_executor(ros_context)
    ex.add_node(bridge)
    ex.add_node(probe)
    rng = np.random.default_rng(8)
    robots, yaws = rng.normal(scale=2.0, size=(4, 2)), rng.uniform(-np.pi, np.pi, 4)
    world = World(robots, yaws, PAPER_D2, 'unicycle', 0.25)
    try:
        deadline = time.monotonic() + 20
        while len(got) < 4 and time.monotonic() < deadline:
            if all(p.get_subscription_count() for p in pubs):
                for i, p in enumerate(pubs):   # stamps differ: the round takes the newest
                    p.publish(_pose_msg(robots[i], yaws[i], 10**9 + 1000 * i))
            end = time.monotonic() + 0.3
            while time.monotonic() < end and len(got) < 4:
                ex.spin_once(timeout_sec=0.02)
        assert len(got) == 4
        expected = world.all_measurements()
        for i in (1, 2, 3, 4):
            stamp, rel = conv.measurements_from_msg(got[i], i)
            assert got[i].header.frame_id == topics.body_frame(i)
            assert stamp == 10**9 + 3000
            np.testing.assert_allclose(rel, expected[i - 1], atol=1e-12)
        # a pose in another frame is refused, not used
        bad = _pose_msg(robots[0] + 5.0, yaws[0], 2 * 10**9, frame='odom')
        pubs[0].publish(bad)
        end = time.monotonic() + 2
        while time.monotonic() < end and bridge.rejected == 0:
            ex.spin_once(timeout_sec=0.02)
        assert bridge.rejected == 1
    finally:
        ex.shutdown()
        bridge.destroy_node()
        probe.destroy_node()


def _pose_msg(xy, yaw, stamp_ns, frame='world'):
    from geometry_msgs.msg import PoseStamped
    from k4_formation_msgs_py import conversions as conv
    m = PoseStamped()
    m.header.frame_id = frame
    conv.set_time(m.header.stamp, stamp_ns)
    m.pose.position.x, m.pose.position.y = float(xy[0]), float(xy[1])
    m.pose.position.z = 0.3                        # a mocap marker height: ignored
    (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
     m.pose.orientation.w) = conv.yaw_to_quaternion(float(yaw))
    return m


def test_a_stale_pose_holds_the_agents_still(ros_context):
    """One robot's pose stops: no more measurements, every agent commands zero once."""
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from k4_formation_agent.agent_node import AGENT_KEYS, AgentNode
    from k4_formation_agent.runtime import make_executor
    from k4_formation_msgs_py import conversions as conv
    from k4_formation_msgs_py import qos, topics
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    params = paper_params(control_law='gradient', lockstep=False, input_timeout=0.3)
    bridge = _bridge(ros_context, params)
    agents = [AgentNode(context=ros_context, namespace=topics.agent_namespace(i),
                        parameter_overrides=[Parameter(k, value=v) for k, v in
                                             {**{k: v for k, v in params.items()
                                                 if k in AGENT_KEYS}, 'agent_id': i}.items()])
              for i in (1, 2, 3, 4)]
    mocap = Node('k4_test_mocap', context=ros_context)
    pubs = [mocap.create_publisher(PoseStamped, topics.pose_topic(i), qos.control_qos())
            for i in (1, 2, 3, 4)]
    cmds: dict[int, list[np.ndarray]] = {i: [] for i in (1, 2, 3, 4)}
    for i in (1, 2, 3, 4):
        mocap.create_subscription(TwistStamped, topics.cmd_vel_topic(i),
                                  lambda m, i=i: cmds[i].append(conv.command_from_msg(m, i)[1]),
                                  qos.control_qos())
    ex = make_executor(ros_context)
    for n in (bridge, mocap, *agents):
        ex.add_node(n)
    cfg = parse(params)
    robots = cfg.sim.initial_positions

    def spin(seconds, publish=(0, 1, 2, 3)):
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            for i in publish:
                pubs[i].publish(_pose_msg(robots[i], 0.0, k * 10_000_000))
            k += 1
            t = time.monotonic() + 0.02
            while time.monotonic() < t:
                ex.spin_once(timeout_sec=0.005)

    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not all(cmds.values()):
            spin(0.2)
        assert all(cmds.values()) and all(np.any(c[-1] != 0) for c in cmds.values())
        rounds = bridge.rounds
        spin(1.0, publish=(0, 1, 3))           # robot 3's pose stops
        assert bridge.rounds <= rounds + 1     # at most the round already under way
        for i in (1, 2, 3, 4):
            assert np.all(cmds[i][-1] == 0), f'agent {i} still commands {cmds[i][-1]}'
        spin(0.5)                              # the pose returns: so do the commands
        assert all(np.any(c[-1] != 0) for c in cmds.values())
    finally:
        ex.shutdown()
        for n in (bridge, mocap, *agents):
            n.destroy_node()


def test_analyze_reports_the_limited_model_against_the_physical_bound(tmp_path):
    import json
    from k4_testing import executable, run_script
    out = tmp_path / 'a.json'
    proc = run_script([executable('k4_formation_sim', 'analyze'), '--config', UNICYCLE_YAML,
                       '--json', str(out)])
    assert proc.returncode == 0, proc.stderr
    rb = json.loads(out.read_text())['robots']
    cfg = load(UNICYCLE_YAML)
    h0 = hand_points(cfg.sim.initial_positions, cfg.sim.headings, 0.1)
    assert rb['lower_bound_time'] == pytest.approx(time_lower_bound(cfg.spec, h0))
    ref = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 20000, 1e-3,
                   headings=cfg.sim.headings)
    assert rb['virtual']['steps'] == ref.steps and rb['virtual']['converged']
    assert rb['virtual']['ratio_to_lower_bound'] >= 1.0 and rb['gradient']['ratio_to_lower_bound'] >= 1.0
    t_opt = time_lower_bound_opt(cfg.spec, h0)
    assert rb['time_lower_bound_opt'] == pytest.approx(t_opt) and t_opt > 0
    for law in ('gradient', 'virtual'):
        assert rb[law]['ratio_to_t_opt'] == pytest.approx(rb[law]['sim_time'] / t_opt)
        assert rb[law]['ratio_to_t_opt'] >= 1.0
    assert 'physical lower bounds: T_opt' in proc.stdout and 'x T_opt' in proc.stdout
    rl = rb['robots_law']                      # the robots' law for this shape and dt
    assert rl['control_law'] == 'aligned' and rl['deadlock_escape'] == 'tangent'
    assert rl['deadlock_then'] == ['orbit', 'none']
    aligned = replace(cfg.spec, law=ControlLaw.ALIGNED, gain=rl['gain'], deadlock_escape='tangent',
                      deadlock_then=('orbit', 'none'))
    assert cfg.sim.dt * rl['gain'] * linearize(aligned).lambda_max == pytest.approx(1.0)
    ref = simulate(aligned, cfg.sim.initial_positions, 1.0, 0.01, 20000, 1e-3,
                   headings=cfg.sim.headings)
    assert rb['aligned']['steps'] == ref.steps and rb['aligned']['converged']
    assert rb['aligned']['sim_time'] < min(rb[law]['sim_time'] for law in ('gradient', 'virtual'))


def test_an_unlimited_turn_rate_leaves_the_hand_point_unbounded():
    """Turning on the spot moves a hand point at any speed: T_opt counts only the 2 l."""
    pts = np.array([[0.0, 0.0], [3.0, 1.0], [-2.0, 2.5], [1.0, -3.0]])
    si = spec_of(max_speed=0.5, safety_distance=0.5)
    free = spec_of(max_speed=0.5, safety_distance=0.5, kinematics='unicycle', hand_offset=0.1)
    turn = replace(free, max_turn_rate=2.0)
    assert math.isinf(free.point_speed) and free.filter_reach is None
    assert turn.point_speed == pytest.approx(math.hypot(0.5, 0.2)) and turn.filter_reach > 0.5
    assert math.isinf(spec_of().point_speed)                           # no limit at all
    t_si = time_lower_bound_opt(si, pts)
    assert time_lower_bound_opt(free, pts) == pytest.approx(t_si - 2 * 0.1 / 0.5, rel=1e-12)
    assert time_lower_bound_opt(turn, pts) >= time_lower_bound_opt(free, pts)


def test_both_lower_bounds_stay_below_a_turn_on_the_spot():
    """A hand point moves faster than max_speed when its robot turns: neither bound may miss it."""
    from k4_formation_agent.core.geometry import classical_mds, distance_errors
    turn = spec_of(max_speed=0.1, kinematics='unicycle', hand_offset=0.1, max_turn_rate=100.0)
    hands = classical_mds(turn.d2)
    start = hands.copy()
    start[0] += np.array([-0.2, 0.0])    # robot 0 faces west; facing east, it is in its place
    feasible = math.pi / turn.max_turn_rate                   # a half turn, nobody else moves
    assert time_lower_bound(turn, start) <= feasible
    assert time_lower_bound_opt(turn, start) <= feasible
    far = hands.copy()
    far[0] += np.array([-3.0, 0.0])      # far off: the centre's travel at max_speed bounds it
    error = float(np.max(np.abs(distance_errors(far, turn.d2))))
    assert error > 1.0
    assert time_lower_bound(turn, far) == pytest.approx((error - 4 * 0.1) / (2 * 0.1))


def test_a_speed_limited_summary_times_the_run_against_t_opt():
    from k4_formation_agent.core.report import format_summary, make_summary
    cfg = load(UNICYCLE_YAML)
    h0 = hand_points(cfg.sim.initial_positions, cfg.sim.headings, 0.1)
    res = simulate(cfg.spec, cfg.sim.initial_positions, 1.0, 0.01, 20000, 1e-3,
                   headings=cfg.sim.headings)
    s = make_summary(cfg.spec, res.positions, res.virtual_z, res.steps, 0.01, res.converged,
                     0.0, headings=res.headings, start_points=h0)
    t_opt = time_lower_bound_opt(cfg.spec, h0)
    assert res.converged and s['time_lower_bound_opt'] == t_opt
    assert s['time_lower_bound'] == time_lower_bound(cfg.spec, h0)
    assert s['time_over_t_opt'] == pytest.approx(res.steps * 0.01 / t_opt) and s['time_over_t_opt'] > 1
    assert 'x T_opt' in format_summary(s)
    late = make_summary(cfg.spec, res.positions, res.virtual_z, res.steps, 0.01, False, 0.0,
                        headings=res.headings, start_points=h0)
    assert late['time_over_t_opt'] is None            # not converged: no ratio
    bare = make_summary(replace(cfg.spec, max_speed=0.0), res.positions, res.virtual_z,
                        res.steps, 0.01, True, 0.0, headings=res.headings, start_points=h0)
    assert 'time_lower_bound_opt' not in bare          # no speed limit: no bound


def test_unicycle_commands_use_linear_x_and_angular_z_only():
    from k4_formation_msgs_py import conversions as conv
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import TwistStamped
    data = conv.command_to_cdr(2, np.array([0.4, -1.5]), 123, unicycle=True)
    msg = deserialize_message(data, TwistStamped)
    assert (msg.twist.linear.x, msg.twist.angular.z) == (0.4, -1.5)
    assert (msg.twist.linear.y, msg.twist.linear.z, msg.twist.angular.x) == (0.0, 0.0, 0.0)
    stamp, cmd = conv.command_from_cdr(data, 2, unicycle=True)
    assert stamp == 123 and list(cmd) == [0.4, -1.5]
    with pytest.raises(conv.MessageError, match='only linear.x and linear.y'):
        conv.command_from_cdr(data, 2)                     # a single integrator does not turn
    slide = conv.command_to_cdr(2, np.array([0.4, 0.3]), 0)
    with pytest.raises(conv.MessageError, match='only linear.x and angular.z'):
        conv.command_from_cdr(slide, 2, unicycle=True)     # a unicycle does not slide


def test_one_agents_command_equals_the_kinematics_arrays():
    """core.command's plain-Python limits give exactly kinematics' batched result."""
    from k4_formation_agent.core.command import agent_command
    from k4_formation_agent.core.kinematics import Kinematics, speed_factor, unicycle_limited
    from k4_formation_agent.core.spec import FormationSpec
    rng = np.random.default_rng(0)
    for kin, vmax, wmax in ((Kinematics.UNICYCLE, 0.0, 0.0), (Kinematics.UNICYCLE, 0.5, 2.0),
                            (Kinematics.UNICYCLE, 0.22, 0.0),
                            (Kinematics.SINGLE_INTEGRATOR, 0.0, 0.0),
                            (Kinematics.SINGLE_INTEGRATOR, 0.3, 0.0)):
        spec = FormationSpec(PAPER_D2, kinematics=kin, max_speed=vmax, max_turn_rate=wmax,
                             hand_offset=0.05, gain=1.3, agent_gains=(1.0, 0.5, 1.0, 1.0))
        for n in range(1000):
            u = rng.normal(size=2) * rng.uniform(0.01, 5.0)
            out = agent_command(spec, n % 4, u, None)
            vel = spec.gain * spec.agent_gains[n % 4] * u
            if kin is Kinematics.UNICYCLE:
                ref, s = unicycle_limited(vel, 0.05, vmax, wmax)
            else:
                s = speed_factor(vel, vmax) if vmax > 0 else 1.0
                ref = s * vel
            np.testing.assert_array_equal(out.command, ref)
            assert out.factor == float(s)
