"""./run_formation.sh: five processes, summary JSON, clean stop, isolation between runs."""

import json
import os
import random
import signal
import subprocess
import time
import uuid

import numpy as np
import pytest
import yaml
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.model import simulate
from k4_testing import ROOT, paper_params, sim_stamps, stepping_run, wait_for

REQUIRED = ('converged', 'steps', 'sim_time', 'positions', 'virtual_z', 'distance_errors',
            'max_abs_distance_error', 'wall_time')


def tagged_processes(tag):
    """PIDs of live processes whose environment carries K4_TEST_TAG=tag."""
    found = []
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/environ', 'rb') as fh:
                if f'K4_TEST_TAG={tag}'.encode() in fh.read().split(b'\0'):
                    found.append(int(pid))
        except OSError:
            continue
    return found


def start(args, tag, set_up=False):
    """Start run_formation.sh; ``set_up``: with its set-up step, as outside the session."""
    env = {**os.environ, 'K4_TEST_TAG': tag}
    env.pop('ROS_DOMAIN_ID', None)         # the script claims its own private domain
    if set_up:
        env.pop('K4_READY', None)
    return subprocess.Popen(['./run_formation.sh', *args], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish(proc, timeout=120):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f'run_formation.sh did not finish in {timeout} s:\n{err[-3000:]}')
    return proc.returncode, out, err


def write_cfg(tmp_path, **overrides):
    path = tmp_path / f'cfg_{uuid.uuid4().hex[:6]}.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': paper_params(**overrides)}}))
    return str(path)


def centralised(**overrides):
    cfg = parse(paper_params(**overrides))
    return simulate(cfg.spec, cfg.sim.initial_positions, cfg.sim.initial_virtual_z,
                    cfg.sim.dt, cfg.sim.max_steps, cfg.sim.convergence_tolerance)


def test_default_run_converges_writes_summary_and_leaves_no_process(tmp_path):
    tag = uuid.uuid4().hex
    summary = tmp_path / 'summary.json'
    rc, out, err = finish(start(['--summary', str(summary)], tag))
    assert rc == 0, err[-3000:]
    s = json.loads(summary.read_text())
    assert all(k in s for k in REQUIRED)
    assert s['converged'] is True and s['max_abs_distance_error'] < 1e-3
    assert len(s['positions']) == 8 and len(s['distance_errors']) == 6
    ref = centralised()
    assert s['steps'] == ref.steps
    np.testing.assert_allclose(s['positions'], ref.positions.ravel(), atol=1e-6)
    assert 'CONVERGED' in err and 'step' in err
    assert wait_for(lambda: not tagged_processes(tag), 5.0), tagged_processes(tag)


@pytest.mark.slow
def test_two_concurrent_runs_do_not_interfere(tmp_path):
    """Both lockstep runs must equal their own centralised model: any cross-talk would mix
    commands of equal stamps between the runs.  The second runs inside the first
    (k4_testing.stepping_run): every one of its steps is taken while the first steps."""
    first = {'initial_positions': [1.0, 1.0, 3.0, -1.0, 0.0, 4.0, 2.0, 2.0]}
    cfg_a = write_cfg(tmp_path, control_law='gradient', convergence_tolerance=0.0,
                      max_steps=10_000_000, **first)
    cfg_b = write_cfg(tmp_path, control_law='virtual', convergence_tolerance=0.0,
                      max_steps=600)
    tag_a, tag_b = uuid.uuid4().hex, uuid.uuid4().hex
    env = {**os.environ, 'K4_TEST_TAG': tag_a}
    env.pop('ROS_DOMAIN_ID', None)
    with stepping_run(['--config', cfg_a, '--summary', str(tmp_path / 'a.json')],
                      tmp_path / 'a.err', env):
        rc, _, err_b = finish(start(['--config', cfg_b, '--summary', str(tmp_path / 'b.json')],
                                    tag_b), timeout=240)
        assert rc == 1, err_b[-3000:]              # tolerance 0: never 'converged'
    a, b = (json.loads((tmp_path / f'{n}.json').read_text()) for n in 'ab')
    assert a['note'] == 'interrupted by SIGTERM' and b['steps'] == 600
    for s, law, extra in ((a, 'gradient', first), (b, 'virtual', {})):
        ref = centralised(control_law=law, convergence_tolerance=0.0, max_steps=s['steps'],
                          **extra)
        np.testing.assert_allclose(s['positions'], ref.positions.ravel(), atol=1e-6)
    text_a = (tmp_path / 'a.err').read_text()
    domains = {[ln for ln in t.splitlines() if '[k4] domain' in ln][0].split()[2]
               for t in (text_a, err_b)}
    assert len(domains) == 2
    (a0, a1), (b0, b1) = sim_stamps(text_a), sim_stamps(err_b)
    assert a0 < b0 and b1 < a1 and a['steps'] > 600          # the second inside the first
    print(f"concurrent runs: the second's 600 steps inside the first's {a['steps']}")
    assert wait_for(lambda: not tagged_processes(tag_a) and not tagged_processes(tag_b), 5.0)


