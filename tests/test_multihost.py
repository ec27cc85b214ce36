"""Several hosts: network namespaces joined by a veth pair; DDS security (SROS2) probe."""

import json
import os
import shutil

import pytest
from k4_formation_msgs_py.isolation import claim_domain_id
from k4_testing import executable, ip, Processes, run_script, two_hosts as k4_two_hosts
from k4_testing import write_config


@pytest.fixture
def two_hosts():
    """Two network namespaces ('hosts') linked by a veth pair; removed afterwards."""
    if shutil.which('ip') is None:
        pytest.skip('iproute2 (ip) is not installed')
    if os.geteuid() != 0:
        pytest.skip('network namespaces need root')
    probe_ns = f'k4probe{os.getpid()}'
    probe = ip('netns', 'add', probe_ns, check=False)
    if probe.returncode != 0:
        pytest.skip(f'this machine does not allow network namespaces: {probe.stderr.strip()}')
    ip('netns', 'del', probe_ns, check=False)
    with k4_two_hosts('k4h', f'10.231.{os.getpid() % 250}') as hosts:
        yield hosts


def _rx_bytes(ns, dev):
    out = ip('-n', ns, '-s', 'link', 'show', dev).stdout.split('\n')
    i = next(k for k, line in enumerate(out) if 'RX:' in line)
    return int(out[i + 1].split()[0])


def _run_split(tmp_path, ns, cfg, discovery, start_timeout):
    lease = claim_domain_id()
    env = {'ROS_DOMAIN_ID': str(lease.domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery,
           # shared memory would let the 'hosts' talk through /dev/shm: force the network
           # (the LOCALHOST range makes rmw_fastrtps add shared memory back, measured; there
           # the namespaces never discover each other, which is what that test asserts)
           'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    procs = Processes(tmp_path, env)
    summary = tmp_path / f'summary_{discovery}.json'
    try:
        for i in range(1, 5):
            procs.agent(i, cfg, f'agent_{i}_{discovery}', prefix=['ip', 'netns', 'exec', ns[1]])
        sim = procs.simulator(cfg, str(summary), f'simulator_{discovery}',
                              ['-p', f'start_timeout:={start_timeout}'],
                              prefix=['ip', 'netns', 'exec', ns[0]])
        sim.wait(timeout=start_timeout + 60)
        return sim.returncode, json.loads(summary.read_text())
    finally:
        procs.stop_all()
        lease.release()


def test_simulator_and_agents_on_different_hosts_converge(two_hosts, tmp_path):
    ns, veth = two_hosts
    cfg = write_config(tmp_path)
    before = _rx_bytes(ns[0], veth[0])
    rc, s = _run_split(tmp_path, ns, cfg, 'SUBNET', 20.0)
    moved = _rx_bytes(ns[0], veth[0]) - before
    assert rc == 0 and s['converged'] and s['steps'] == 321
    assert moved > 100_000, f'only {moved} bytes crossed the link'
    print(f'multi-host: {s["steps"]} steps in {s["wall_time"]:.2f} s, {moved} bytes received '
          'by the simulator host')


def test_localhost_only_discovery_keeps_the_hosts_apart(two_hosts, tmp_path):
    ns, _ = two_hosts
    cfg = write_config(tmp_path)
    rc, s = _run_split(tmp_path, ns, cfg, 'LOCALHOST', 3.0)
    assert rc == 1 and not s['converged'] and 'agents not up' in s['note']


def test_sros2_enclaves_with_this_build(tmp_path):
    """Security on: the node must refuse to start rather than run unsecured.

    With the PyPI Fast DDS (built without -DSECURITY=ON) the node says in one line that this
    RMW has no DDS Security and what to install; with a Fast DDS that has security, the dummy
    certificates here are rejected instead.  Either way: no insecure node.
    """
    enclave = tmp_path / 'keystore' / 'enclaves' / 'k4'
    enclave.mkdir(parents=True)
    for f in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
              'governance.p7s', 'permissions.p7s'):
        (enclave / f).write_text('not a certificate\n')
    cfg = write_config(tmp_path)
    proc = run_script([executable('k4_formation_agent', 'agent'), '--ros-args', '--enclave',
                       '/k4', '-r', '__ns:=/agent_1', '-p', 'agent_id:=1', '--params-file', cfg],
                      timeout=30, env={'ROS_SECURITY_KEYSTORE': str(tmp_path / 'keystore'),
                                       'ROS_SECURITY_ENABLE': 'true',
                                       'ROS_SECURITY_STRATEGY': 'Enforce'})
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith('agent: error:'), line
    assert ('no DDS Security' in line
            or ('cannot create the node' in line and 'cert' in line.lower())), line
    print('SROS2 probe:', line)
