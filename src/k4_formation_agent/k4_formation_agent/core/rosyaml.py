"""
Read ROS 2 params files the way rcl does (pure Python + PyYAML, no ROS).

PyYAML follows YAML 1.1, rcl's parser (``rcl_yaml_param_parser``) types every plain scalar
itself: so ``1e-9`` is a string to PyYAML and a double to every node.  Every tool of this
project reads params files through :func:`load`, which gives a plain scalar the type rcl
gives it, tried in rcl's order:

1. bool: ``y Y yes Yes YES true True TRUE on On ON`` and ``n N no No NO false False FALSE
   off Off OFF``;
2. integer: C ``strtol`` with base 0 on the whole text (``42``, ``-7``, ``0x1f``, and
   ``010`` is octal 8), within 64 bits;
3. double: ``.nan``/``.inf`` (YAML's spellings) or C ``strtod`` on the whole text
   (``1e-9``, ``2e0``, ``.5``, ``5.``, ``inf``, ``nan``); an overflow or an underflow to
   zero (``1e999``, ``1e-999``) is not a double to rcl either;
4. anything else is a string, as is every quoted scalar (``'1.0'`` is text).

A plain scalar with no text (``key:``) is an error in rcl ("No value"), and here.

:func:`load_yaml` reads a whole params file as one node sees it (the ``/**`` section, then
the node's own), refusing what rcl refuses with one line (:class:`.errors.ConfigError`).
"""

from __future__ import annotations

import math
import re
from typing import Any, Mapping

import yaml

from .errors import ConfigError

__all__ = ['EmptyValueError', 'check_params_files', 'check_ros_types', 'load', 'load_yaml',
           'plain_scalar']

