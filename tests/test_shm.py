"""Nothing left behind in /dev/shm: the Fast DDS segments of SIGKILLed nodes are cleaned."""

from __future__ import annotations

import os
import signal
import time

from k4_testing import Processes, write_config
from k4_formation_msgs_py.isolation import cleaners_held, clean_shm, domain_shm_files, port_in_use


def _wait_log(procs, name, text, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in procs.log(name):
            return
        time.sleep(0.05)
    raise AssertionError(f'{name} never logged {text!r}:\n{procs.log(name)[-2000:]}')


def test_sigkilled_nodes_leave_segments_that_clean_shm_removes(tmp_path, domain_id):
    before = set(domain_shm_files(domain_id))
    shared_before = set(domain_shm_files(None))
    cfg = write_config(tmp_path, lockstep=False, max_steps=10_000_000,
                       convergence_tolerance=0.0)
    procs = Processes(tmp_path)
    try:
        for i in range(1, 5):
            procs.agent(i, cfg)
        procs.simulator(cfg, str(tmp_path / 's.json'))
        _wait_log(procs, 'simulator', 'all agents up')
        with cleaners_held():              # tests in parallel: no other cleaning meanwhile
            for p in procs.procs.values():
                p.send_signal(signal.SIGKILL)
            for p in procs.procs.values():
                p.wait(timeout=10)
            left = set(domain_shm_files(domain_id)) - before
            assert left, 'SIGKILLed participants left nothing: this test would not see a leak'
            shared = set(domain_shm_files(None)) - shared_before     # the ports from 7000 up
            assert shared, 'SIGKILLed participants left no shared port: the test would miss it'
            procs.shm_clean()              # the domain's and the shared ports' unused files
        # (what stays is in use: the test process's own participants may open ports too)
        assert all(port_in_use(n) for n in set(domain_shm_files(domain_id)) - before)
        # A shared port the killed nodes freed may be taken again at once by another test's
        # live participant: what stays must be in use, then.
        kept = shared & set(domain_shm_files(None))
        assert all(port_in_use(n) for n in kept), kept
    finally:
        procs.stop_all()


def test_clean_shm_touches_only_its_domain(tmp_path):
    folder = tmp_path / 'shm'
    folder.mkdir()
    mine = ['fastrtps_port14661', 'sem.fastrtps_port14661_mutex',       # domain 29
            'fastrtps_port14661_el']                                     # (its lock file)
    orphans = ['fastrtps_974c2475fb1b3e2e', 'fastrtps_974c2475fb1b3e2e_el']  # nobody's
    shared = ['fastrtps_port7000', 'sem.fastrtps_port7000_mutex',         # every domain's
              'fastrtps_port7000_el']                                    # (dead: unlocked)
    others = ['fastrtps_port14911', 'sem.fastrtps_port14911_mutex',      # domain 30
              'fastrtps_port14911_el', 'fastrtps_port7400', 'fastrtps_port6999',
              'unrelated_file']
    for n in mine + orphans + shared + others:
        (folder / n).write_text('x')
    assert domain_shm_files(29, str(folder)) == sorted(mine)
    assert domain_shm_files(None, str(folder)) == sorted(shared)
    assert sorted(clean_shm(29, str(folder))) == sorted(mine + orphans + shared)
    assert sorted(os.listdir(folder)) == sorted(others)


def test_a_held_lock_keeps_a_port_and_a_segment(tmp_path):
    """A lock file someone holds (a live participant's) keeps its group, unmapped or not."""
    import fcntl
    folder = tmp_path / 'shm'
    folder.mkdir()
    names = ['fastrtps_port14661', 'fastrtps_port14661_el', 'fastrtps_0123456789abcdef',
             'fastrtps_0123456789abcdef_el', 'fastrtps_port7001', 'fastrtps_port7001_el']
    for n in names:
        (folder / n).write_text('x')
    held = [open(folder / 'fastrtps_port14661_el'), open(folder / 'fastrtps_0123456789abcdef_el'),
            open(folder / 'fastrtps_port7001_el')]
    try:
        for fh in held:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert clean_shm(29, str(folder)) == []
        assert sorted(os.listdir(folder)) == sorted(names)
    finally:
        for fh in held:
            fh.close()
    assert sorted(clean_shm(29, str(folder))) == sorted(names)


def test_a_live_participants_segments_are_never_removed(ros_context, domain_id):
    from rclpy.node import Node
    from std_msgs.msg import String
    node = Node('k4_test_shm_owner', context=ros_context)
    node.create_publisher(String, '/k4_test_shm', 10)
    try:
        live = set(domain_shm_files(domain_id))
        assert live, 'a live participant on this domain maps shared memory'
        mine = {n for n in domain_shm_files(None) if _mapped_by_me(n)}
        clean_shm(domain_id)
        mapped = {n for n in live if n.startswith('fastrtps_port')
                  and _mapped_by_me(n)}
        assert mapped and mapped <= set(domain_shm_files(domain_id))
        assert mine and mine <= set(domain_shm_files(None))     # its port from 7000 up
    finally:
        node.destroy_node()


def _mapped_by_me(name: str) -> bool:
    with open('/proc/self/maps') as fh:
        return any(line.rstrip().endswith('/dev/shm/' + name) for line in fh)


def test_a_held_cleaner_lock_holds_other_cleanings_off_and_nests(tmp_path, domain_id):
    """While another process holds the cleaners off, a cleaning waits; inside, one runs."""
    import subprocess
    import sys
    code = ('import sys, time\n'
            'from k4_formation_msgs_py.isolation import cleaners_held\n'
            'with cleaners_held():\n'
            '    print("held", flush=True)\n'
            '    time.sleep(1.5)\n')
    holder = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        t0 = time.monotonic()
        clean_shm(domain_id)
        waited = time.monotonic() - t0
        assert waited > 0.8, waited               # it waited for the other holder
    finally:
        holder.wait(timeout=10)
    with cleaners_held():                          # this process's own: nested, no wait
        t0 = time.monotonic()
        clean_shm(domain_id)
        assert time.monotonic() - t0 < 0.8
