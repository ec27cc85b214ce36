"""analyze (rates, prediction, recommendation), basin_study (classification), pictures."""

import json

import numpy as np
import pytest
from k4_formation_agent.core.analysis import predicted_steps, recommend
from k4_formation_agent.core.basin import CONVERGED, INCORRECT, UNSETTLED, classify
from k4_formation_agent.core.checks import load
from k4_formation_agent.core.spec import FormationSpec
from k4_formation_agent.core.geometry import distance_errors, pairwise_squared_distances
from k4_formation_agent.core.laws import ControlLaw
from k4_formation_agent.core.linearization import linearize
from k4_formation_agent.core.model import simulate
from k4_testing import PAPER_D2, PAPER_YAML, run_script

THIN = pairwise_squared_distances(np.array([[0, 0], [4, 0], [2, 0.3], [1, -0.2]]))
P0 = load(PAPER_YAML).sim.initial_positions


def steps_at_tolerances(spec, p0, margin, tols):
    """The steps to each of ``tols`` at ``margin`` = dt * gain * lambda_max, from one run to the
    smallest: a run stops at the first step whose max |error| is within its tolerance, and a
    run to a smaller one passes through the same steps (checked: the smallest's own)."""
    dt = margin / (spec.gain * linearize(spec).lambda_max)
    res = simulate(spec, p0, spec.alpha, dt, 2_000_000, min(tols), record=True)
    assert res.converged
    err = np.max(np.abs(distance_errors(res.trajectory[:, :8].reshape(-1, 4, 2), spec.d2)),
                 axis=1)
    steps = [int(np.argmax(err <= tol)) for tol in tols]
    assert steps[int(np.argmin(tols))] == res.steps
    return steps


def test_analyze_reports_the_documented_figures(tmp_path):
    out = tmp_path / 'a.json'
    proc = run_script(['./ros2run.sh', 'k4_formation_sim', 'analyze', '--config', PAPER_YAML,
                       '--json', str(out)], timeout=120)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    for key in ('lambda_min', 'lambda_max'):
        assert res['gradient'][key] > 0 and res['virtual'][key] > 0
    assert res['gradient']['kappa'] == pytest.approx(4.89, rel=0.01)
    assert res['virtual']['kappa'] == pytest.approx(99.1, rel=0.01)
    rec = res['recommended']
    assert rec['virtual_agent'] in (1, 2, 3, 4) and rec['alpha'] > 0
    assert rec['kappa'] < res['virtual']['kappa']
    assert 'recommended: virtual_agent' in proc.stdout


@pytest.mark.parametrize('law', [ControlLaw.GRADIENT, ControlLaw.VIRTUAL])
def test_predicted_steps_match_simulation_within_a_factor_of_two(law):
    spec = FormationSpec(PAPER_D2, law=law)
    lin = linearize(spec)
    e0 = float(np.max(np.abs(distance_errors(P0, PAPER_D2))))
    for dt in (0.002, 0.005, 0.01):
        pred = predicted_steps(lin, dt * spec.gain, e0, 1e-6)
        sim = simulate(spec, P0, spec.alpha, dt, 1_000_000, 1e-6)
        assert sim.converged
        assert 0.5 <= pred / sim.steps <= 2.0, (dt, pred, sim.steps)


@pytest.mark.slow
@pytest.mark.parametrize('d2', [PAPER_D2, THIN], ids=['paper', 'thin'])
def test_recommended_settings_settle_in_fewer_steps_at_the_same_margin(d2):
    paper = FormationSpec(d2)                       # alpha 1, agent 4
    rec = recommend(paper)
    best = FormationSpec(d2, alpha=rec.alpha, virtual_agent=rec.virtual_agent)
    assert rec.kappa < linearize(paper).kappa
    p0 = P0 * np.sqrt(np.mean(d2) / np.mean(PAPER_D2))
    tols = (1e-3, 1e-6, 1e-8)
    paper_steps = steps_at_tolerances(paper, p0, 1.0, tols)
    best_steps = steps_at_tolerances(best, p0, 1.0, tols)
    for tol, n_paper, n_best in zip(tols[:2], paper_steps, best_steps):
        assert n_best < n_paper, (tol, n_best, n_paper)
    # and the linear prediction of the speed-up is borne out within a factor of two
    n_paper, n_best = paper_steps[2], best_steps[2]
    predicted = linearize(paper).kappa / rec.kappa
    assert 0.5 <= (n_paper / n_best) / predicted <= 2.0


