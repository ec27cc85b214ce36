"""
The nodes' ROS parameters: typed descriptors, integer-for-double, live sets, unknown keys.

* Every parameter is declared once, statically typed, with a ``ParameterDescriptor`` giving
  its description, type, range (where one exists) and ``read_only`` (everything but the
  live keys of :data:`core.config.LIVE_KEYS`), so ``ros2 param describe`` tells the truth and
  rclpy refuses a string for a double.
* Integers are accepted wherever a double is expected: users copy the paper's
  ``[16, 25, 10, 17, 18, 5]`` and ``alpha: 1``, which rcl types as integers and a strictly
  typed double descriptor would refuse.  At declaration the override is read once untyped
  and converted; for live sets a pre-set callback converts before rclpy checks the type.
* :func:`refuse_unknown_overrides` turns a typo (``alfa: 2.0``) into a one-line error.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .core.config import (check_known_keys, ConfigError, KEY_DESCRIPTIONS, KEY_RANGES,
                          KEY_TYPES, KNOWN_KEYS, RUNTIME_DESCRIPTIONS)

__all__ = ['declare', 'declare_formation_parameters', 'live_parameters',
           'refuse_unknown_overrides']

_TYPES = {
    'double': Parameter.Type.DOUBLE, 'double_array': Parameter.Type.DOUBLE_ARRAY,
    'integer': Parameter.Type.INTEGER, 'bool': Parameter.Type.BOOL,
    'string': Parameter.Type.STRING, 'string_array': Parameter.Type.STRING_ARRAY,
}
_WORDS = {'double': 'a number', 'double_array': 'a list of numbers', 'integer': 'an integer',
          'bool': 'true or false', 'string': 'a string',
          'string_array': 'a list of strings'}


def _descriptor(name: str, kind: str, description: str, read_only: bool) -> ParameterDescriptor:
    d = ParameterDescriptor(name=name, type=_TYPES[kind].value, description=description,
                            read_only=read_only)
    rng = KEY_RANGES.get(name)
    if rng is not None and kind == 'double':
        d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]),
                                                     to_value=float(rng[1]), step=0.0)]
    elif rng is not None and kind == 'integer':
        d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
    if kind == 'double' or kind == 'double_array':
        d.additional_constraints = 'integers are accepted and converted'
    return d


def _convert(name: str, kind: str, value: Any) -> Any:
    """Convert an override of another ROS type to ``kind``, or raise a one-line ConfigError."""
    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    def integral(v: Any) -> bool:
        return isinstance(v, float) and math.isfinite(v) and v.is_integer()

    if kind == 'double' and is_int(value):
        return float(value)
    if kind == 'double_array' and isinstance(value, (list, tuple)) and all(map(is_int, value)):
        return [float(v) for v in value]
    if kind == 'integer' and integral(value):
        return int(value)
    raise ConfigError(f'{name}: expected {_WORDS[kind]}, got {value!r}')


def declare(node: Node, name: str, default: Any = None, *, read_only: bool = True) -> Any:
    """
    Declare parameter ``name`` (a key of :data:`KEY_TYPES`); return its value or None.

    The default is ``default`` or else :data:`KNOWN_KEYS`'; keys without one are declared by
    type and read None when not given.  Raises :class:`ConfigError` when the given value has
    a type that cannot stand for the declared one.
    """
    kind = KEY_TYPES[name]
    ptype = _TYPES[kind]
    text = KEY_DESCRIPTIONS.get(name) or RUNTIME_DESCRIPTIONS.get(name, name)
    if default is None:
        default = KNOWN_KEYS.get(name)
    if default is not None and kind == 'double':
        default = float(default)
    try:
        return node.declare_parameter(name, ptype if default is None else default,
                                      _descriptor(name, kind, text, read_only)).value
    except InvalidParameterTypeException:
        pass
    # The override has another type: read it untyped once, convert, declare it typed.
    probe = node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(name)
    value = _convert(name, kind, probe)
    return node.declare_parameter(name, value, _descriptor(name, kind, text, read_only),
                                  ignore_override=True).value


def declare_formation_parameters(node: Node, keys: Iterable[str],
                                 live: Iterable[str] = ()) -> dict[str, Any]:
    """
    Declare the scenario ``keys`` (``live`` ones writable) and return key -> value.

    Unset optional keys come back as None, which :func:`core.config.parse` treats as
    'use the default'.
    """
    live = set(live)
    return {k: declare(node, k, read_only=k not in live) for k in keys}


def live_parameters(node: Node, validate: Callable[[dict[str, Any]], Any],
                    apply: Callable[[Any], None]) -> None:
    """
    Accept live sets of the writable parameters: convert ints, validate, then apply.

    ``validate(changes)`` gets the whole set (name -> value) at once, so parameters set
    together are checked together; it returns the new state or raises ``ValueError``
    (ConfigError, StabilityError) with the reason, which the set's result carries
    (``successful=False``; nothing changes).  ``apply(state)`` gets that state once rclpy
    stored the new values.  rclpy itself refuses read-only parameters and wrong types.
    """
    validated: list[Any] = []   # what check() accepted, for commit()

    def coerce(params: list[Parameter]) -> list[Parameter]:
        out = []
        for p in params:
            kind = KEY_TYPES.get(p.name)
            if kind in ('double', 'double_array') and p.type_ in (
                    Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
                try:
                    p = Parameter(p.name, _TYPES[kind], _convert(p.name, kind, p.value))
                except ConfigError:
                    pass          # rclpy reports the wrong type
            out.append(p)
        return out

    def check(params: list[Parameter]) -> SetParametersResult:
        try:
            state = validate({p.name: p.value for p in params})
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        validated[:] = [state]
        return SetParametersResult(successful=True)

    def commit(params: list[Parameter]) -> None:
        if validated:
            apply(validated.pop())

    node.add_pre_set_parameters_callback(coerce)
    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(commit)


def refuse_unknown_overrides(node: Node) -> None:
    """
    Raise a one-line ConfigError for a given parameter no node of the formation knows.

    A params file's ``/**`` section is shared by every node, so a key another node of the
    formation reads (e.g. ``initial_positions`` for an agent) is fine; a typo such as
    ``alfa`` is not.  QoS overrides (``qos_overrides.*``) of topics this node does not use
    are left alone.  rclpy has no public accessor for the overrides rcl matched to this node
    (rclcpp has ``get_parameter_overrides()``): they are read from the node's own table.
    """
    overrides = getattr(node, '_parameter_overrides', {})
    check_known_keys(name for name in overrides if not node.has_parameter(name))
