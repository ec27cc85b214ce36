"""SROS2: what these wheels do with DDS Security asked for, each time in one line.

A keystore laid out as ``ros2 security`` lays it out is made with openssl
(:mod:`k4_keystore`).  Measured against the PyPI wheels: rcl finds the enclave, then Fast DDS
refuses the participant ("This Fast DDS version doesn't have the security libraries"), under
``Enforce`` and ``Permissive`` alike; every node and ``run_formation.sh`` end with one line
saying so (after rcl's own INFO line naming the enclave directory it found).  A sourced Jazzy whose Fast DDS has security would run secured instead: that
path (``--enclaves``) cannot be tested here.
"""

import os
import shutil

import pytest
from k4_formation_agent.security import NO_DDS_SECURITY
from k4_keystore import make_keystore
from k4_testing import executable, run_script, write_config

NODES = {
    'agent': ('k4_formation_agent', ['-r', '__ns:=/agent_1', '-p', 'agent_id:=1']),
    'simulator': ('k4_formation_sim', []),
    'pose_bridge': ('k4_formation_agent', []),
}
ENCLAVES = ['/k4/simulator', '/k4/pose_bridge', '/k4/recorder'] + [
    f'/k4/agent_{i}' for i in range(1, 5)]


@pytest.fixture(scope='module')
def keystore(tmp_path_factory):
    if shutil.which('openssl') is None:
        pytest.skip('the openssl command line is not installed (apt install openssl)')
    return make_keystore(str(tmp_path_factory.mktemp('sros2') / 'keystore'), ENCLAVES)


def secure_env(keystore, strategy='Enforce'):
    return {'ROS_SECURITY_ENABLE': 'true', 'ROS_SECURITY_STRATEGY': strategy,
            'ROS_SECURITY_KEYSTORE': keystore}


def one_line(r):
    """The node's one line (rcl's own INFO naming the enclave it found may precede it)."""
    lines = [ln for ln in r.stderr.splitlines()
             if ln.strip() and not ln.startswith('[INFO]')]
    assert len(lines) == 1, r.stderr
    assert r.stderr.rstrip().endswith(lines[0])
    return lines[0]


def test_the_keystore_has_the_layout_of_ros2_security(keystore):
    for f in ('public/ca.cert.pem', 'public/identity_ca.cert.pem', 'private/ca.key.pem',
              'enclaves/governance.p7s', 'enclaves/k4/agent_1/cert.pem',
              'enclaves/k4/agent_1/key.pem', 'enclaves/k4/agent_1/permissions.p7s',
              'enclaves/k4/agent_1/governance.p7s', 'enclaves/k4/agent_1/identity_ca.cert.pem',
              'enclaves/k4/agent_1/permissions_ca.cert.pem'):
        assert os.path.isfile(os.path.join(keystore, f)), f
    r = run_script(['openssl', 'verify', '-CAfile', f'{keystore}/public/ca.cert.pem',
                    f'{keystore}/enclaves/k4/agent_1/cert.pem'], timeout=30)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize('strategy', ['Enforce', 'Permissive'])
@pytest.mark.parametrize('node', sorted(NODES))
def test_every_node_with_a_complete_keystore_ends_in_one_line(tmp_path, keystore, node,
                                                              strategy):
    pkg, extra = NODES[node]
    enclave = '/k4/agent_1' if node == 'agent' else f'/k4/{node}'
    r = run_script([executable(pkg, node), '--ros-args', *extra, '--enclave', enclave,
                    '--params-file', write_config(tmp_path)], timeout=60,
                   env=secure_env(keystore, strategy))
    assert r.returncode == 2
    assert one_line(r) == f'{node}: error: {NO_DDS_SECURITY}'


def test_the_enclave_is_the_one_given_an_enforced_missing_one_is_refused(tmp_path, keystore):
    r = run_script([executable('k4_formation_agent', 'agent'), '--ros-args', '-r',
                    '__ns:=/agent_1', '-p', 'agent_id:=1', '--enclave', '/k4/nobody',
                    '--params-file', write_config(tmp_path)], timeout=60,
                   env=secure_env(keystore))
    assert r.returncode == 2
    line = one_line(r)
    assert line.startswith('agent: error: ') and "enclaves/k4/nobody' does not exist" in line


@pytest.mark.slow
def test_run_formation_with_security_ends_in_one_line_and_starts_no_node(tmp_path, keystore):
    logs = tmp_path / 'logs'
    r = run_script(['./run_formation.sh', '--enclaves', '/k4', '--log-dir', str(logs)],
                   timeout=120, env=secure_env(keystore))
    assert r.returncode == 2, r.stderr[-2000:]
    errors = [ln for ln in r.stderr.splitlines() if 'error' in ln]
    assert errors == [f'run_formation.sh: error: {NO_DDS_SECURITY}'], r.stderr[-2000:]
    assert 'Traceback' not in r.stderr
    assert not list(logs.glob('*.log'))              # no node was started


def test_run_formation_with_a_missing_keystore_ends_in_rcls_one_line(tmp_path):
    r = run_script(['./run_formation.sh', '--log-dir', str(tmp_path / 'logs')], timeout=120,
                   env=secure_env(str(tmp_path / 'no_keystore')))
    assert r.returncode == 2, r.stderr[-2000:]
    errors = [ln for ln in r.stderr.splitlines() if 'error' in ln]
    assert len(errors) == 1 and errors[0].startswith('run_formation.sh: error: ')
    assert 'SECURITY ERROR' in errors[0] and 'Traceback' not in r.stderr