def test_per_agent_gains_keep_the_target_stable_and_settle_faster():
    from k4_formation_agent.core.analysis import MIN_GAIN_RATIO, recommend_gains, with_gains
    base = FormationSpec(PAPER_D2)
    rec = recommend_gains(base)
    tuned = with_gains(base, [*rec.agent_gains, rec.virtual_gain])
    g = np.array([*rec.agent_gains, rec.virtual_gain])
    assert g.max() == pytest.approx(1.0) and g.min() >= MIN_GAIN_RATIO - 1e-12
    lin = linearize(tuned)
    assert np.all(np.abs(lin.eigenvalues[:3]) < 1e-9) and lin.lambda_min > 0   # same inertia
    assert rec.kappa < linearize(base).kappa / 3
    (n_base,) = steps_at_tolerances(base, P0, 1.0, (1e-6,))
    (n_tuned,) = steps_at_tolerances(tuned, P0, 1.0, (1e-6,))
    assert n_tuned < n_base / 2, (n_tuned, n_base)
    # the basin is unchanged too: every sample still converges
    rng = np.random.default_rng(5)
    res = classify(tuned, rng.uniform(-6, 6, (500, 4, 2)), np.ones(500), 1e-3)
    assert res.fraction(CONVERGED) == 1.0


def test_basin_virtual_law_converges_everywhere_on_paper_example():
    spec = FormationSpec(PAPER_D2)
    rng = np.random.default_rng(3)
    p0 = rng.uniform(-6, 6, (2000, 4, 2))
    res = classify(spec, p0, np.full(2000, 1.0), 1e-3)
    assert res.fraction(CONVERGED) == 1.0
    assert np.all(np.isfinite(res.settling_time))


@pytest.mark.parametrize('law', [ControlLaw.GRADIENT, ControlLaw.VIRTUAL])
def test_sample_resting_on_a_saddle_is_unsettled_not_incorrect(law):
    # all agents at one point: an exact equilibrium (zero gradient) that is unstable
    spec = FormationSpec(PAPER_D2, law=law)
    p0 = np.zeros((3, 4, 2))
    p0[1] = P0                     # two ordinary samples beside it
    p0[2] = P0[::-1]
    res = classify(spec, p0, np.full(3, 1.0), 1e-3, max_extensions=1)
    assert res.outcome[0] == UNSETTLED
    assert list(res.outcome[1:]) == [CONVERGED, CONVERGED]
    assert res.extensions == 1      # the horizon was extended before giving up


def test_true_local_minimum_is_classified_incorrect_with_its_inertia():
    # a regular tetrahedron's distances cannot be met in the plane: every planar critical
    # point is 'incorrect', and the flow ends in genuine local minima of the potential
    spec = FormationSpec(np.ones(6), law=ControlLaw.GRADIENT)
    rng = np.random.default_rng(0)
    p0 = rng.uniform(-1, 1, (200, 4, 2))
    res = classify(spec, p0, np.ones(200), 1e-3, horizon_steps=4000)
    assert res.fraction(INCORRECT) > 0.9 and res.fraction(CONVERGED) == 0.0
    assert res.equilibria and sum(e.count for e in res.equilibria) == np.sum(
        res.outcome == INCORRECT)
    for e in res.equilibria:
        assert e.inertia[0] == 0 and e.inertia[1] >= 3 and e.potential > 0


