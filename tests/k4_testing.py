"""Helpers for the tests: the paper example, in-process systems, subprocess runs."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_YAML = os.path.join(ROOT, 'config', 'paper_example.yaml')
PAPER_D2 = np.array([16.0, 25.0, 10.0, 17.0, 18.0, 5.0])
PAPER_REALIZATION = np.array([[0.0, 0.0], [4.0, 0.0], [3.0, 4.0], [1.0, 3.0]])


#: The formation of real-time tests whose agents cannot compensate the loop at first
#: (restarts, a pose bridge).  a = dt*gain*lambda_max = 0.36 tolerates commands three steps
#: late even before the agents' own-motion compensation has learnt the loop (the delay bound
#: 2 sin(pi/14) = 0.445), which a loaded machine produces while six processes start.  At a =
#: 1.45 (the paper at gain 1) one start in 32 here diverged within 0.32 s; at 0.72 (one step)
#: one suite run with a core kept busy diverged at step 84 with commands 8 steps late.
#: The paper's shape, start and law (virtual, agent 4), with the block-Jacobi preconditioner
#: and alpha = 2 (what `analyze` recommends for agent 4): kappa 14.3 against the paper's 99.1,
#: so at the same a it converges to 1e-5 in 412 steps where the paper at gain 0.25 took 2,553
#: (these tests are about the faults, not the paper's rate; test_faults checks the figures).
FAULT_PARAMS = {'preconditioner': 'jacobi', 'alpha': 2.0, 'gain': 0.8}

#: The environment of tests that SIGKILL a node and go on: Fast DDS over loopback UDP, no
#: shared memory (config/fastdds_udp_loopback.xml says why; the LOCALHOST discovery range would
#: bring shared memory back).
UDP_ONLY = {'FASTRTPS_DEFAULT_PROFILES_FILE': os.path.join(ROOT, 'config',
                                                           'fastdds_udp_loopback.xml'),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


def random_filter_instances(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random safety-filter instances: commands ``(n, 2)`` [m/s], neighbours ``(n, 3, 2)``."""
    rng = np.random.default_rng(seed)
    rel = rng.normal(size=(n, 3, 2)) * rng.uniform(0.2, 3, size=(n, 1, 1))
    u = rng.normal(size=(n, 2)) * rng.uniform(0.01, 10, size=(n, 1))
    return u, rel


def paper_params(**overrides: Any) -> dict[str, Any]:
    """The paper example's parameters as the YAML gives them (integers included)."""
    from k4_formation_agent.core.rosyaml import load_yaml
    params = load_yaml(PAPER_YAML)
    params.update(overrides)
    return params


@dataclass
class SystemRun:
    """What an in-process run of the five nodes produced."""

    summary: dict
    trajectory: np.ndarray        # (steps + 1, 22), recording.COLUMNS
    sim: Any
    agents: list


def make_system(context, params: dict[str, Any], sim_extra: dict[str, Any] | None = None,
                namespace: str = '/', agent_extra: dict[str, Any] | None = None):
    """Create the simulator and the four agents in ``context`` with ``params`` overrides.

    The formation lives in ``namespace``; ``agent_extra`` overrides go to every agent.
    """
    from k4_formation_sim.sim_node import SimulatorNode
    from rclpy.parameter import Parameter

    def overrides(d):
        return [Parameter(k, value=v) for k, v in d.items()]

    sim = SimulatorNode(context=context, namespace=namespace, keep_trajectory=True,
                        parameter_overrides=overrides({**params, **(sim_extra or {})}))
    agents = [make_agent(context, params, i, namespace, agent_extra) for i in range(1, 5)]
    return sim, agents


def make_agent(context, params: dict[str, Any], agent_id: int, namespace: str = '/',
               extra: dict[str, Any] | None = None):
    """Create agent ``agent_id`` in ``context``: the agent keys of ``params``, all of ``extra``."""
    from k4_formation_agent.agent_node import AGENT_KEYS, AgentNode
    from k4_formation_msgs_py import topics
    from rclpy.parameter import Parameter
    keys = {k: v for k, v in params.items() if k in AGENT_KEYS or k == 'use_sim_time'}
    return AgentNode(context=context, namespace=topics.agent_namespace(agent_id, namespace),
                     parameter_overrides=[Parameter(k, value=v) for k, v in
                                          {**keys, **(extra or {}),
                                           'agent_id': agent_id}.items()])


