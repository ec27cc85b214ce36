"""
The nodes' ROS parameters: typed descriptors, integer-for-double, live sets, unknown keys.

* Every parameter is declared once, statically typed, with a ``ParameterDescriptor`` derived
  from its record in the key table (:mod:`.core.keys`): description, type, range (where one
  exists) and ``read_only`` (everything not live on this node), so ``ros2 param describe``
  tells the truth and rclpy refuses a string for a double.
* Integers are accepted wherever a double is expected: users copy the paper's
  ``[16, 25, 10, 17, 18, 5]`` and ``alpha: 1``, which rcl types as integers and a strictly
  typed double descriptor would refuse.  At declaration the override is read once untyped
  and converted; for live sets a pre-set callback converts before rclpy checks the type.
* :func:`refuse_unknown_overrides` turns a typo (``alfa: 2.0``) into a one-line error.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .core.errors import ConfigError
from .core.keys import check_known_keys, defaults, key, live_keys, node_keys

__all__ = ['declare', 'declare_node_parameters', 'live_parameters', 'refuse_unknown_overrides']

_TYPES = {
    'double': Parameter.Type.DOUBLE, 'double_array': Parameter.Type.DOUBLE_ARRAY,
    'integer': Parameter.Type.INTEGER, 'bool': Parameter.Type.BOOL,
    'string': Parameter.Type.STRING, 'string_array': Parameter.Type.STRING_ARRAY,
}
#: Every key's fixed default (tuples as lists, as a parameter holds them).
_DEFAULTS = defaults()


def _known(name: str) -> bool:
    try:
        key(name)
    except KeyError:
        return False
    return True


_WORDS = {'double': 'a number', 'double_array': 'a list of numbers', 'integer': 'an integer',
          'bool': 'true or false', 'string': 'a string',
          'string_array': 'a list of strings'}


def _descriptor(name: str, read_only: bool) -> ParameterDescriptor:
    rec = key(name)
    d = ParameterDescriptor(name=name, type=_TYPES[rec.ros_type].value,
                            description=rec.description + (f' [{rec.unit}]' if rec.unit else ''),
                            read_only=read_only)
    rng = rec.descriptor_range()
    if rng is not None and rec.ros_type == 'double':
        d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]),
                                                     to_value=float(rng[1]), step=0.0)]
    elif rng is not None and rec.ros_type == 'integer':
        d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
    if rec.ros_type in ('double', 'double_array'):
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


def declare(node: Node, name: str, *, read_only: bool = True) -> Any:
    """
    Declare parameter ``name`` (a key of the key table); return its value or None.

    The default is the table's; keys without one are declared by type and read None when not
    given.  Raises :class:`ConfigError` when the given value has a type that cannot stand for
    the declared one.
    """
    kind = key(name).ros_type
    ptype = _TYPES[kind]
    default = _DEFAULTS.get(name)
    if default is not None and kind == 'double':
        default = float(default)
    try:
        return node.declare_parameter(name, ptype if default is None else default,
                                      _descriptor(name, read_only)).value
    except InvalidParameterTypeException:
        pass
    # The override has another type: read it untyped once, convert, declare it typed.
    probe = node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(name)
    if kind == 'string_array' and isinstance(probe, (list, tuple)) and not len(probe):
        # an empty list has no element type (rclpy takes it for bytes): the key not given
        return node.declare_parameter(name, ptype, _descriptor(name, read_only),
                                      ignore_override=True).value
    value = _convert(name, kind, probe)
    return node.declare_parameter(name, value, _descriptor(name, read_only),
                                  ignore_override=True).value


def declare_node_parameters(node: Node, kind: str) -> dict[str, Any]:
    """
    Declare every key the node kind ``kind`` reads (the table's ``nodes``); return them.

    Keys live on ``kind`` are writable, the others read-only; a key the node declared
    already (``agent_id``, first) is read as it is.  Unset optional keys come back as None,
    which :mod:`.core.settings` treats as 'use the default'.
    """
    live = live_keys(kind)
    return {k: node.get_parameter(k).value if node.has_parameter(k)
            else declare(node, k, read_only=k not in live) for k in node_keys(kind)}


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
            kind = key(p.name).ros_type if _known(p.name) else None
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