def test_basin_study_cli_json_and_picture(tmp_path):
    out, png = tmp_path / 'b.json', tmp_path / 'b.png'
    proc = run_script(['./ros2run.sh', 'k4_formation_sim', 'basin_study', '--config',
                       PAPER_YAML, '--law', 'both', '--samples', '300', '--seed', '1',
                       '--json', str(out), '--plot', str(png), '--slice', '12'], timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    for law in ('virtual', 'gradient'):
        r = res[law]
        for k in ('converged_fraction', 'incorrect_fraction', 'unsettled_fraction',
                  'median_settling_time', 'incorrect_equilibria'):
            assert k in r
        assert r['converged_fraction'] + r['incorrect_fraction'] + r['unsettled_fraction'] \
            == pytest.approx(1.0)
    assert res['virtual']['converged_fraction'] == 1.0
    assert '100.00%' in proc.stdout                       # the table
    assert 'virtual' not in proc.stderr                   # no progress bar: not a terminal
    assert_png_not_blank(png)


def test_basin_study_draws_its_progress_on_a_terminal():
    from k4_testing import run_in_pty
    out = run_in_pty(['./ros2run.sh', 'k4_formation_sim', 'basin_study', '--config',
                      PAPER_YAML, '--law', 'virtual', '--samples', '50'], timeout=120)
    assert '  virtual 100%|' in out and '100.00%' in out          # tqdm's bar, then the table


def test_basin_study_rejects_bad_arguments():
    proc = run_script(['./ros2run.sh', 'k4_formation_sim', 'basin_study', '--config',
                       PAPER_YAML, '--samples', '0'], timeout=60)
    assert proc.returncode == 2 and 'samples' in proc.stderr and 'Traceback' not in proc.stderr


def assert_png_not_blank(path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.image as mpimg
    img = mpimg.imread(str(path))
    assert img.shape[0] >= 300 and img.shape[1] >= 600
    assert float(np.std(img[..., :3])) > 0.05            # not a blank canvas
    assert len(np.unique(np.round(img[..., :3].reshape(-1, 3), 2), axis=0)) > 20


def test_run_formation_writes_trajectory_and_plot(tmp_path):
    traj, png, summary = tmp_path / 't.csv', tmp_path / 'run.png', tmp_path / 's.json'
    proc = run_script(['./run_formation.sh', '--summary', str(summary), '--trajectory',
                       str(traj), '--plot', str(png)], timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = np.loadtxt(traj, delimiter=',', skiprows=1)
    s = json.loads(summary.read_text())
    assert rows.shape == (s['steps'] + 1, 22)
    np.testing.assert_allclose(rows[-1, 2:10], s['positions'], atol=1e-8)
    assert_png_not_blank(png)


def test_trajectory_recording_csv_and_npz_round_trip(tmp_path):
    from k4_formation_sim.recording import COLUMNS, Trajectory, read_csv
    traj = Trajectory()
    rng = np.random.default_rng(0)
    rows = []
    for k in range(5):
        p, z, e = rng.normal(size=(4, 2)), float(rng.normal()), rng.normal(size=6)
        th = rng.normal(size=4)
        traj.append(k, 0.01 * k, p, z, e, th, float(k >= 3))
        rows.append(np.concatenate([[k, 0.01 * k], p.ravel(), [z], e, th, [float(k >= 3)]]))
    traj.write(str(tmp_path / 't.csv'))
    traj.write(str(tmp_path / 't.npz'))
    np.testing.assert_allclose(read_csv(str(tmp_path / 't.csv')), rows, rtol=1e-9)
    npz = np.load(tmp_path / 't.npz')
    assert list(npz['columns']) == list(COLUMNS)
    np.testing.assert_array_equal(npz['data'], np.array(rows))
    # streamed as the rows come (what a simulator node does: nothing kept in memory)
    for name in ('s.csv', 's.npz'):
        stream = Trajectory(str(tmp_path / name), keep=False)
        for k, row in enumerate(rows):
            stream.append(k, row[1], row[2:10], row[10], row[11:17], row[17:21], row[21])
        assert len(stream) == 5 and not stream._rows
        with pytest.raises(ValueError, match='keep=False'):
            stream.array()
        stream.close()
    assert (tmp_path / 's.csv').read_text() == (tmp_path / 't.csv').read_text()
    np.testing.assert_array_equal(np.load(tmp_path / 's.npz')['data'], np.array(rows))
    assert not (tmp_path / 's.npz.part').exists()


def test_tick_schedule_percentiles_and_minutes_with_bounded_memory():
    from k4_formation_sim.loop import TickSchedule
    sched = TickSchedule(100.0)
    rng = np.random.default_rng(1)
    late = np.abs(rng.normal(0.0, 2e-3, size=30000))     # five minutes at 100 Hz
    late[-6000:] += 4e-3                                  # the last minute is later
    for k, x in enumerate(late):
        sched.tick(k * 0.01 + x)
    out = sched.summary(300.0)
    lateness = late - late[0]
    assert abs(out['tick_lateness_p50_ms'] - np.percentile(lateness, 50) * 1e3) < 0.011
    assert abs(out['tick_lateness_p99_ms'] - np.percentile(lateness, 99) * 1e3) < 0.011
    assert out['tick_lateness_first_minute_p99_ms'] == pytest.approx(
        np.percentile(lateness[:6000], 99) * 1e3)
    assert out['tick_lateness_last_minute_p99_ms'] == pytest.approx(
        np.percentile(lateness[-6000:], 99) * 1e3)
    assert out['tick_lateness_last_minute_p99_ms'] > out['tick_lateness_first_minute_p99_ms']
    assert len(sched._first) == 6000 and len(sched._recent) <= 6001   # bounded


def test_tick_schedule_resident_memory_stays_flat_as_lateness_grows():
    """The 30-minute soak's last +0.5 MB: histogram pages touched as the lateness grew."""
    from k4_formation_sim.loop import TickSchedule

    def rss_mb():
        with open('/proc/self/status') as fh:
            return next(int(ln.split()[1]) for ln in fh if ln.startswith('VmRSS')) / 1024

    sched = TickSchedule(100.0)
    now = 0.0
    for _ in range(12000):                       # two minutes: the first minute's list is full
        now += 0.01
        sched.tick(now)
    before = rss_mb()
    for _ in range(60000):                       # ten more, each tick later: 0 -> 600 ms late
        now += 0.01 + 1e-5
        sched.tick(now)
    assert sched.last > 0.59
    assert rss_mb() - before < 0.25              # was 0.45 MB with a calloc'ed histogram