@contextlib.contextmanager
def spinning(context, nodes: list):
    """One EventsExecutor in ``context`` over ``nodes``; afterwards it is shut down and every
    node destroyed, whatever happened."""
    from k4_formation_agent.runtime import make_executor

    executor = make_executor(context)
    try:
        for n in nodes:
            executor.add_node(n)
        yield executor
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()


def run_system(context, params: dict[str, Any], timeout: float = 60.0,
               sim_extra: dict[str, Any] | None = None, namespace: str = '/',
               agent_extra: dict[str, Any] | None = None) -> SystemRun:
    """Run simulator + four agents on one EventsExecutor until the simulator finishes.

    Fails (AssertionError) if the simulator has not finished within ``timeout`` seconds.
    """
    from k4_formation_agent.runtime import spin_until

    sim, agents = make_system(context, params, sim_extra, namespace, agent_extra)
    with spinning(context, [sim, *agents]) as executor:
        done = spin_until(executor, sim.finished, timeout)
        assert done, f'simulator not finished after {timeout} s (step {sim.step})'
        return SystemRun(sim.summary, sim.trajectory.array(), sim, agents)


def run_script(args: list[str], timeout: float = 120.0, env: dict | None = None,
               **kw: Any) -> subprocess.CompletedProcess:
    """Run a project script or executable with a bounded wait."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(args, cwd=ROOT, env=full_env, capture_output=True, text=True,
                          timeout=timeout, **kw)


def run_in_pty(args: list[str], timeout: float = 120.0) -> str:
    """Run a command with stdout and stderr on a pseudo-terminal; return what it printed."""
    import fcntl
    import pty
    import select
    import struct
    import termios
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack('HHHH', 40, 100, 0, 0))  # 100 columns
    proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=slave,
                            stderr=slave)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:          # the other end closed: the process is done
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        else:
            raise AssertionError(f'{args[:3]} still running after {timeout} s')
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        os.close(master)
    return b''.join(chunks).decode(errors='replace')


def python() -> str:
    """The interpreter running the tests (the one rclpy lives in)."""
    return sys.executable


def fifo_permitted(priority: int = 10) -> bool:
    """Tell whether a process of this user may take ``SCHED_FIFO`` ``priority`` here."""
    code = ('import os; os.sched_setscheduler(0, os.SCHED_FIFO, '
            f'os.sched_param({priority}))')
    return subprocess.run([sys.executable, '-c', code], capture_output=True,
                          timeout=30).returncode == 0


def wait_for(predicate, timeout: float, period: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


def sim_stamps(err: str) -> tuple[float, float]:
    """The rcutils wall stamps [s] of the simulator's step 0 and of its last line in ``err``."""
    lines = [ln for ln in err.splitlines() if 'simulator]: ' in ln]     # any namespace
    stamp = [float(ln.split('] [')[1].split(']')[0]) for ln in lines]
    return stamp[next(i for i, ln in enumerate(lines) if 'all agents up' in ln)], stamp[-1]


@contextlib.contextmanager
def stepping_run(args: list[str], err_path, env: dict | None = None):
    """
    ``run_formation.sh args`` in the background, yielded once its simulator has taken step 0.

    On leaving, it must still be running (it stepped all along); it is stopped with SIGTERM
    (its summary says ``interrupted by SIGTERM``) and must exit with status 1.  Two runs
    started together need not overlap at all (one was seen to finish before the other's step
    0): a run inside this one's block overlaps it by construction.
    """
    import signal
    with open(err_path, 'w') as err:
        proc = subprocess.Popen(['./run_formation.sh', *args], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=err)

    def tail() -> str:
        with open(err_path) as fh:
            return fh.read()[-3000:]
    try:
        assert wait_for(lambda: 'all agents up' in tail() or proc.poll() is not None, 90.0)
        assert proc.poll() is None, tail()
        yield proc
        assert proc.poll() is None, tail()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 1, tail()
    finally:
        if proc.poll() is None:
            proc.kill()


