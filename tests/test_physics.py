"""The MuJoCo world: lockstep equals the emulation, contacts, convergence, the gap, bad input."""

import math
import os

import numpy as np
import pytest
from k4_formation_agent.core.checks import parse
from k4_formation_agent.core.rosyaml import load_yaml
from k4_testing import PAPER_D2, ROOT, run_script, run_system

os.environ.setdefault('MUJOCO_GL', 'egl')       # offscreen: MuJoCo picks GL when imported
mujoco = pytest.importorskip('mujoco')
from k4_formation_sim.emulation import emulate            # noqa: E402  (needs mujoco)
from k4_formation_sim.mujoco_world import MujocoWorld      # noqa: E402
from k4_formation_sim.worlds import make_world             # noqa: E402

MUJOCO_YAML = os.path.join(ROOT, 'config', 'paper_example_mujoco.yaml')


def _params(**overrides):
    params = load_yaml(MUJOCO_YAML)
    params.update(overrides)
    return params


def test_lockstep_on_mujoco_equals_the_agents_emulation(ros_context):
    """MuJoCo is deterministic: the five nodes in lockstep are the emulation, step by step."""
    params = _params(max_steps=250)
    cfg = parse(params)
    ref, rows = emulate(cfg, make_world(cfg))
    run = run_system(ros_context, params, timeout=120)
    assert run.trajectory.shape == rows.shape
    np.testing.assert_allclose(run.trajectory[:, 2:11], rows[:, 2:11], atol=1e-9, rtol=0)
    np.testing.assert_allclose(run.trajectory[:, 17:21], rows[:, 17:21], atol=1e-9, rtol=0)
    assert run.summary['world'] == 'mujoco' and run.summary['contacts'] == []
    assert run.summary['physics_steps'] == 250 * 5


def test_the_paper_example_converges_on_four_simulated_robots():
    cfg = parse(load_yaml(MUJOCO_YAML))
    summary, rows = emulate(cfg, make_world(cfg))
    assert summary['converged'], summary['note']
    assert summary['max_abs_distance_error'] <= cfg.sim.convergence_tolerance
    assert summary['contacts'] == [] and summary['min_robot_separation'] > 2 * 0.105
    # the robots really moved through the physics: their paths differ from the ideal ones
    kin = parse({**load_yaml(MUJOCO_YAML), 'world': 'kinematic'})
    assert not np.allclose(rows[-1, 2:10], kin.sim.initial_positions.ravel(), atol=0.1)


def test_two_robots_driven_into_each_other_make_a_contact_that_is_reported():
    cfg = parse(_params(safety_distance=0.0,
                        initial_positions=[0.0, 0.0, 0.6, 0.0, 5.0, 5.0, 5.0, 8.0],
                        headings=[0.0, math.pi, 0.0, 0.0]))
    world = make_world(cfg)
    for _ in range(300):                          # robots 1 and 2 drive straight at each other
        world.step(np.array([[0.2, 0.0], [0.2, 0.0], [0.0, 0.0], [0.0, 0.0]]), 0.01)
    s = world.summary()
    assert [c['pair'] for c in s['contacts']] == [[1, 2]]
    first = s['contacts'][0]
    # they start 0.6 m apart (0.39 m between the bodies), closing at up to 0.4 m/s
    assert 80 <= first['first_step'] <= 200
    assert 0.0 < first['deepest_penetration'] < 0.05
    from k4_formation_agent.core.report import safety_lines
    lines = safety_lines({'converged': True, 'contacts': s['contacts'], 'safety_distance': 0})
    assert 'converged, but with contacts' in lines[0] and '1-2' in lines[0]


def test_contacts_are_only_looked_for_near_another_robot_and_none_is_missed(monkeypatch):
    """The gate skips reading MuJoCo's contacts far from other robots: the record is the same."""
    from k4_formation_sim.mujoco_world import MujocoWorld
    cfg = parse(_params(safety_distance=0.0,
                        initial_positions=[-0.7, 0.05, 0.7, -0.05, 0.0, -0.6, 0.1, 0.6],
                        headings=[0.0, math.pi, math.pi / 2, -math.pi / 2]))
    # four robots driven at the middle, turning a little, then back
    commands = np.array([[0.22, 0.05], [0.22, -0.05], [0.2, 0.1], [0.15, -0.1]])

    def run():
        world = make_world(cfg)
        gated = 0
        for k in range(500):
            gated += not world._may_touch(0.01)
            world.step(commands * (1.0 if k < 400 else -1.0), 0.01)
        return world.summary(), gated

    gated_summary, skipped = run()
    monkeypatch.setattr(MujocoWorld, '_may_touch', lambda self, dt: True)
    full_summary, _ = run()
    assert len(full_summary['contacts']) >= 2            # they did collide, more than once
    assert gated_summary['contacts'] == full_summary['contacts']
    assert 50 < skipped < 500                            # the gate did skip periods


def test_a_command_becomes_clipped_wheel_setpoints():
    cfg = parse(_params())
    world = make_world(cfg)
    w = world.wheel_setpoints(np.array([[0.2, 0.0], [0.0, 1.0], [0.22, 2.84], [-0.1, 0.0]]))
    np.testing.assert_allclose(w[0], [0.2 / 0.033] * 2)
    np.testing.assert_allclose(w[1], [-0.08 / 0.033, 0.08 / 0.033])
    assert w[2, 1] == 6.9 and w[2, 0] == pytest.approx((0.22 - 2.84 * 0.08) / 0.033)   # clipped
    np.testing.assert_allclose(w[3], [-0.1 / 0.033] * 2)


