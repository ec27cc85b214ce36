"""Configuration: accepted forms, and every bad value refused with one line and status 2."""

import math
import os

import numpy as np
import pytest
import yaml
from k4_formation_agent.core.checks import load, parse
from k4_formation_agent.core.errors import ConfigError
from k4_testing import PAPER_D2, PAPER_YAML, paper_params, run_script

BASE = paper_params()


def write_yaml(tmp_path, params, name='cfg.yaml'):
    path = os.path.join(tmp_path, name)
    with open(path, 'w') as fh:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, fh)
    return path


def test_paper_yaml_with_integer_lists_is_accepted():
    assert isinstance(BASE['desired_squared_distances'][0], int)   # the paper's integers
    cfg = load(PAPER_YAML)
    np.testing.assert_allclose(cfg.spec.d2, PAPER_D2)
    assert cfg.spec.virtual_agent == 3 and cfg.spec.alpha == 1.0
    assert cfg.sim.initial_virtual_z == 1.0            # defaults to alpha


def test_desired_distances_is_the_square_root_form():
    params = {k: v for k, v in BASE.items() if k != 'desired_squared_distances'}
    params['desired_distances'] = [float(x) for x in np.sqrt(PAPER_D2)]
    np.testing.assert_allclose(parse(params).spec.d2, PAPER_D2)


def test_integer_alpha_and_gain_accepted():
    cfg = parse({**BASE, 'alpha': 2, 'gain': 1})
    assert cfg.spec.alpha == 2.0 and isinstance(cfg.spec.alpha, float)


def _without(key):
    return {k: v for k, v in BASE.items() if k != key}


BAD = {
    'wrong_count': ({**BASE, 'desired_squared_distances': [16, 25, 10, 17, 18]},
                    'desired_squared_distances', '5'),
    'nan_distance': ({**BASE, 'desired_squared_distances': [16.0, 25.0, math.nan, 17.0, 18.0, 5.0]},
                     'desired_squared_distances', 'nan'),
    'inf_distance': ({**BASE, 'desired_squared_distances': [16.0, 25.0, math.inf, 17.0, 18.0, 5.0]},
                     'desired_squared_distances', 'inf'),
    'mixed_types': ({**BASE, 'desired_squared_distances': [16, 25, 10.0, 17, 18, 5]},
                    'desired_squared_distances', 'mixes'),
    'zero_distance': ({**BASE, 'desired_squared_distances': [16, 0, 10, 17, 18, 5]},
                      'desired_squared_distances', '> 0'),
    'negative_distance': ({**BASE, 'desired_squared_distances': [16, 25, -10, 17, 18, 5]},
                          'desired_squared_distances', '-10'),
    'three_d_only': ({**BASE, 'desired_squared_distances': [1, 1, 1, 1, 1, 1]},
                     'desired_squared_distances', '3-D'),
    'triangle': ({**BASE, 'desired_squared_distances': [1, 9, 1, 1, 1, 1]},
                 'desired_squared_distances', 'triangle 123'),
    'collinear': ({**BASE, 'desired_distances': [1, 2, 3, 1, 2, 1]} | {
        'desired_squared_distances': None}, 'desired_distances', 'collinear'),
    'both_keys': ({**BASE, 'desired_distances': [4, 5, 3, 4, 4, 2]}, 'desired_distances', 'both'),
    'neither_key': (_without('desired_squared_distances'), 'desired_distances', 'neither'),
    'zero_alpha': ({**BASE, 'alpha': 0}, 'alpha', '0'),
    'negative_alpha': ({**BASE, 'alpha': -1.0}, 'alpha', '-1.0'),
    'zero_dt': ({**BASE, 'dt': 0.0}, 'dt', '0.0'),
    'dt_beyond_euler_bound': ({**BASE, 'dt': 0.02}, 'dt', 'lambda_max'),
    'zero_virtual_z': ({**BASE, 'initial_virtual_z': 0.0}, 'initial_virtual_z', 'nonzero'),
    'unknown_law': ({**BASE, 'control_law': 'krick'}, 'control_law', 'krick'),
    'virtual_agent_5': ({**BASE, 'virtual_agent': 5}, 'virtual_agent', '5'),
    'gain_string': ({**BASE, 'gain': 'fast'}, 'gain', 'fast'),
    'positions_count': ({**BASE, 'initial_positions': [0.0, 1.0]}, 'initial_positions', '2'),
    'headings_nan': ({**BASE, 'headings': [0.0, math.nan, 0.0, 0.0]}, 'headings', 'nan'),
    'typo_key': ({**BASE, 'alfa': 1.0}, 'alfa', 'unknown key'),
    'agent_gains_count': ({**BASE, 'agent_gains': [1.0, 1.0, 1.0]}, 'agent_gains', '3'),
    'agent_gains_negative': ({**BASE, 'agent_gains': [1.0, -1.0, 1.0, 1.0]}, 'agent_gains',
                             '-1.0'),
    'virtual_gain_zero': ({**BASE, 'virtual_gain': 0.0}, 'virtual_gain', '> 0'),
    'realtime_priority_100': ({**BASE, 'lockstep': False, 'realtime_priority': 100},
                              'realtime_priority', '100'),
    # delay
    'measurement_delay_negative': ({**BASE, 'lockstep': False, 'measurement_delay': -0.01},
                                   'measurement_delay', '-0.01'),
    'command_delay_negative': ({**BASE, 'lockstep': False, 'command_delay': -0.01},
                               'command_delay', '-0.01'),
    'command_jitter_negative': ({**BASE, 'lockstep': False, 'command_jitter': -0.002},
                                'command_jitter', '-0.002'),
    'command_jitter_beyond_delay': ({**BASE, 'lockstep': False, 'command_delay': 0.01,
                                     'command_jitter': 0.02}, 'command_jitter', '0.02'),
    'command_delay_in_lockstep': ({**BASE, 'command_delay': 0.02}, 'command_delay',
                                  'real-time'),
    'loop_delay_steps_in_real_time': ({**BASE, 'lockstep': False, 'loop_delay_steps': 3},
                                      'loop_delay_steps', 'lockstep only'),
    'loop_delay_steps_negative': ({**BASE, 'loop_delay_steps': -1}, 'loop_delay_steps', '-1'),
    'loop_beyond_command_timeout': ({**BASE, 'lockstep': False, 'measurement_delay': 0.15,
                                     'command_delay': 0.1}, 'command_timeout', '0.25 s'),
    'loop_steps_beyond_command_timeout': ({**BASE, 'loop_delay_steps': 30},
                                          'command_timeout', 'loop_delay_steps: 30'),
    'loop_beyond_input_timeout': ({**BASE, 'lockstep': False, 'measurement_delay': 0.15,
                                   'command_timeout': 1.0, 'input_timeout': 0.1},
                                  'input_timeout', '0.15 s'),
    'agent_loop_delay_negative': ({**BASE, 'loop_delay': -0.05}, 'loop_delay', '-0.05'),
    'agent_loop_delay_beyond_input_timeout': ({**BASE, 'loop_delay': 0.6}, 'loop_delay',
                                              'input_timeout 0.5'),
    'unknown_delay_compensation': ({**BASE, 'delay_compensation': 'predictive'},
                                   'delay_compensation', 'predictive'),
}