def safe_starts(rng, n: int, d: float, half: float = 3.0):
    """``n`` starts ``(n, 4, 2)`` [m] uniform in a square of half-side ``half``, every pair >= d."""
    from k4_formation_agent.core.separation import pair_distances
    out = []
    while len(out) < n:
        q = rng.uniform(-half, half, (4, 2))
        if np.min(pair_distances(q)) >= d:
            out.append(q)
    return np.array(out)


def write_config(folder, name: str = 'cfg.yaml', **overrides: Any) -> str:
    """The paper example with ``overrides`` as a params YAML in ``folder``; returns its path."""
    import yaml
    path = os.path.join(str(folder), name)
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': paper_params(**overrides)}}, fh)
    return path


def executable(pkg: str, name: str) -> str:
    """The file `ros2 run pkg name` would run (the tests run inside the sourced workspace)."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(':'):
        path = os.path.join(prefix, 'lib', pkg, name)
        if os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(f'{pkg}/{name}')


class Processes:
    """Node processes started by a test; every one is stopped (escalating) at the end."""

    def __init__(self, folder, env: dict | None = None) -> None:
        self.folder = str(folder)
        # unbuffered node logs, so a test can read them while the node runs
        self.env = {**os.environ, 'RCUTILS_LOGGING_BUFFERED_STREAM': '0',
                    'PYTHONUNBUFFERED': '1', **(env or {})}
        self.procs: dict[str, subprocess.Popen] = {}

    def agent(self, i: int, cfg: str, name: str | None = None,
              prefix: list[str] | None = None) -> subprocess.Popen:
        return self.start(name or f'agent_{i}', [
            executable('k4_formation_agent', 'agent'), '--ros-args', '-r',
            f'__ns:=/agent_{i}', '-p', f'agent_id:={i}', '--params-file', cfg], prefix)

    def simulator(self, cfg: str, summary: str, name: str = 'simulator',
                  extra: list[str] | None = None,
                  prefix: list[str] | None = None) -> subprocess.Popen:
        return self.start(name, [executable('k4_formation_sim', 'simulator'), '--ros-args',
                                 '--params-file', cfg, '-p', f'summary_file:={summary}',
                                 *(extra or [])], prefix)

    def start(self, name: str, args: list[str], prefix: list[str] | None = None):
        log = open(os.path.join(self.folder, f'{name}.log'), 'a')
        proc = subprocess.Popen([*(prefix or []), *args], env=self.env, stdout=log,
                                stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        with open(os.path.join(self.folder, f'{name}.log')) as fh:
            return fh.read()

    def shm_clean(self) -> None:
        """Remove the Fast DDS shared-memory files SIGKILLed processes of this domain left."""
        from k4_formation_msgs_py.isolation import clean_shm
        domain = self.env.get('ROS_DOMAIN_ID')
        if domain is not None and domain.isdigit():
            clean_shm(int(domain))

    def kill(self, name: str, timeout: float = 10.0) -> None:
        """
        SIGKILL ``name``, wait until it is gone, then clean what it left (as a supervisor does).

        Until the kernel has torn the process down it still maps its segments, and the
        cleaner leaves what a live process maps.  A port the other nodes still map stays
        either way (measured: nothing removed after an agent's SIGKILL, with or without the
        wait), which is why a restart can still go deaf (tests/test_faults.py: _restart).
        """
        import signal
        proc = self.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=timeout)
        self.shm_clean()

    def stop_all(self) -> None:
        import signal
        live = [p for p in self.procs.values() if p.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for p in live:
                if p.poll() is None:
                    p.send_signal(sig)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and any(p.poll() is None for p in live):
                time.sleep(0.05)
            live = [p for p in live if p.poll() is None]
            if not live:
                break
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self.shm_clean()


class Monitor:
    """A test-side node recording ground truth and every agent's commands (wall-stamped)."""

    def __init__(self, context) -> None:
        from geometry_msgs.msg import PointStamped, TwistStamped
        from k4_formation_agent.runtime import make_executor
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray

        self.node = Node('k4_test_monitor', context=context)
        self.states: list[tuple[float, Any]] = []
        self.commands: dict[int, list[tuple[float, np.ndarray]]] = {i: [] for i in range(1, 5)}
        self.z: list[tuple[float, float]] = []
        self.node.create_subscription(
            Float64MultiArray, topics.STATE,
            lambda m: self.states.append((time.monotonic(), conv.state_from_msg(m))),
            qos.monitoring_qos())
        for i in range(1, 5):
            self.node.create_subscription(
                TwistStamped, topics.cmd_vel_topic(i),
                lambda m, i=i: self.commands[i].append(
                    (time.monotonic(), conv.command_from_msg(m, i)[1])), qos.control_qos())
        self.node.create_subscription(
            PointStamped, topics.VIRTUAL_Z,
            lambda m: self.z.append((time.monotonic(), m.point.z)), qos.virtual_z_qos())
        self.executor = make_executor(context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def step(self) -> int:
        return self.states[-1][1].step if self.states else -1

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``ip ARGS`` (iproute2) with a bounded wait."""
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20,
                          check=check)


@contextlib.contextmanager
def two_hosts(prefix: str, subnet: str):
    """Two network namespaces ('hosts') joined by a veth pair, removed afterwards.

    Yields ``(namespaces, veths)``; addresses ``SUBNET.1`` and ``SUBNET.2`` (/24), multicast
    routed on the link for DDS discovery.  Raises ``subprocess.CalledProcessError`` when the
    machine does not allow it (the caller decides whether that is a skip).
    """
    tag = f'{os.getpid() % 100000}'
    ns = (f'{prefix}{tag}a', f'{prefix}{tag}b')
    veth = (f'{prefix}v{tag}a', f'{prefix}v{tag}b')
    try:
        ip('netns', 'add', ns[0])
        ip('netns', 'add', ns[1])
        ip('link', 'add', veth[0], 'type', 'veth', 'peer', 'name', veth[1])
        for k in (0, 1):
            ip('link', 'set', veth[k], 'netns', ns[k])
            ip('-n', ns[k], 'addr', 'add', f'{subnet}.{k + 1}/24', 'dev', veth[k])
            ip('-n', ns[k], 'link', 'set', veth[k], 'up')
            ip('-n', ns[k], 'link', 'set', 'lo', 'up')
            ip('-n', ns[k], 'route', 'add', '224.0.0.0/4', 'dev', veth[k])  # discovery
        yield ns, veth
    finally:
        for name in ns:
            ip('netns', 'del', name, check=False)


# --- intruders (tests/test_intruders.py, bench/bench_intruders.py) ---------------------------

@contextlib.contextmanager
def own_context():
    """
    A Context (one DDS participant) of its own on the session's domain, shut down afterwards.

    For a second formation in one test, or an intruder: in one participant, nodes destroyed
    and created again under the same names can leave the graph without their node names
    (seen: a formation made again beside a stolen-name intruder listed its own simulator as
    unnamed), which one process per node never does.
    """
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        yield context
    finally:
        close_context(context)


def close_context(context) -> None:
    """
    Shut ``context`` down and destroy it: its DDS participant leaves the graph now.

    A context only shut down keeps its participant until the garbage collector gets to it
    (measured: seven threads and every endpoint left per context), so later tests on the
    session's domain would see its nodes' endpoints, under their names, beside their own.
    """
    import rclpy
    rclpy.try_shutdown(context=context)
    context.destroy()


class Spoofer:
    """A test node publishing well-formed measurements to agent 1 at 50 Hz, own executor."""

    def __init__(self, context, stamp) -> None:
        from geometry_msgs.msg import PoseArray
        from k4_formation_agent.runtime import make_executor
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        from rclpy.node import Node

        self.node = Node('spoofer', context=context)
        self.pub = pub = self.node.create_publisher(PoseArray, topics.measurements_topic(1),
                                                    qos.control_qos())
        rel = np.array([[3.0, 0.5], [1.0, 1.0], [-2.0, 2.0]])   # plausible, and wrong
        self.sent = 0

        self.first_delivered: float | None = None   # [s, monotonic] its first matched message

        def send():
            pub.publish(conv.measurements_to_msg(1, rel, stamp()))
            self.sent += 1
            if self.first_delivered is None and pub.get_subscription_count() > 0:
                self.first_delivered = time.monotonic()

        self.node.create_timer(0.02, send)
        # its own executor: the EventsExecutor still calls a removed node's callbacks
        self.executor = make_executor(context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


#: The intruder's command: distinctive, so that an integrated one would show.
TELEOP_V = (0.123456789, -0.0987654321)


class Teleop:
    """
    An intruder on agent 2's ``cmd_vel``: answers every ``/agent_2/measurements`` with a
    well-formed command of the same stamp, and sends an answer unasked at 50 Hz (stamped
    ``stamp()`` [ns], step 0's by default).

    ``stolen``: it runs as ``agent`` in ``/agent_2`` (the agent's own name), else as
    ``teleop`` in ``/``.  Its own executor, as :class:`Spoofer`.
    """

    def __init__(self, context, stolen: bool, unicycle: bool = False, stamp=None) -> None:
        from geometry_msgs.msg import PoseArray, TwistStamped
        from k4_formation_agent.runtime import make_executor
        from k4_formation_msgs_py import conversions as conv
        from k4_formation_msgs_py import qos, topics
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node

        # a participant of its own, as an intruder's process has (two nodes of one name in
        # one participant share its node-name record: destroying one unnames both)
        self.context = context = Context()
        rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
        self.node = (Node('agent', namespace='/agent_2', context=context) if stolen
                     else Node('teleop', context=context))
        self.pub = pub = self.node.create_publisher(TwistStamped, topics.cmd_vel_topic(2),
                                                    qos.control_qos())
        v = np.array(TELEOP_V)
        self.sent = 0

        self.first_delivered: float | None = None   # [s, monotonic] its first matched message

        def send(stamp: int) -> None:
            pub.publish(conv.command_to_msg(2, v, stamp, unicycle))
            self.sent += 1
            if self.first_delivered is None and pub.get_subscription_count() > 0:
                self.first_delivered = time.monotonic()

        def answer(msg) -> None:
            send(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

        self.node.create_subscription(PoseArray, topics.measurements_topic(2), answer,
                                      qos.reader(qos.control_qos()))
        self.node.create_timer(0.02, lambda: send(stamp() if stamp is not None else 0))
        self.executor = make_executor(context)
        self.executor.add_node(self.node)

    def matched(self, reader=None, timeout: float = 20.0) -> bool:
        """
        Spin it until it is there: its writer matched a reader, or ``reader`` (the simulator's
        subscription: matching is not symmetric in time) has matched it beside agent 2.
        """
        def there() -> bool:
            return (self.pub.get_subscription_count() >= 1 if reader is None
                    else reader.get_publisher_count() >= 2)

        deadline = time.monotonic() + timeout
        while not there() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return there()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        close_context(self.context)


def record_integrations(sim) -> list:
    """Wrap the run's integration: every velocity array integrated, in order."""
    seen = []
    integrate = sim.run.integrate

    def recording(v):
        seen.append(np.array(v, dtype=float))
        return integrate(v)

    sim.run.integrate = recording
    return seen


#: ``foreign_publishers: hold`` for the simulator and the agents alike (one params file).
HOLD = {'foreign_publishers': 'hold'}


def hold_system(context, **params: Any):
    """The paper's formation under ``hold`` in ``context`` (``params``: overrides)."""
    return make_system(context, paper_params(**params), HOLD, agent_extra=HOLD)


def none_of(integrated: list, value: float = TELEOP_V[0]) -> bool:
    """Tell whether no integrated velocity array holds the intruder's ``value``."""
    return all(not np.any(np.isclose(v, value, rtol=0, atol=1e-12)) for v in integrated)


def spin_with(executor, intruder, until, timeout: float) -> bool:
    """Spin ``executor`` and the ``intruder``'s own (None: none) until ``until()``, bounded."""
    deadline = time.monotonic() + timeout
    while not until() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.005)
        if intruder is not None:
            intruder.executor.spin_once(timeout_sec=0.001)
    return until()
