"""Sweeps at scale: one sweep file, on one core, on local workers, on a cluster.

Small sweeps (seconds each): the same table serially, on a LocalCluster and through
``sweep_scheduler`` / ``sweep_worker``; resumed after a kill without recomputing; a worker
killed mid-sweep has its task rerun; run cells; the refusals.
"""

import csv
import os
import signal
import socket
import subprocess
import threading
import time
import warnings

import pytest
import yaml
from k4_testing import executable, PAPER_YAML, run_script, wait_for

SKIP = {'wall_time', 'version'}


def _sweep_file(folder, name='sweep.yaml', **over):
    body = {'base': PAPER_YAML, 'shapes': {'random': 2, 'seed': 3}, 'samples': 24, 'chunk': 8,
            'seed': 1, 'axes': {'virtual_agent': ['recommended'], 'alpha': ['recommended'],
                                'control_law': ['virtual', 'gradient'],
                                'safety_distance': [0.0, '0.5 x d_min']}}
    body.update(over)
    path = os.path.join(str(folder), name)
    with open(path, 'w') as fh:
        yaml.safe_dump(body, fh)
    return path


def _rows(path, sweep_path=None):
    """The table at ``path`` (CSV or Parquet) by cell key; axis values as the cells spell them."""
    from k4_formation_sim.sweepfile import _text, load_sweep
    from k4_formation_sim.sweeptable import _typed, columns, Table
    sweep = load_sweep(sweep_path or os.path.join(os.path.dirname(str(path)), 'sweep.yaml'))
    table = Table(str(path), columns(sweep.axes, sweep.kind, sweep.fixed_step), sweep.axes)
    return {key: {k: (_text(_typed(v)) if k in sweep.axes else _typed(v) if isinstance(v, str)
                      else v) for k, v in r.items() if k not in SKIP}
            for key, r in table.rows.items()}


def _sweep(args, timeout=240):
    return run_script(['./ros2run.sh', 'k4_formation_sim', 'sweep', *args], timeout=timeout)


@pytest.mark.slow
def test_the_same_table_serially_and_on_local_workers(tmp_path):
    sweep = _sweep_file(tmp_path)
    one = _sweep([sweep, '--out', str(tmp_path / 'serial.csv'), '--workers', '1'])
    many = _sweep([sweep, '--out', str(tmp_path / 'local.csv'), '--workers', '2'])
    assert one.returncode == 0 and many.returncode == 0, one.stderr[-2000:] + many.stderr[-2000:]
    a, b = _rows(tmp_path / 'serial.csv'), _rows(tmp_path / 'local.csv')
    assert len(a) == 8 and a == b
    for r in a.values():
        assert r['samples'] == 24 and r['kind'] == 'basin'
        assert r['converged_low'] <= r['converged_fraction'] <= r['converged_high']
        total = sum(r[f'{n}_fraction'] for n in ('converged', 'incorrect', 'unsettled',
                                                 'deadlock', 'diverged'))
        assert total == pytest.approx(1.0)
    assert 'sweep: 8 of 8 cells' in one.stdout
    assert not os.path.exists(tmp_path / 'serial.csv.journal.jsonl')   # complete: removed


@pytest.mark.slow
def test_a_killed_sweep_resumes_without_recomputing(tmp_path, monkeypatch):
    """SIGKILLed after some tasks: the rerun computes only what the table and journal lack
    (a task at most is lost per worker), and the table is the uninterrupted one."""
    sweep = _sweep_file(tmp_path, samples=24, chunk=4)
    out = tmp_path / 'table.csv'
    journal = f'{out}.journal.jsonl'
    proc = subprocess.Popen([executable('k4_formation_sim', 'sweep'), sweep, '--out', str(out),
                             '--workers', '1'], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: os.path.exists(journal)
                        and sum(1 for _ in open(journal)) >= 9, 120)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    finished = sum(1 for line in open(journal) if line.endswith('\n'))   # whole lines
    from k4_formation_sim import sweep as sweep_mod
    from k4_formation_sim.sweepfile import load_sweep
    ran = []
    real = sweep_mod.run_task

    def counting(task):
        ran.append(task)
        return real(task)

    monkeypatch.setattr(sweep_mod, 'run_task', counting)
    said = []
    done, total, failures = sweep_mod.run_sweep(load_sweep(sweep), str(out), 1, None, said.append)
    assert (done, total, failures) == (8, 8, [])
    assert len(ran) == 8 * 6 - finished                 # 6 tasks a cell, none run twice
    assert any('resuming' in s for s in said)
    fresh = _sweep([sweep, '--out', str(tmp_path / 'fresh.csv'), '--workers', '1'])
    assert fresh.returncode == 0
    assert _rows(out) == _rows(tmp_path / 'fresh.csv')


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_has_its_task_rerun(tmp_path):
    """A LocalCluster of two workers; one is SIGKILLed once results come in: Dask reruns its
    task elsewhere (the nanny restarts the worker) and the table is the serial one."""
    from distributed import Client, LocalCluster
    from k4_formation_sim.sweep import NO_DASHBOARD, run_sweep
    from k4_formation_sim.sweepfile import load_sweep
    sweep = _sweep_file(tmp_path, samples=24, chunk=4)
    out = tmp_path / 'table.csv'
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      **NO_DASHBOARD) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)
        result = {}
        thread = threading.Thread(target=lambda: result.update(
            r=run_sweep(load_sweep(sweep), str(out), 1, cluster.scheduler_address,
                        lambda s: None)))
        thread.start()
        journal = f'{out}.journal.jsonl'
        assert wait_for(lambda: os.path.exists(journal) and sum(1 for _ in open(journal)) >= 2,
                        120)
        os.kill(next(iter(pids.values())), signal.SIGKILL)
        thread.join(timeout=200)
        assert not thread.is_alive()
    assert result['r'] == (8, 8, [])
    serial = _sweep([sweep, '--out', str(tmp_path / 'serial.csv'), '--workers', '1'])
    assert serial.returncode == 0
    assert _rows(out) == _rows(tmp_path / 'serial.csv')