@pytest.mark.parametrize('case', sorted(BAD))
def test_bad_config_gives_one_line_naming_key_and_exit_2(case, tmp_path):
    params, key, fragment = BAD[case]
    params = {k: v for k, v in params.items() if v is not None}
    path = write_yaml(str(tmp_path), params)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', path], timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, lines
    assert key in lines[0] and fragment in lines[0], lines[0]
    assert 'Traceback' not in proc.stderr


@pytest.mark.parametrize('content,fragment', [
    ('/**:\n  ros__parameters:\n    alpha: [1, 2\n', 'invalid YAML'),
    ('just a string\n', "'/**: ros__parameters:'"),
    ('/**:\n  alpha: 1\n', 'ros__parameters'),
])
def test_malformed_files_give_one_line(content, fragment, tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    with pytest.raises(ConfigError, match='bad.yaml') as err:
        load(str(path))
    assert fragment in str(err.value) and '\n' not in str(err.value)


def test_missing_file_is_one_line():
    with pytest.raises(ConfigError, match='No such file'):
        load('/nonexistent/k4.yaml')


@pytest.mark.parametrize('exe', [('k4_formation_sim', 'simulator'),
                                 ('k4_formation_agent', 'agent')])
@pytest.mark.parametrize('case', ['unknown_law', 'mixed_types', 'zero_alpha'])
def test_nodes_refuse_bad_config_with_one_line_and_exit_2(exe, case, tmp_path):
    params = {k: v for k, v in BAD[case][0].items() if v is not None}
    path = write_yaml(str(tmp_path), params)
    args = ['./ros2run.sh', *exe, '--ros-args', '--params-file', path]
    if exe[1] == 'agent':
        args += ['-r', '__ns:=/agent_1', '-p', 'agent_id:=1']
    proc = run_script(args, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('[k4]')]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and BAD[case][1] in lines[0], lines
    assert 'Traceback' not in proc.stderr


def test_run_formation_refuses_bad_config_before_starting_nodes(tmp_path):
    path = write_yaml(str(tmp_path), {**BASE, 'alpha': -2.0})
    proc = run_script(['./run_formation.sh', '--config', path], timeout=60)
    assert proc.returncode == 2
    assert 'alpha' in proc.stderr and 'Traceback' not in proc.stderr
    assert 'domain' not in proc.stderr        # no node was started


def test_check_config_warns_on_rounded_distances(tmp_path):
    params = _without('desired_squared_distances')
    params['desired_distances'] = [float(x) for x in np.round(np.sqrt(PAPER_D2), 4)]
    path = write_yaml(str(tmp_path), params)
    proc = run_script(['./ros2run.sh', 'k4_formation_agent', 'check_config', path], timeout=60)
    assert proc.returncode == 0 and 'warning' in proc.stderr and 'planar only to' in proc.stderr


def test_the_real_time_loop_runs_at_normal_scheduling_unless_a_priority_is_asked_for():
    """realtime_priority defaults to 0: SCHED_FIFO starved the other processes of a loaded
    machine (docs/running.md); 10 only when the config says so."""
    assert parse({**BASE, 'lockstep': False}).sim.realtime_priority == 0
    assert parse({**BASE, 'lockstep': False, 'realtime_priority': 10}).sim.realtime_priority == 10
