"""
The scenario every node announces, and the check that all nodes of a formation agree.

Each agent publishes (latched) the values of :data:`.keys.SCENARIO_KEYS` it runs with
(:func:`scenario_of`); the simulator compares them with its own (:func:`first_difference`,
in table order) before step 0 and stops with one line naming the first key that differs.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .keys import key, SCENARIO_KEYS
from .spec import FormationSpec

__all__ = ['BRIDGE_SCENARIO_KEYS', 'bridge_scenario', 'first_difference', 'scenario_of']

#: What the pose bridge announces: the keys that decide which points it measures.
BRIDGE_SCENARIO_KEYS = ('kinematics', 'hand_offset')


def scenario_of(spec: FormationSpec, dt: float, lockstep: bool,
                initial_virtual_z: float) -> dict[str, Any]:
    """Return the values of :data:`.keys.SCENARIO_KEYS` a node runs with (JSON-ready)."""
    values = {
        'desired_squared_distances': [float(x) for x in spec.d2],
        'control_law': spec.law.value,
        'virtual_agent': spec.virtual_agent + 1,
        'alpha': spec.alpha,
        'dt': float(dt),
        'lockstep': bool(lockstep),
        'initial_virtual_z': float(initial_virtual_z),
        'gain': spec.gain,
        'agent_gains': [float(g) for g in spec.agent_gains],
        'virtual_gain': spec.virtual_gain,
        'preconditioner': spec.preconditioner,
        'kinematics': spec.kinematics.value,
        'max_speed': spec.max_speed,
        'max_turn_rate': spec.max_turn_rate,
        'hand_offset': spec.hand_offset,
        'switch_margin': spec.switch_margin,
        'critical_value': spec.critical_value,
        'lift_window': spec.lift_window,
        'safety_distance': spec.safety_distance,
        'safety_gain': spec.safety_gain,
        'deadlock_escape': spec.deadlock_escape,
        'deadlock_then': list(spec.deadlock_then),
        'delay_compensation': spec.delay_compensation,
        'loop_delay_steps': int(spec.loop_delay_steps),
    }
    return {k: values[k] for k in SCENARIO_KEYS}    # KeyError: a scenario key not announced


def bridge_scenario(kinematics: str, hand_offset: float) -> dict[str, Any]:
    """Return the values of :data:`BRIDGE_SCENARIO_KEYS` a pose bridge runs with."""
    return {'kinematics': kinematics, 'hand_offset': float(hand_offset)}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or isinstance(b, str):
        return a == b
    try:
        return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                                rtol=1e-12, atol=0.0))
    except (TypeError, ValueError):
        return a == b


def first_difference(mine: Mapping[str, Any], theirs: Mapping[str, Any],
                     names: tuple[str, ...] = SCENARIO_KEYS) -> tuple[str, Any, Any] | None:
    """
    Find the first scenario key on which two scenarios differ, with both values.

    Keys (``names``, all of :data:`.keys.SCENARIO_KEYS` by default) are compared in table
    order; a key whose record says ``scenario: virtual`` only when both run the virtual (or
    hybrid) law, ``hybrid`` only when both run the hybrid law.
    """
    laws = (mine.get('control_law'), theirs.get('control_law'))
    virtual = all(law in ('virtual', 'hybrid', 'lifted') for law in laws)
    hybrid = all(law in ('hybrid', 'lifted') for law in laws)
    for name in names:
        when = key(name).scenario
        if (when == 'virtual' and not virtual) or (when == 'hybrid' and not hybrid):
            continue
        a, b = mine.get(name), theirs.get(name)
        if not _same(a, b):
            return name, a, b
    return None