def test_an_embedded_cluster_serves_http_on_a_free_port_and_warns_nothing():
    """The embedded LocalCluster's scheduler always serves HTTP: on a free loopback port, so
    a cluster already on Dask's 8787 (another sweep, held here) neither moves it nor warns."""
    from distributed import LocalCluster
    from k4_formation_sim.sweep import NO_DASHBOARD
    with socket.socket() as held, warnings.catch_warnings(record=True) as said:
        warnings.simplefilter('always')
        try:
            held.bind(('127.0.0.1', 8787))
            held.listen()
        except OSError:
            pass                          # another process holds it: the same case
        with LocalCluster(n_workers=0, processes=False, **NO_DASHBOARD) as cluster:
            port = cluster.scheduler.http_server.port
    assert port not in (0, 8787)
    assert not [w for w in said if 'already in use' in str(w.message)], said


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_scheduler_and_two_workers_started_by_hand_give_the_same_table(tmp_path):
    port = _free_port()
    address = f'tcp://127.0.0.1:{port}'
    env = {**os.environ, 'PYTHONUNBUFFERED': '1'}
    procs = []
    try:
        sched = subprocess.Popen([executable('k4_formation_sim', 'sweep_scheduler'), '--port',
                                  str(port), '--host', '127.0.0.1'], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(sched)
        lines = [sched.stdout.readline() for _ in range(1)]
        while 'listening at' not in lines[-1] and len(lines) < 20 and lines[-1]:
            lines.append(sched.stdout.readline())
        assert 'listening at' in lines[-1], lines
        for _ in range(2):
            procs.append(subprocess.Popen([executable('k4_formation_sim', 'sweep_worker'),
                                           address], env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        sweep = _sweep_file(tmp_path)
        remote = _sweep([sweep, '--out', str(tmp_path / 'cluster.parquet'), '--scheduler',
                         address])
        assert remote.returncode == 0, remote.stderr[-2000:]
        serial = _sweep([sweep, '--out', str(tmp_path / 'serial.csv'), '--workers', '1'])
        assert serial.returncode == 0
        assert _rows(tmp_path / 'cluster.parquet') == _rows(tmp_path / 'serial.csv')
    finally:
        for p in procs[::-1]:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def test_cases_cross_the_axes_and_a_key_left_out_keeps_the_base(tmp_path):
    sweep = _sweep_file(tmp_path, shapes='config', samples=8, chunk=8,
                        axes={'control_law': ['virtual', 'gradient']},
                        cases=[{'safety_distance': 0}, {'safety_distance': '0.25 x d_min',
                                                        'deadlock_escape': 'none'}])
    out = tmp_path / 'cases.csv'
    proc = _sweep([sweep, '--out', str(out), '--workers', '1'])
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(out, newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert [(r['control_law'], r['safety_distance'], r['deadlock_escape']) for r in rows] == [
        ('virtual', '0', ''), ('virtual', '0.25 x d_min', 'none'),
        ('gradient', '0', ''), ('gradient', '0.25 x d_min', 'none')]
    again = _sweep([sweep, '--out', str(out), '--workers', '1'])       # all there: resumed
    assert again.returncode == 0 and 'sweep: 4 of 4 cells' in again.stdout


def test_run_cells_give_the_time_against_the_lower_bound_and_a_plot(tmp_path):
    sweep = _sweep_file(tmp_path, kind='runs', shapes='config', samples=4, chunk=2,
                        axes={'max_speed': [0.5], 'control_law': ['virtual', 'gradient'],
                              'safety_distance': ['0.25 x d_min']})
    png = tmp_path / 'runs.png'
    proc = _sweep([sweep, '--out', str(tmp_path / 'runs.csv'), '--workers', '1', '--plot',
                   str(png), '--x', 'control_law', '--value', 't_over_t_opt_median'])
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = _rows(tmp_path / 'runs.csv')
    assert len(rows) == 2
    for r in rows.values():
        assert r['kind'] == 'runs' and r['converged_fraction'] == 1.0
        assert 1.0 <= r['t_over_t_opt_median'] <= r['t_over_t_opt_p90'] <= r['t_over_t_opt_max']
        assert r['contact_runs'] == 0 and r['min_separation'] >= 0.25 * 5 ** 0.5 * (1 - 1e-9)
    assert os.path.getsize(png) > 10_000


def test_fixed_step_basin_cells_time_the_robots_loop_against_t_opt(tmp_path):
    from k4_formation_agent.core.analysis import recommend_gains
    from k4_formation_agent.core.checks import parse
    from k4_formation_agent.core.laws import ControlLaw
    from k4_formation_agent.core.linearization import linearize
    from k4_formation_sim.sweepfile import load_sweep
    sweep = _sweep_file(tmp_path, shapes='config', samples=8, chunk=8, fixed_step=True,
                        t_opt_limit=20, axes={'control_law': ['gradient', 'lifted'],
                                              'safety_distance': ['0.25 x d_min']},
                        cases=[{'max_speed': 0.5, 'gain': 'margin 1'},
                               {'max_speed': 0.5, 'agent_gains': 'recommended',
                                'gain': 'margin 1.5'},
                               {'kinematics': 'unicycle', 'max_speed': 0.22,
                                'max_turn_rate': 2.8, 'hand_offset': 0.05,
                                'gain': 'margin 1'}])
    # the relative forms: the gain at dt x gain x lambda_max = M for the cell's law and gains, and
    # analyze's per-agent gains for the gradient law the cell ends in
    cells = load_sweep(sweep).cells
    assert len(cells) == 6
    for cell in cells:
        spec = parse(cell.params, positions_required=False).spec
        laws = ((ControlLaw.GRADIENT,) if spec.law is ControlLaw.GRADIENT   # and the phases
                else (ControlLaw.VIRTUAL, ControlLaw.GRADIENT))             # it switches to
        lam = max(linearize(spec.with_law(law)).lambda_max for law in laws)
        margin = 1.5 if dict(cell.values).get('agent_gains') == 'recommended' else 1.0
        assert spec.gain * 0.01 * lam == pytest.approx(margin, rel=1e-9)
    gains = parse(cells[1].params, positions_required=False).spec
    rec = recommend_gains(gains.with_law(ControlLaw.GRADIENT)).agent_gains
    assert list(gains.agent_gains) == pytest.approx(list(rec)) and min(rec) < 1.0
    proc = _sweep([sweep, '--out', str(tmp_path / 'fixed.csv'), '--workers', '1'])
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = _rows(tmp_path / 'fixed.csv')
    assert len(rows) == 6
    for r in rows.values():
        assert r['converged_fraction'] == 1.0 and r['kind'] == 'basin'
        assert 1.0 <= r['t_over_t_opt_median'] <= r['t_over_t_opt_p90'] \
            <= r['t_over_t_opt_max'] < 20.0
        # the unicycles' hand points too (the kernel starts from them, not from the centres)
        assert r['min_separation'] >= 0.25 * r['d_min'] * (1 - 1e-9), r


@pytest.mark.parametrize('change,fragment', [
    ({'samples_per_cell': 5}, 'samples_per_cell: unknown key'),
    ({'axes': {'summary_file': ['a.json']}}, 'summary_file: not a scenario key'),
    ({'axes': {'gain': []}}, 'gain: expected a non-empty list'),
    ({'axes': {'safety_distance': ['2 x d_min']}}, 'cell 0 (shape random 1, '
                                                   'safety_distance=2 x d_min): safety_distance'),
    ({'kind': 'movie'}, "kind: expected 'basin' or 'runs'"),
    ({'axes': {'gain': ['margin 2.5']}}, "gain: 'margin 2.5': the margin M"),
    ({'t_opt_limit': -1}, 't_opt_limit: must be > 0, got -1'),
    ({'fixed_step': True, 't_opt_limit': 20}, 'fixed_step: the robots\' own discrete loop'),
    ({'fixed_step': 'yes'}, "fixed_step: expected true or false, got 'yes'"),
    ({'axes': {'desired_squared_distances': [[1, 1, 1, 1, 1, 1]]}}, 'the distances are the '
                                                                     'shapes'),
])
def test_bad_sweep_files_are_one_line_and_exit_2(tmp_path, change, fragment):
    sweep = _sweep_file(tmp_path, **change)
    out = tmp_path / 't.csv'
    proc = _sweep([sweep, '--out', str(out)])
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2 and len(lines) == 1 and fragment in lines[0], proc.stderr
    assert not out.exists()                             # nothing ran


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line_within_a_bounded_wait(tmp_path):
    sweep = _sweep_file(tmp_path)
    t0 = time.monotonic()
    proc = _sweep([sweep, '--out', str(tmp_path / 't.csv'), '--scheduler',
                   f'tcp://127.0.0.1:{_free_port()}'], timeout=90)
    lines = [ln for ln in proc.stderr.splitlines()
             if not ln.startswith('[k4]') and 'cells checked' not in ln]   # progress
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert 'no Dask scheduler answered within 10 s' in lines[0] and 'tcp://127.0.0.1' in lines[0]
    assert time.monotonic() - t0 < 60