def _hand_paths(cfg, world, commands):
    out = []
    for c in commands:
        world.step(c, cfg.sim.dt)
        out.append(world.p.copy())
    return np.array(out)


def test_a_stiff_light_robot_follows_the_kinematic_model_closely():
    """Same start and commands: the hand points' paths differ little for a stiff, light robot."""
    from k4_formation_agent.core.world import World
    params = _params(wheel_gain=1.0, max_wheel_torque=0.1, robot_mass=0.5, friction=2.0,
                     max_wheel_speed=20.0)
    cfg = parse(params)
    t = np.arange(300) * cfg.sim.dt
    v = 0.15 * np.ones_like(t)
    w = 0.6 * np.sin(t)
    commands = np.stack([np.stack([v, w], -1)] * 4, axis=1)            # (300, 4, 2)
    phys = _hand_paths(cfg, make_world(cfg), commands)
    kin = _hand_paths(cfg, World(cfg.sim.initial_positions, cfg.sim.headings, cfg.spec.d2,
                                 'unicycle', cfg.spec.hand_offset), commands)
    gap = np.linalg.norm(phys - kin, axis=-1)
    assert gap.max() < 0.05                        # under 5 cm over a 0.45 m path (4.2 cm)
    stock = parse(_params())                                            # the default robot
    default_gap = np.linalg.norm(_hand_paths(stock, make_world(stock), commands) - kin, axis=-1)
    assert default_gap.max() > 1.5 * gap.max()     # the default robot lags more (9 cm)


def test_the_video_renders_frames_or_says_in_one_line_why_not(tmp_path):
    from k4_formation_sim.video import make_video, VideoError
    cfg = parse(_params(max_steps=20))
    world = make_world(cfg)
    try:
        video = make_video(world, cfg, str(tmp_path / 'frames'))
    except VideoError as err:                      # no offscreen GL on this machine
        assert '\n' not in str(err) and 'video_file' in str(err)
        pytest.skip(str(err))
    video.every = 5
    summary, _ = emulate(cfg, world, video=video)
    frames = sorted(os.listdir(tmp_path / 'frames'))
    assert len(frames) == 4                        # steps 5, 10, 15, 20
    import imageio.v2 as iio
    image = iio.imread(tmp_path / 'frames' / frames[-1])
    assert image.ndim == 3 and image.std() > 5     # not blank: the robots are drawn
    # the overlay: a black dot on each controlled point, where the camera put it
    ov = video.overlay
    h, w = image.shape[:2]
    for p in world.p:
        u = int(round(w / 2 + (p[0] - ov.centre[0]) * h / ov.span))
        v = int(round(h / 2 - (p[1] - ov.centre[1]) * h / ov.span))
        assert 0 <= u < w and 0 <= v < h, 'a robot is outside the view'
        assert image[v - 1:v + 2, u - 1:u + 2].max() < 60, 'no dot on a controlled point'


def test_the_video_places_the_target_and_frames_the_formation():
    from k4_formation_agent.core.geometry import classical_mds
    from k4_formation_sim.video import best_placement, Overlay
    q = classical_mds(PAPER_D2)
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    placed = (q * [1, -1]) @ rot.T + [5.0, -2.0]   # reflected, turned and moved
    np.testing.assert_allclose(best_placement(placed, PAPER_D2), placed, atol=1e-9)
    ov = Overlay(PAPER_D2, 0.4, 0.01, 4, min_span=1.0)
    spread = placed + np.array([[8.0, 0], [0, 0], [0, 0], [-8.0, 6.0]])   # scattered
    centre, span = ov.camera(spread, spread, aspect=4 / 3)
    pts = np.vstack([spread, best_placement(spread, PAPER_D2)])
    assert np.all(np.abs(pts[:, 1] - centre[1]) < span / 2)          # all in view
    assert np.all(np.abs(pts[:, 0] - centre[0]) < span * 4 / 3 / 2)
    for _ in range(200):                            # gathered: it zooms in, smoothly
        c2, s2 = ov.camera(placed, placed, aspect=4 / 3)
    box_centre = (placed.min(axis=0) + placed.max(axis=0)) / 2
    assert s2 < span / 2 and np.allclose(c2, box_centre, atol=0.05)


@pytest.mark.parametrize('override,key,fragment', [
    ({'kinematics': 'single_integrator', 'max_turn_rate': 0.0}, 'world', 'unicycle'),
    ({'robot_radius': 0.0}, 'robot_radius', '> 0'),
    ({'robot_mass': -1.0}, 'robot_mass', '> 0'),
    ({'max_wheel_speed': 3.0}, 'max_wheel_speed', '3.333'),
    ({'initial_positions': [0.5, -1.2, 0.6, -1.2, -1.0, 2.0, 3.5, -0.5],
      'safety_distance': 0.0}, 'initial_positions', 'robots 1 and 2'),
    ({'dt': 0.011}, 'physics_timestep', 'whole number'),
])
def test_bad_world_keys_give_one_line_and_exit_2(override, key, fragment, tmp_path):
    import yaml
    path = tmp_path / 'bad.yaml'
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': _params(**override)}}, fh)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', str(path)],
                      timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and key in lines[0] and fragment in lines[0], lines
    assert 'Traceback' not in proc.stderr


def test_a_missing_mujoco_is_one_line_saying_how_to_install_it(monkeypatch):
    import importlib.util
    from k4_formation_agent.core.errors import ConfigError
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, 'find_spec',
                        lambda name, *a: None if name == 'mujoco' else real(name, *a))
    with pytest.raises(ConfigError, match='pip install mujoco') as err:
        parse(_params())
    assert '\n' not in str(err.value)
    assert MujocoWorld is not None
