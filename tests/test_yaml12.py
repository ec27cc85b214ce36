"""Params files mean the same to every tool: rcl's scalar typing (YAML 1.2 numbers)."""

import math

import pytest
import rclpy
from rclpy.node import Node
from k4_formation_agent.check_config import main as check_config
from k4_formation_agent.core import rosyaml
from k4_formation_agent.core.checks import load
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.rosyaml import load_yaml
from k4_testing import PAPER_YAML

#: text -> what rcl makes of it (checked against rcl itself below).
FORMS = {
    '1e-9': 1e-9, '2e0': 2.0, '.5': 0.5, '5.': 5.0, '-1.5E+2': -150.0, '1.0': 1.0,
    '3': 3, '-7': -7, '0x1f': 31, '010': 8, '+4': 4,
    '.inf': math.inf, '-.Inf': -math.inf, 'inf': math.inf,
    'true': True, 'Yes': True, 'off': False, 'n': False,
    "'1.0'": '1.0', '"2"': '2', 'virtual': 'virtual', '1e999': '1e999', '1_000': '1_000',
    '9223372036854775808': 9223372036854775808.0,
}


def _doc(body: str) -> str:
    return '/**:\n  ros__parameters:\n' + body


@pytest.mark.parametrize('text', sorted(FORMS))
def test_each_form_alone_is_typed_as_rcl_types_it(text):
    got = rosyaml.load(_doc(f'    x: {text}\n'))['/**']['ros__parameters']['x']
    want = FORMS[text]
    assert type(got) is type(want) and (got == want or (got != got and want != want)), got


def test_forms_agree_with_rcl_itself(tmp_path):
    """rcl parses the same file in a real node: every value and type must be equal."""
    body = ''.join(f'    p{i}: {text}\n' for i, text in enumerate(sorted(FORMS)))
    body += '    l_float: [1e-9, 2e0, .5]\n    l_int: [1, 0x10, 010]\n'
    path = tmp_path / 'forms.yaml'
    path.write_text(_doc(body))
    ours = rosyaml.load(path.read_text())['/**']['ros__parameters']
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)])
    try:
        node = Node('probe', context=context,
                    automatically_declare_parameters_from_overrides=True)
        try:
            for name, value in ours.items():
                theirs = node.get_parameter(name).value
                if isinstance(value, list):
                    theirs = list(theirs)
                assert type(theirs) is type(value), (name, value, theirs)
                assert theirs == value or (theirs != theirs and value != value), (name, theirs)
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def _write(tmp_path, lines: str):
    text = open(PAPER_YAML).read()
    path = tmp_path / 'cfg.yaml'
    path.write_text(text + lines)
    return str(path)


def test_exponent_forms_load_as_numbers(tmp_path):
    path = _write(tmp_path, '    virtual_gain: 1e0\n    measurement_noise: 0e0\n'
                            '    hand_offset: .5\n')
    raw = load_yaml(path)
    assert raw['virtual_gain'] == 1.0 and raw['hand_offset'] == 0.5
    load(path)                                  # valid


def test_exponent_lists_load_as_double_lists(tmp_path):
    path = tmp_path / 'cfg.yaml'
    path.write_text(open(PAPER_YAML).read().replace(
        '[16, 25, 10, 17, 18, 5]', '[1.6e1, 2.5e1, 1e1, 1.7e1, 1.8e1, 5e0]'))
    cfg = load(str(path))
    assert list(cfg.spec.d2) == [16.0, 25.0, 10.0, 17.0, 18.0, 5.0]


def test_lists_mixing_integers_and_exponents_are_refused(tmp_path):
    path = tmp_path / 'cfg.yaml'
    path.write_text(open(PAPER_YAML).read().replace(
        '[16, 25, 10, 17, 18, 5]', '[16, 25, 1e1, 17, 18, 5]'))
    with pytest.raises(ConfigError, match='mixes float and int'):
        load(str(path))


def test_check_config_accepts_what_the_nodes_accept(tmp_path, capsys):
    path = _write(tmp_path, '    virtual_gain: 1e0\n')
    assert check_config([path, '--quiet']) == 0


def test_key_without_value_is_one_line(tmp_path):
    path = _write(tmp_path, '    virtual_gain:\n')
    with pytest.raises(ConfigError, match='no value at line') as err:
        load(path)
    assert '\n' not in str(err.value)