def _file_has(path, text):
    try:
        with open(path) as fh:
            return text in fh.read()
    except OSError:
        return False


#: When each signal is sent, and the readiness line it waits for (file, text).
MOMENTS = {
    'set-up': None,                                   # 0.05 s after the start
    'config check': ('err', '[k4] checking'),         # check_config is running
    'discovery': ('err', '[k4] domain'),              # nodes starting, step 0 not taken
    'run': ('sim', 'all agents up after'),            # the simulator's first step
}


@pytest.mark.parametrize('moment,signame', [
    ('set-up', 'SIGINT'), ('config check', 'SIGINT'), ('config check', 'SIGTERM'),
    ('discovery', 'SIGINT'), ('run', 'SIGINT'), ('run', 'SIGTERM')])
def test_a_signal_at_any_moment_ends_the_run_within_5_s(tmp_path, moment, signame):
    """Exit status 1, every process gone, the summary written once the run had begun."""
    tag = uuid.uuid4().hex
    summary, logs, err_path = tmp_path / 'summary.json', tmp_path / 'logs', tmp_path / 'err'
    cfg = write_cfg(tmp_path, convergence_tolerance=0.0, max_steps=10_000_000)
    env = {**os.environ, 'K4_TEST_TAG': tag}
    env.pop('ROS_DOMAIN_ID', None)
    env.pop('K4_READY', None)            # the set-up step runs, as outside the test session
    with open(err_path, 'w') as err:
        proc = subprocess.Popen(['./run_formation.sh', '--config', cfg, '--summary',
                                 str(summary), '--realtime', '--log-dir', str(logs)],
                                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        ready = MOMENTS[moment]
        if ready is None:
            time.sleep(0.05)
        else:
            path = err_path if ready[0] == 'err' else logs / 'simulator.log'
            assert wait_for(lambda: _file_has(path, ready[1]) or proc.poll() is not None,
                            90.0), f'never reached {moment}'
            assert proc.poll() is None, err_path.read_text()[-2000:]
        t0 = time.monotonic()
        proc.send_signal(getattr(signal, signame))
        rc = proc.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    text = err_path.read_text()
    assert rc == 1, text[-3000:]
    assert took <= 5.0, f'{took:.2f} s'
    assert wait_for(lambda: not tagged_processes(tag), 5.0), tagged_processes(tag)
    if moment == 'run':
        s = json.loads(summary.read_text())
        assert s['converged'] is False and s['note'] == f'interrupted by {signame}'.replace(
            'SIGINT', 'SIGTERM')   # the script stops the simulator with SIGTERM
    elif moment in ('set-up', 'config check'):
        assert 'interrupted before the run began' in text and not summary.exists()
        assert not (logs / 'simulator.log').exists()      # no node was started


def test_a_sigint_at_random_moments_of_the_start_is_never_lost(tmp_path):
    """bash 5.2 loses a trapped SIGINT that comes as it reaps a command substitution (measured:
    1 in 3 there; the script once went on running after an early SIGINT in about 120) and can
    fail on its trap mid-parse (exit 2): the script hands SIGINT on to a child shell as SIGTERM.

    From 0.05 s on, as the set-up case above: before bash has run the script's first lines a
    SIGINT ends it like any process (killed by the signal)."""
    rng = random.Random(7)
    cfg = write_cfg(tmp_path, convergence_tolerance=0.0, max_steps=10_000_000)
    for attempt in range(25):
        tag = uuid.uuid4().hex
        proc = start(['--config', cfg, '--realtime', '--no-trajectory', '--summary',
                      str(tmp_path / 'summary.json'), '--log-dir', str(tmp_path / f'logs{attempt}')],
                     tag, set_up=True)
        delay = rng.uniform(0.05, 0.4)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        rc, _, err = finish(proc, timeout=10)
        assert rc == 1, f'SIGINT after {delay:.3f} s: status {rc}\n{err[-2000:]}'
        assert wait_for(lambda: not tagged_processes(tag), 5.0), (delay, tagged_processes(tag))


def test_sigkill_of_the_script_stops_every_node_and_frees_the_domain(tmp_path):
    """The nodes notice their parent's death (PR_SET_PDEATHSIG) and exit within 5 s."""
    import fcntl
    tag = uuid.uuid4().hex
    logs, err_path = tmp_path / 'logs', tmp_path / 'err'
    cfg = write_cfg(tmp_path, convergence_tolerance=0.0, max_steps=10_000_000)
    env = {**os.environ, 'K4_TEST_TAG': tag}
    env.pop('ROS_DOMAIN_ID', None)
    with open(err_path, 'w') as err:
        proc = subprocess.Popen(['./run_formation.sh', '--config', cfg, '--realtime',
                                 '--log-dir', str(logs)], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=err)
    try:
        assert wait_for(lambda: _file_has(logs / 'simulator.log', 'all agents up after'),
                        90.0), err_path.read_text()[-2000:]
        nodes = [p for p in tagged_processes(tag) if p != proc.pid]
        assert len(nodes) >= 5
        proc.kill()
        proc.wait(timeout=10)
        assert wait_for(lambda: not tagged_processes(tag), 5.0), tagged_processes(tag)
    finally:
        if proc.poll() is None:
            proc.kill()
    domain = [ln for ln in err_path.read_text().splitlines() if '[k4] domain' in ln][0].split()[2]
    lock = os.path.join(os.environ.get('TMPDIR', '/tmp'), 'k4_formation_domains',
                        f'{domain.rstrip(",")}.lock')
    def free() -> bool:
        with open(lock, 'w') as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            fcntl.flock(fh, fcntl.LOCK_UN)
            return True

    # nobody holds the domain any more.  Bounded wait: an exiting process drops its memory
    # (and so its environment, which tagged_processes reads) before it closes its files, so
    # under load the lock can outlive the last visible process by a moment (seen once).
    assert wait_for(free, 5.0), f'domain lock {lock} still held'


def test_timeout_stops_the_run_with_status_1(tmp_path):
    tag = uuid.uuid4().hex
    summary = tmp_path / 'summary.json'
    # real time at 20 Hz: the nodes idle between ticks (lockstep would spin every core for 8 s)
    cfg = write_cfg(tmp_path, convergence_tolerance=0.0, max_steps=10_000_000, lockstep=False,
                    rate_hz=20.0)
    t0 = time.monotonic()
    rc, out, err = finish(start(['--config', cfg, '--summary', str(summary), '--timeout', '8'],
                                tag), timeout=60)
    assert rc == 1 and time.monotonic() - t0 < 30
    s = json.loads(summary.read_text())
    assert s['converged'] is False and 'wall_timeout' in s['note']
    assert wait_for(lambda: not tagged_processes(tag), 5.0)


def test_bad_arguments_exit_2():
    for args in (['--timeout', 'soon'], ['--bogus'], ['--config', '/nonexistent.yaml'],
                 ['--namespace', 'two words'], ['--namespace', '1lab'], ['--namespace']):
        rc, out, err = finish(start(args, uuid.uuid4().hex), timeout=60)
        assert rc == 2 and 'error' in err and 'Traceback' not in err
        assert len([ln for ln in err.splitlines() if 'error' in ln]) == 1, err


def test_centralized_mode_is_labelled_and_matches_the_distributed_steps(tmp_path):
    summary = tmp_path / 'c.json'
    rc, out, err = finish(start(['--centralized', '--summary', str(summary)], uuid.uuid4().hex))
    assert rc == 0 and '[centralised model of the core]' in out
    s = json.loads(summary.read_text())
    assert s['converged'] and s['steps'] == centralised().steps
    assert s['model'].startswith('centralised')


def test_the_session_flag_in_a_shell_without_the_workspace_sets_up_first(tmp_path):
    """K4_READY (run_tests.sh's: the set-up holds) where install/ is not sourced: the script
    sets up and runs, rather than dying on an executable it cannot find (exit 127)."""
    install = os.path.join(ROOT, 'install')
    env = {**os.environ, 'K4_READY': ROOT}
    for key in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH'):  # a system ROS stays
        env[key] = ':'.join(p for p in env.get(key, '').split(':')
                            if p and not p.startswith(install))
    summary = tmp_path / 'c.json'
    done = subprocess.run(['./run_formation.sh', '--centralized', '--summary', str(summary)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(summary.read_text())['steps'] == centralised().steps


def test_ros2run_resolves_executables_and_refuses_unknown_ones():
    from k4_testing import run_script
    ok = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', '--help'])
    assert ok.returncode == 0 and 'usage: check_config' in ok.stdout
    bad = run_script(['./ros2run.sh', 'k4_formation_agent', 'no_such_exe'])
    assert bad.returncode == 2 and "no executable 'no_such_exe'" in bad.stderr
    usage = run_script(['./ros2run.sh'])
    assert usage.returncode == 2 and 'usage' in usage.stderr


def test_a_sigkilled_agent_leaves_no_shared_memory_of_the_domain(tmp_path):
    """The script cleans its domain at the end: the killed agent's port lock files too."""
    from k4_formation_msgs_py.isolation import domain_shm_files
    tag = uuid.uuid4().hex
    logs = tmp_path / 'logs'
    cfg = write_cfg(tmp_path, convergence_tolerance=0.0, max_steps=10_000_000)
    proc = start(['--config', cfg, '--realtime', '--log-dir', str(logs), '--timeout', '60'],
                 tag)
    try:
        assert wait_for(lambda: _file_has(logs / 'simulator.log', 'all agents up after'),
                        90.0)
        agents = [p for p in tagged_processes(tag) if _cmdline_has(p, '__ns:=/agent_2')]
        assert len(agents) == 1
        os.kill(agents[0], signal.SIGKILL)           # the script sees it die and ends the run
        code, _, err = finish(proc, timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 1 and 'agent 2 exited' in err
    domain = int([ln for ln in err.splitlines() if '[k4] domain' in ln][0].split()[2]
                 .rstrip(','))
    assert domain_shm_files(domain) == [], domain_shm_files(domain)


def _cmdline_has(pid, text):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as fh:
            return text.encode() in fh.read()
    except OSError:
        return False


def test_run_tests_refuses_a_bad_worker_count_in_one_line():
    from k4_testing import run_script
    for bad in ('abc', '-1', '2.5'):
        r = run_script(['./run_tests.sh', '--co', '-q'], env={'K4_TEST_WORKERS': bad})
        assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr[-2000:]
        errors = [ln for ln in r.stderr.splitlines() if 'error' in ln]
        assert errors == [f'[k4] error: K4_TEST_WORKERS={bad}: a number of workers '
                          '(0: one process)'], r.stderr[-2000:]