_TRUE = frozenset('y Y yes Yes YES true True TRUE on On ON'.split())
_FALSE = frozenset('n N no No NO false False FALSE off Off OFF'.split())
_YAML_SPECIAL = {
    '.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan,
    **{f'{sign}{inf}': (-math.inf if sign == '-' else math.inf)
       for sign in ('', '+', '-') for inf in ('.inf', '.Inf', '.INF')},
}
_INT = re.compile(r'[+-]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)\Z')
_DEC_FLOAT = re.compile(r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z')
_HEX_FLOAT = re.compile(r'[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)'
                        r'(?:[pP][+-]?[0-9]+)?\Z')
_INF_NAN = re.compile(r'[+-]?(?:inf|infinity|nan)\Z', re.IGNORECASE)
_INT64 = (-2 ** 63, 2 ** 63 - 1)
_TAG = 'tag:k4_formation,2026:rcl-plain'


class EmptyValueError(ValueError):
    """A plain scalar without text: rcl refuses it ("No value at line N")."""

    def __init__(self, line: int) -> None:
        super().__init__(f'no value at line {line}')
        self.line = line


def _int_of(text: str) -> int | None:
    if not _INT.match(text):
        return None
    sign = -1 if text[0] == '-' else 1
    body = text.lstrip('+-')
    if body[:2] in ('0x', '0X'):
        value = int(body[2:], 16)
    elif body.startswith('0'):
        value = int(body, 8)
    else:
        value = int(body, 10)
    value *= sign
    return value if _INT64[0] <= value <= _INT64[1] else None    # ERANGE: not an int


def _float_of(text: str) -> float | None:
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    if _INF_NAN.match(text):
        return float(text)
    if _DEC_FLOAT.match(text):
        value = float(text)
        mantissa = re.split('[eE]', text)[0].strip('+-.0')
    elif _HEX_FLOAT.match(text):
        sign = -1.0 if text[0] == '-' else 1.0
        body = text.lstrip('+-')
        value = sign * float.fromhex(body if re.search('[pP]', body) else body + 'p0')
        mantissa = re.split('[pP]', body[2:])[0].strip('.0')
    else:
        return None
    if math.isinf(value) or (value == 0.0 and mantissa):
        return None                                               # ERANGE: not a double
    return value


def plain_scalar(text: str) -> bool | int | float | str:
    """Type one unquoted scalar as rcl does: bool, then integer, then double, else string."""
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    as_int = _int_of(text)
    if as_int is not None:
        return as_int
    as_float = _float_of(text)
    if as_float is not None:
        return as_float
    return text


class _RclLoader(yaml.SafeLoader):
    """SafeLoader whose plain scalars are all typed by :func:`plain_scalar`."""


_RclLoader.yaml_implicit_resolvers = {}
_RclLoader.add_implicit_resolver(_TAG, re.compile(r'.*', re.DOTALL), None)


def _construct_plain(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    text = loader.construct_scalar(node)
    if text == '':
        raise EmptyValueError(node.start_mark.line + 1)
    return plain_scalar(text)


_RclLoader.add_constructor(_TAG, _construct_plain)


def load(stream: Any) -> Any:
    """
    Parse a YAML document (text or file object) with rcl's scalar typing.

    Raises ``yaml.YAMLError`` on malformed YAML and :class:`EmptyValueError` on a key
    without a value.
    """
    return yaml.load(stream, Loader=_RclLoader)  # noqa: S506 (a SafeLoader subclass)


def check_ros_types(params: Mapping[str, Any]) -> None:
    """
    Refuse what ROS 2's parameter-file parser refuses, with a clearer one-line message.

    rcl types every list by its elements and rejects a list that mixes integers and decimals
    (``[16, 25, 10.0]``) or holds a NaN among integers; plain integer lists are fine.
    """
    for key, value in params.items():
        if isinstance(value, list) and value:
            kinds = {type(v) for v in value}
            if len(kinds) > 1:
                raise ConfigError(
                    f'{key}: ROS 2 parameter lists need one element type, {value!r} mixes '
                    + ' and '.join(sorted(k.__name__ for k in kinds))
                    + (' (a list of strings holds text only)' if str in kinds else
                       ' (write every value as an integer or every value with a decimal point)'))


def _read_yaml(path: str) -> Any:
    """
    Parse a YAML file as rcl does (:mod:`.rosyaml`: ``1e-9`` is a double, ``'1'`` text).

    Unreadable or malformed files raise a one-line :class:`ConfigError`.
    """
    try:
        with open(path, encoding='utf-8') as fh:
            return load(fh)
    except EmptyValueError as err:
        raise ConfigError(f'config file {path!r}: {err} (rcl refuses a key without a value; '
                          'delete the key to take its default)') from None
    except OSError as err:
        raise ConfigError(f'config file {path!r}: {err.strerror}') from None
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ConfigError(f'config file {path!r}: invalid YAML{where}') from None


def load_yaml(path: str, node_names: tuple[str, ...] = ('/simulator',)) -> dict[str, Any]:
    """
    Read a ROS params YAML and return the merged ``ros__parameters`` a node would see.

    Sections apply in order: ``/**`` first, then each of ``node_names`` (fully qualified,
    e.g. ``/simulator`` or ``/agent_1/agent``) that is present.  Raises :class:`ConfigError`
    with a one-line message if the file is unreadable or not a ROS params file.
    """
    doc = _read_yaml(path)
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(f"config file {path!r}: expected a mapping like '/**: ros__parameters:'")
    merged: dict[str, Any] = {}
    found = False
    for name in ('/**',) + tuple(node_names):
        section = doc.get(name)
        if section is None and name.startswith('/'):
            section = doc.get(name[1:]) if name != '/**' else None
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise ConfigError(f"config file {path!r}: section {name!r} needs 'ros__parameters:'")
        params = section['ros__parameters']
        check_ros_types(params)
        merged.update(params)
        found = True
    if not found:
        raise ConfigError(f"config file {path!r}: no '/**' section (nor {', '.join(node_names)})")
    return merged


def check_params_files(args: list[str]) -> None:
    """
    Validate every ``--params-file F`` in a node's command line before rcl parses it.

    Raises :class:`ConfigError` (one line) for unreadable files, YAML syntax errors and lists
    rcl would reject, so a node exits with status 2 and a clear message instead of an rcl
    traceback.
    """
    for i, arg in enumerate(args):
        if arg == '--params-file' and i + 1 < len(args):
            doc = _read_yaml(args[i + 1])
            for section in (doc or {}).values() if isinstance(doc, dict) else ():
                if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
                    check_ros_types(section['ros__parameters'])
