"""
Formation configuration: the ROS params YAML, validated (pure Python + numpy, no ROS).

One YAML per scenario lives in ``config/``.  Its keys sit under ``/**: ros__parameters:`` so
every node (simulator and the four agents) reads the same file; a node-specific section
(``/simulator:``, ``/agent_1/agent:``...) may override them.  :func:`load_yaml` merges the
sections a given node would see and :func:`parse` validates the merged dict.

Every invalid value raises :class:`ConfigError` whose message is a single line naming the key
and the value; command-line tools print it and exit with status 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import Any, Iterable, Mapping

import numpy as np

from .geometry import (check_realizable, RealizabilityError, rounding_of,
                       triangle_is_degenerate, TRIANGLES, virtual_squared_distances)
from .kinematics import Kinematics
from .laws import ControlLaw

__all__ = [
    'ConfigError',
    'FormationSpec',
    'SimSettings',
    'FormationConfig',
    'AgentSettings',
    'BridgeSettings',
    'parse_bridge',
    'KEY_DESCRIPTIONS',
    'KEY_RANGES',
    'KEY_TYPES',
    'KNOWN_KEYS',
    'LIVE_KEYS',
    'RUNTIME_DESCRIPTIONS',
    'RUNTIME_KEYS',
    'SCENARIO_KEYS',
    'apply_live',
    'with_hybrid',
    'check_known_keys',
    'live_value',
    'first_difference',
    'scenario_of',
    'check_params_files',
    'check_ros_types',
    'default_tolerance',
    'DEFAULT_TOLERANCE_RTOL',
    'tolerance_warnings',
    'TOLERANCE_MAX_RTOL',
    'TOLERANCE_WARN_RTOL',
    'ALPHA_MAX_FACTOR',
    'parse_agent',
    'load',
    'load_yaml',
    'parse',
    'parse_spec',
]


class ConfigError(ValueError):
    """A configuration value is invalid; ``str(err)`` is one line naming key and value."""


#: Every key a formation YAML may hold, with its default (None = required or optional).
KNOWN_KEYS: dict[str, Any] = {
    # formation (read by every node)
    'desired_squared_distances': None,
    'desired_distances': None,
    'alpha': None,                      # None: the formation's size (rms d_ij)
    'control_law': 'virtual',
    'switch_margin': 0.9,
    'critical_value': None,             # None: searched (core/critical)
    'gain': 1.0,
    'agent_gains': [1.0, 1.0, 1.0, 1.0],
    'virtual_gain': 1.0,
    'virtual_agent': 4,
    'dt': 0.01,
    'initial_virtual_z': None,          # None: alpha
    'lockstep': True,
    # robots (read by every node: the agents apply them, the simulator integrates them)
    'kinematics': 'single_integrator',
    'max_speed': 0.0,
    'max_turn_rate': 0.0,
    'hand_offset': 0.1,
    # simulator
    'initial_positions': None,
    'headings': [0.0, 0.0, 0.0, 0.0],
    'max_steps': 20000,
    'convergence_tolerance': None,      # None: 1e-4 x the shortest d_ij
    'rate_hz': 100.0,
    'command_timeout': 0.2,
    'seed': 0,
    # simulated faults (simulator only)
    'measurement_noise': 0.0,
    'measurement_drop': 0.0,
    'measurement_delay': 0.0,
    'measurement_jitter': 0.0,
    'publish_poses': False,
    # agents
    'input_timeout': 0.5,
    # pose bridge
    'pose_topics': None,                # None: NS/robot_<i>/pose
    'pose_timeout': 0.5,
}

#: One-line description of each key (used as the ROS parameter descriptors' text).
KEY_DESCRIPTIONS: dict[str, str] = {
    'desired_squared_distances': 'd_ij^2 [m^2], 6 values, edges 12 13 14 23 24 34',
    'desired_distances': 'd_ij [m], 6 values, edges 12 13 14 23 24 34 (instead of squared)',
    'alpha': 'virtual tetrahedron height [m], > 0 (default: the formation size, rms d_ij)',
    'control_law': "'virtual' (Park et al., default), 'gradient' (Krick et al.) or 'hybrid' "
                   '(virtual until the gradient potential is below switch_margin x c*)',
    'switch_margin': 'hybrid: switch to the gradient law once v(p) < this x c*, in (0, 1]',
    'critical_value': 'hybrid: c* [m^4], the smallest incorrect critical value of the gradient '
                      'potential (default: searched at start-up; analyze prints it)',
    'gain': 'scalar gain multiplying the law, > 0',
    'agent_gains': "each agent's own extra gain, 4 values > 0 (a diagonal metric: the same "
                   'equilibria and stability types, other convergence rates)',
    'virtual_gain': "the virtual agent's extra gain on the rate of z, > 0",
    'virtual_agent': 'agent 1..4 carrying the virtual coordinate (paper: 4)',
    'dt': 'integration step [s], > 0; dt*gain*lambda_max < 2 required',
    'initial_virtual_z': 'initial virtual coordinate p_4z(0) [m], nonzero (default alpha)',
    'lockstep': 'true: deterministic lockstep; false: fixed-rate real time',
    'kinematics': "'single_integrator' (default: cmd_vel linear.x/y) or 'unicycle' (a "
                  'differential-drive base: linear.x and angular.z, the hand point is controlled)',
    'max_speed': 'limit on the commanded speed [m/s] (unicycle: |v|), one factor keeping the '
                 'direction; 0 = unlimited',
    'max_turn_rate': 'unicycle only: limit on |angular.z| [rad/s], the same one factor; '
                     '0 = unlimited',
    'hand_offset': 'unicycle only: distance l [m] > 0 of the controlled hand point ahead of '
                   'the robot centre',
    'initial_positions': 'x1 y1 ... x4 y4 [m; world frame], 8 values',
    'headings': "each agent's local x-axis in the world [rad], 4 values (hidden from agents)",
    'max_steps': 'step limit, >= 1',
    'convergence_tolerance': 'stop when max |d_ij(p) - d_ij| <= this [m]; 0 disables '
                             '(default: 1e-4 x the shortest desired distance)',
    'rate_hz': 'real-time mode: wall-clock step rate [Hz], > 0',
    'command_timeout': 'real-time mode: commands older than this [s, node clock] count as zero',
    'seed': 'random seed of the simulator (noise, drops), >= 0',
    'measurement_noise': 'Gaussian noise sigma on each measured coordinate, as a fraction of '
                         'the formation size (rms desired distance), >= 0',
    'measurement_drop': 'real-time mode: probability that a measurement message is dropped',
    'measurement_delay': 'real-time mode: delay of every measurement message [s wall], >= 0',
    'measurement_jitter': 'real-time mode: the delay varies uniformly by +- this [s], >= 0',
    'input_timeout': 'real-time mode: an agent whose measurements or virtual z are older than '
                     'this [s, node clock] commands zero velocity; 0 disables',
    'publish_poses': 'simulator: publish each robot pose on robot_<i>/pose (for pose_bridge) '
                     'instead of the measurements',
    'pose_topics': 'pose_bridge: the four geometry_msgs/PoseStamped topics (one world frame), '
                   'default robot_<i>/pose in its namespace',
    'pose_timeout': 'pose_bridge: publish measurements only from poses received within this '
                    '[s, node clock], > 0',
}

#: Keys a node takes from the command line that are not part of a scenario (allowed in YAML).
RUNTIME_KEYS: frozenset[str] = frozenset({
    'agent_id', 'summary_file', 'trajectory_file', 'wall_timeout', 'progress_period',
    'resend_period', 'start_timeout', 'marker_rate', 'use_sim_time', 'bag', 'wait_for_recorder'})

#: The ROS parameter type of every key a node declares: ``double``, ``double_array``,
#: ``integer``, ``bool`` or ``string``.  Integers are accepted wherever a double is expected
#: (the paper writes ``[16, 25, 10, 17, 18, 5]`` and ``alpha: 1``): the nodes convert them.
KEY_TYPES: dict[str, str] = {
    'desired_squared_distances': 'double_array', 'desired_distances': 'double_array',
    'alpha': 'double', 'control_law': 'string', 'switch_margin': 'double',
    'critical_value': 'double', 'gain': 'double', 'agent_gains': 'double_array',
    'virtual_gain': 'double', 'virtual_agent': 'integer', 'dt': 'double',
    'initial_virtual_z': 'double', 'lockstep': 'bool', 'initial_positions': 'double_array',
    'headings': 'double_array', 'max_steps': 'integer', 'convergence_tolerance': 'double',
    'rate_hz': 'double', 'command_timeout': 'double', 'seed': 'integer',
    'measurement_noise': 'double', 'measurement_drop': 'double', 'measurement_delay': 'double',
    'measurement_jitter': 'double', 'input_timeout': 'double',
    'kinematics': 'string', 'max_speed': 'double', 'max_turn_rate': 'double',
    'hand_offset': 'double', 'publish_poses': 'bool', 'pose_topics': 'string_array',
    'pose_timeout': 'double',
    # runtime keys
    'agent_id': 'integer', 'summary_file': 'string', 'trajectory_file': 'string',
    'wall_timeout': 'double', 'progress_period': 'double', 'resend_period': 'double',
    'start_timeout': 'double', 'marker_rate': 'double', 'bag': 'string',
    'wait_for_recorder': 'bool',
}

#: Closed ranges ``(lo, hi)`` of the keys that have one (the descriptors carry them).  A key
#: that must be strictly positive has the range ``[0, max]`` and its strictness is checked
#: by the core (ROS ranges are closed).
KEY_RANGES: dict[str, tuple[float, float]] = {
    **{k: (0.0, float(np.finfo(float).max)) for k in (
        'alpha', 'gain', 'virtual_gain', 'dt', 'convergence_tolerance', 'rate_hz',
        'switch_margin', 'critical_value',
        'command_timeout', 'measurement_noise', 'measurement_delay', 'measurement_jitter',
        'input_timeout', 'wall_timeout', 'progress_period', 'resend_period', 'start_timeout',
        'marker_rate', 'max_speed', 'max_turn_rate', 'hand_offset', 'pose_timeout')},
    'measurement_drop': (0.0, 1.0),
    'virtual_agent': (1, 4), 'agent_id': (1, 4), 'max_steps': (1, 2**31 - 1),
    'seed': (0, 2**31 - 1),
}

#: Keys that can change on a running node (``ros2 param set``): each is validated by
#: :func:`apply_live` and applies from the next command.  Everything else is read-only.
LIVE_KEYS: frozenset[str] = frozenset({
    'gain', 'agent_gains', 'virtual_gain', 'input_timeout', 'command_timeout'})

#: Descriptions of the runtime keys.
RUNTIME_DESCRIPTIONS: dict[str, str] = {
    'agent_id': 'this agent, 1..4 (namespace NS/agent_<id>)',
    'summary_file': 'write the summary JSON here',
    'trajectory_file': 'write the trajectory (CSV, or NPZ by extension) here',
    'wall_timeout': 'stop after this many wall seconds (steady clock); 0 = never',
    'progress_period': 'log progress every this many wall seconds; 0 = never',
    'resend_period': 'lockstep: re-send measurements after this idle wall time [s]',
    'start_timeout': 'give up if the agents are not up after this [s wall]; 0 = wait',
    'marker_rate': 'RViz markers per wall second (when subscribed); 0 = off',
    'bag': 'recorder: write the rosbag2 (MCAP) into this new folder',
    'wait_for_recorder': 'simulator: before step 0 wait until the recorder reports ready',
}

#: The scenario keys every node of one formation must agree on, in the order checked.
SCENARIO_KEYS: tuple[str, ...] = (
    'desired_squared_distances', 'control_law', 'virtual_agent', 'alpha', 'dt', 'lockstep',
    'initial_virtual_z', 'gain', 'agent_gains', 'virtual_gain', 'kinematics', 'max_speed',
    'max_turn_rate', 'hand_offset', 'switch_margin', 'critical_value')


@dataclass(frozen=True)
class FormationSpec:
    """
    What every agent needs to know: the target shape and the law.

    :ivar d2: ``(6,)`` desired squared distances [m^2] in edge order (12,13,14,23,24,34).
    :ivar alpha: height of the virtual tetrahedron [m], > 0.
    :ivar law: the control law.
    :ivar gain: scalar gain [1/(m^2 s)] multiplying the unit-gain law, > 0.
    :ivar virtual_agent: 0-based index of the agent carrying the virtual coordinate.
    """

    d2: np.ndarray
    alpha: float = 1.0
    law: ControlLaw = ControlLaw.VIRTUAL
    gain: float = 1.0
    virtual_agent: int = 3
    #: Set when the distances are only approximately planar (rounded input).
    input_warning: str | None = field(default=None, compare=False)
    #: Per-agent gain multipliers ``(4,)`` and the virtual agent's multiplier on u_z: each is
    #: applied by that agent alone, so the law stays local.  A positive diagonal metric on
    #: the gradient flow: equilibria and their stability types are unchanged.
    agent_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    virtual_gain: float = 1.0
    #: The robots (see :mod:`.kinematics`): how a command is taken and its limits; the
    #: defaults are the paper's single integrators without limits.
    kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR
    max_speed: float = 0.0          # [m/s], 0 = unlimited
    max_turn_rate: float = 0.0      # [rad/s], unicycle only, 0 = unlimited
    hand_offset: float = 0.1        # [m], unicycle only
    #: Hybrid law: switch once v(p) < switch_margin * critical_value (c* [m^4]).
    switch_margin: float = 0.9
    critical_value: float | None = None

    @property
    def hybrid(self) -> bool:
        """Tell whether the law is the hybrid one (virtual first, gradient after the switch)."""
        return self.law is ControlLaw.HYBRID

    @property
    def switch_potential(self) -> float:
        """Return the gradient potential [m^4] below which the hybrid law switches."""
        return self.switch_margin * (self.critical_value or 0.0)

    @property
    def unicycle(self) -> bool:
        """Tell whether the robots are unicycles (the hand points are controlled)."""
        return self.kinematics is Kinematics.UNICYCLE

    @property
    def virtual_index(self) -> int | None:
        """0-based virtual agent for the virtual (and hybrid) law, None for the gradient law."""
        return self.virtual_agent if self.law is not ControlLaw.GRADIENT else None

    @property
    def target_d2(self) -> np.ndarray:
        """``(6,)`` squared lengths the law drives to [m^2]: D^2 (virtual, hybrid) or d^2."""
        if self.virtual_index is not None:
            return virtual_squared_distances(self.d2, self.alpha, self.virtual_agent)
        return np.array(self.d2, dtype=float)

    @property
    def metric(self) -> np.ndarray:
        """Diagonal gain multipliers of the state (p1x p1y ... p4y [z]): ``(8,)`` or ``(9,)``."""
        g = np.repeat(np.asarray(self.agent_gains, dtype=float), 2)
        return np.append(g, self.virtual_gain) if self.virtual_index is not None else g

    @property
    def scale(self) -> float:
        """Return the formation size [m]: root mean square of the desired distances."""
        return float(np.sqrt(np.mean(self.d2)))

    @property
    def shortest_distance(self) -> float:
        """Return the shortest desired distance [m]: tolerances and alpha scale with it."""
        return float(np.sqrt(np.min(self.d2)))

    def with_law(self, law: ControlLaw) -> 'FormationSpec':
        """Return the same formation under another law."""
        return replace(self, law=ControlLaw(law))


@dataclass(frozen=True)
class SimSettings:
    """What the simulator (and the centralised model) needs beyond :class:`FormationSpec`."""

    initial_positions: np.ndarray | None     # (4, 2) [m; world frame]; None: not given
    headings: np.ndarray = field(default_factory=lambda: np.zeros(4))  # (4,) [rad]
    initial_virtual_z: float = 1.0           # [m], nonzero
    dt: float = 0.01                         # [s]
    max_steps: int = 20000
    convergence_tolerance: float = 1e-3      # [m] on max |d_ij(p) - d_ij|; 0 disables
    #: True when ``convergence_tolerance`` was computed (:data:`DEFAULT_TOLERANCE_RTOL`).
    default_tolerance: bool = False
    #: Set when the tolerance was raised to what the law can reach (rounded distances).
    tolerance_warning: str | None = field(default=None, compare=False)
    lockstep: bool = True
    rate_hz: float = 100.0                   # [Hz] wall-clock rate in real-time mode
    command_timeout: float = 0.2             # [s wall] older commands count as zero velocity
    seed: int = 0
    measurement_noise: float = 0.0           # sigma / formation size
    measurement_drop: float = 0.0            # probability, real time only
    measurement_delay: float = 0.0           # [s wall], real time only
    measurement_jitter: float = 0.0          # [s wall], real time only
    publish_poses: bool = False              # poses for pose_bridge instead of measurements


@dataclass(frozen=True)
class FormationConfig:
    """A whole validated scenario."""

    spec: FormationSpec
    sim: SimSettings


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _float(raw: Mapping[str, Any], key: str, *, positive: bool = False,
           nonneg: bool = False, nonzero: bool = False) -> float:
    v = raw[key]
    if not _is_number(v):
        raise ConfigError(f'{key}: expected a number, got {v!r}')
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(f'{key}: must be finite, got {v!r}')
    if positive and x <= 0.0:
        raise ConfigError(f'{key}: must be > 0, got {v!r}')
    if nonneg and x < 0.0:
        raise ConfigError(f'{key}: must be >= 0, got {v!r}')
    if nonzero and x == 0.0:
        raise ConfigError(f'{key}: must be nonzero, got {v!r}')
    return x


def _vector(raw: Mapping[str, Any], key: str, n: int, *, positive: bool = False) -> np.ndarray:
    v = raw[key]
    if isinstance(v, (str, bytes)) or not hasattr(v, '__len__'):
        raise ConfigError(f'{key}: expected a list of {n} numbers, got {v!r}')
    vals = list(v)
    if len(vals) != n:
        raise ConfigError(f'{key}: expected {n} values, got {len(vals)}: {vals!r}')
    for x in vals:
        if not _is_number(x):
            raise ConfigError(f'{key}: expected numbers, got {x!r} in {vals!r}')
        if not math.isfinite(float(x)):
            raise ConfigError(f'{key}: values must be finite, got {x!r} in {vals!r}')
        if positive and float(x) <= 0.0:
            raise ConfigError(f'{key}: values must be > 0, got {x!r} in {vals!r}')
    return np.array([float(x) for x in vals])


def _int(raw: Mapping[str, Any], key: str, lo: int | None = None, hi: int | None = None) -> int:
    v = raw[key]
    if isinstance(v, bool) or not (isinstance(v, (int, np.integer))
                                   or (isinstance(v, float) and v.is_integer())):
        raise ConfigError(f'{key}: expected an integer, got {v!r}')
    x = int(v)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        rng = f'{lo}..{hi}' if hi is not None else f'>= {lo}'
        raise ConfigError(f'{key}: must be in {rng}, got {v!r}')
    return x


def _bool(raw: Mapping[str, Any], key: str) -> bool:
    v = raw[key]
    if not isinstance(v, (bool, np.bool_)):
        raise ConfigError(f'{key}: expected true or false, got {v!r}')
    return bool(v)


def parse_spec(raw: Mapping[str, Any]) -> FormationSpec:
    """Validate the formation keys of ``raw`` (missing keys take their defaults)."""
    raw = {**{k: v for k, v in KNOWN_KEYS.items() if v is not None}, **_present(raw)}
    has_sq = 'desired_squared_distances' in raw
    has_d = 'desired_distances' in raw
    if has_sq == has_d:
        which = 'both' if has_sq else 'neither'
        raise ConfigError('desired_squared_distances / desired_distances: give exactly one '
                          f'(six values in edge order 12 13 14 23 24 34), got {which}')
    if has_sq:
        key = 'desired_squared_distances'
        d2 = _vector(raw, key, 6, positive=True)
        rounding = rounding_of(d2, squared=True)
    else:
        key = 'desired_distances'
        given = _vector(raw, key, 6, positive=True)
        d2 = given ** 2
        rounding = rounding_of(given, squared=False)
    try:
        realizability = check_realizable(d2, key, rounding, _least_squares_residual)
    except RealizabilityError as err:
        raise ConfigError(str(err)) from None
    # default alpha: the formation's size.  Measured on 60 random shapes: the kappa-minimising
    # alpha is a median 0.92 x the size, and kappa at the size is a median 1.01 x (90 %:
    # 1.07 x) the best.  The paper's example sets alpha: 1 itself.
    alpha = (_float(raw, 'alpha', positive=True) if 'alpha' in raw
             else float(np.sqrt(np.mean(d2))))
    gain = _float(raw, 'gain', positive=True)
    law_raw = raw['control_law']
    try:
        law = ControlLaw(law_raw)
    except ValueError:
        raise ConfigError(
            f"control_law: expected 'virtual', 'gradient' or 'hybrid', got {law_raw!r}") from None
    virtual_agent = _int(raw, 'virtual_agent', 1, 4) - 1
    agent_gains = tuple(float(g) for g in _vector(raw, 'agent_gains', 4, positive=True))
    virtual_gain = _float(raw, 'virtual_gain', positive=True)
    kinematics = _kinematics(raw)
    max_turn_rate = _float(raw, 'max_turn_rate', nonneg=True)
    if max_turn_rate > 0 and kinematics is not Kinematics.UNICYCLE:
        raise ConfigError(f'max_turn_rate: {max_turn_rate!r} applies to kinematics: unicycle '
                          f'only (this is {kinematics.value}); remove it or set it to 0')
    spec = FormationSpec(d2=d2, alpha=alpha, law=law, gain=gain, virtual_agent=virtual_agent,
                         input_warning=realizability.warning, agent_gains=agent_gains,
                         virtual_gain=virtual_gain, kinematics=kinematics,
                         max_speed=_float(raw, 'max_speed', nonneg=True),
                         max_turn_rate=max_turn_rate,
                         hand_offset=_float(raw, 'hand_offset', positive=True))
    if law is not ControlLaw.GRADIENT:
        _check_virtual_base(spec, key)
    if law is ControlLaw.HYBRID:
        spec = _hybrid(spec, raw)
    return spec


def _hybrid(spec: FormationSpec, raw: Mapping[str, Any]) -> FormationSpec:
    """Resolve the hybrid law's switch: its margin and c* (given, or searched here)."""
    margin = _float(raw, 'switch_margin', positive=True)
    if margin > 1.0:
        raise ConfigError(f'switch_margin: must be in (0, 1] (a fraction of c*), got {margin!r}')
    c_star = (_float(raw, 'critical_value', positive=True) if 'critical_value' in raw
              else None)
    return with_hybrid(spec, margin, c_star)


def with_hybrid(spec: FormationSpec, switch_margin: float | None = None,
                critical_value: float | None = None) -> FormationSpec:
    """
    Return ``spec`` under the hybrid law, c* given or searched (:mod:`.critical`, cached).

    Raises a one-line :class:`ConfigError` when the search finds no incorrect critical point
    (the switch would certify nothing).
    """
    if critical_value is None:
        from .critical import find_critical_points   # local: only the hybrid law needs it

        search = find_critical_points(spec.d2)
        critical_value = search.critical_value
        if critical_value is None:
            raise ConfigError(
                f'control_law: hybrid needs an incorrect critical point of the gradient '
                f'potential to switch below, and none was found from {search.starts} starts; '
                'use control_law: virtual')
    margin = spec.switch_margin if switch_margin is None else switch_margin
    return replace(spec, law=ControlLaw.HYBRID, switch_margin=margin,
                   critical_value=critical_value)


def _least_squares_residual(d2: np.ndarray) -> float:
    """Residual [m] of the gradient law's fit: the least-squares planar shape."""
    from .model import law_fit   # local: model imports this module

    return law_fit(FormationSpec(d2=np.asarray(d2, dtype=float), law=ControlLaw.GRADIENT))[2]


def _kinematics(raw: Mapping[str, Any]) -> Kinematics:
    value = raw['kinematics']
    try:
        return Kinematics(value)
    except ValueError:
        raise ConfigError(f"kinematics: expected 'single_integrator' or 'unicycle', "
                          f'got {value!r}') from None


#: The virtual targets D^2 = d^2 + alpha^2 are stored in doubles: alpha beyond this many times
#: the shortest desired distance leaves d^2 fewer than six significant digits in D^2
#: (relative rounding eps alpha^2 / d_min^2 > 1e-6), far less than the planar check needs.
ALPHA_MAX_FACTOR = float(np.sqrt(1e-6 / np.finfo(float).eps))


def _check_virtual_base(spec: FormationSpec, key: str) -> None:
    """
    Refuse a virtual law that cannot work: a flat virtual tetrahedron, or an alpha too large.

    The virtual tetrahedron with apex ``virtual_agent`` is flat when the other three agents
    are collinear, exactly or to within rounding (its lambda_min is then zero to working
    precision for any alpha); the message names the agents that would work.
    """
    d_min = spec.shortest_distance
    if spec.alpha > ALPHA_MAX_FACTOR * d_min:
        raise ConfigError(
            f'alpha: {spec.alpha!r} m makes d^2 + alpha^2 lose the desired distances to '
            f'rounding (bound: {ALPHA_MAX_FACTOR:.3g} x the shortest distance = '
            f'{ALPHA_MAX_FACTOR * d_min:.3g} m); choose alpha near the formation size '
            f'({spec.scale:.3g} m)')
    from .analysis import recommend, working_virtual_agents   # local: analysis imports us

    base = next(t for t in TRIANGLES if spec.virtual_agent not in t)
    working, ratios = working_virtual_agents(spec)
    if spec.virtual_agent in working and not triangle_is_degenerate(spec.d2, base):
        return
    labels = ' '.join(str(v + 1) for v in base)
    how = ('collinear' if triangle_is_degenerate(spec.d2, base) else
           f'collinear to within rounding (lambda_min/lambda_max = '
           f'{ratios[spec.virtual_agent]:.1g} for any alpha)')
    if working:
        rec = recommend(spec)
        others = (f'virtual agents that work: {", ".join(str(v + 1) for v in working)} '
                  f'(best: virtual_agent: {rec.virtual_agent + 1}, alpha: {rec.alpha:.4g})')
    else:
        others = 'no agent works (the formation is nearly collinear)'
    raise ConfigError(
        f'virtual_agent: {spec.virtual_agent + 1} is degenerate for the virtual law: agents '
        f'{labels} are {how}, so its virtual tetrahedron is flat; {others}')


def _present(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Drop keys whose value is None (ROS reports unset parameters as None)."""
    return {k: v for k, v in raw.items() if v is not None}


def check_known_keys(keys: Iterable[str]) -> None:
    """
    Raise a one-line :class:`ConfigError` for the first key no node of the formation reads.

    Known are :data:`KNOWN_KEYS`, :data:`RUNTIME_KEYS` and QoS overrides of the control
    topics (``qos_overrides``, nested or flattened as rcl gives them; rclpy checks those).
    """
    for k in sorted(keys):
        if k == 'qos_overrides' or k.startswith('qos_overrides.'):
            continue
        if k not in KNOWN_KEYS and k not in RUNTIME_KEYS:
            raise ConfigError(f'{k}: unknown key (known: {", ".join(sorted(KNOWN_KEYS))})')


#: The default ``convergence_tolerance``, relative to the shortest desired distance.
DEFAULT_TOLERANCE_RTOL = 1e-4
#: An explicit tolerance above this fraction of the shortest desired distance gets a warning
#: (:func:`tolerance_warnings`), above :data:`TOLERANCE_MAX_RTOL` it is refused: a formation
#: with an edge that far off is not the formation asked for.
TOLERANCE_WARN_RTOL = 0.01
TOLERANCE_MAX_RTOL = 0.1


def default_tolerance(spec: FormationSpec) -> float:
    """Return the default convergence tolerance [m]: 1e-4 x the shortest desired distance."""
    return DEFAULT_TOLERANCE_RTOL * spec.shortest_distance


def tolerance_warnings(spec: FormationSpec, tolerance: float) -> list[str]:
    """Warn about a tolerance above 1 % of the shortest desired distance (one line)."""
    d_min = spec.shortest_distance
    if tolerance > TOLERANCE_WARN_RTOL * d_min:
        return [f'convergence_tolerance: {tolerance:.3g} m is {tolerance / d_min:.1%} of the '
                f'shortest desired distance ({d_min:.3g} m): "converged" then allows an edge '
                f'that far off (the default is {DEFAULT_TOLERANCE_RTOL:g} x, '
                f'{default_tolerance(spec):.3g} m)']
    return []


def _tolerance(merged: Mapping[str, Any], spec: FormationSpec) -> tuple[float, bool]:
    if 'convergence_tolerance' not in merged:
        return default_tolerance(spec), True
    tol = _float(merged, 'convergence_tolerance', nonneg=True)
    d_min = spec.shortest_distance
    if tol > TOLERANCE_MAX_RTOL * d_min:
        raise ConfigError(
            f'convergence_tolerance: {merged["convergence_tolerance"]!r} m is '
            f'{tol / d_min:.3g} x the shortest desired distance ({d_min:.3g} m), above the '
            f'bound {TOLERANCE_MAX_RTOL:g} x: the formation would count as converged with an '
            f'edge that far off; leave it out for the default ({default_tolerance(spec):.3g} m)')
    return tol, False


def parse(raw: Mapping[str, Any], *, strict: bool = True,
          positions_required: bool = True) -> FormationConfig:
    """
    Validate a whole scenario dict (the merged ``ros__parameters`` of one node).

    :param raw: key -> value, as read from YAML or from ROS parameters.
    :param strict: reject keys not in :data:`KNOWN_KEYS` (typos such as ``alfa``).
    :param positions_required: refuse a scenario without ``initial_positions`` (the
        analysis tools pass False: they need only the formation).
    """
    if strict:
        check_known_keys(raw)
    spec = parse_spec(raw)
    merged = {**{k: v for k, v in KNOWN_KEYS.items() if v is not None}, **_present(raw)}
    if 'initial_positions' in merged:
        p0 = _vector(merged, 'initial_positions', 8).reshape(4, 2)
    elif positions_required:
        raise ConfigError('initial_positions: required (8 values x1 y1 ... x4 y4, world frame)')
    else:
        p0 = None
    tolerance, tolerance_is_default = _tolerance(merged, spec)
    from .model import fit_tolerance   # local: model imports this module
    tolerance, tolerance_warning = fit_tolerance(spec, tolerance)
    headings = _vector(merged, 'headings', 4)
    if 'initial_virtual_z' in merged:
        z0 = _float(merged, 'initial_virtual_z', nonzero=True)
    else:
        z0 = spec.alpha
    sim = SimSettings(
        initial_positions=p0,
        headings=headings,
        initial_virtual_z=z0,
        dt=_float(merged, 'dt', positive=True),
        max_steps=_int(merged, 'max_steps', 1),
        convergence_tolerance=tolerance,
        default_tolerance=tolerance_is_default,
        tolerance_warning=tolerance_warning,
        lockstep=_bool(merged, 'lockstep'),
        rate_hz=_float(merged, 'rate_hz', positive=True),
        command_timeout=_float(merged, 'command_timeout', positive=True),
        seed=_int(merged, 'seed', 0),
        measurement_noise=_float(merged, 'measurement_noise', nonneg=True),
        measurement_drop=_float(merged, 'measurement_drop', nonneg=True),
        measurement_delay=_float(merged, 'measurement_delay', nonneg=True),
        measurement_jitter=_float(merged, 'measurement_jitter', nonneg=True),
        publish_poses=_bool(merged, 'publish_poses'),
    )
    if sim.measurement_drop >= 1.0:
        raise ConfigError(f'measurement_drop: must be in [0, 1), got {sim.measurement_drop!r}')
    if sim.measurement_jitter > sim.measurement_delay:
        raise ConfigError(f'measurement_jitter: must not exceed measurement_delay '
                          f'({sim.measurement_delay!r}), got {sim.measurement_jitter!r}')
    if sim.publish_poses and sim.measurement_delay > 0:
        raise ConfigError('measurement_delay: delays the measurements, which publish_poses '
                          'replaces by poses; set one of them to 0 / false')
    if sim.lockstep and (sim.measurement_drop > 0 or sim.measurement_delay > 0):
        raise ConfigError('measurement_drop / measurement_delay: real-time mode only (lockstep '
                          'is the deterministic reference); set lockstep: false')
    return FormationConfig(spec=spec, sim=sim)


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
                    + ' (write every value as an integer or every value with a decimal point)')


def _read_yaml(path: str) -> Any:
    """
    Parse a YAML file as rcl does (:mod:`.rosyaml`: ``1e-9`` is a double, ``'1'`` text).

    Unreadable or malformed files raise a one-line :class:`ConfigError`.
    """
    import yaml  # local import: only file-reading tools need PyYAML

    from . import rosyaml

    try:
        with open(path, encoding='utf-8') as fh:
            return rosyaml.load(fh)
    except rosyaml.EmptyValueError as err:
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


@dataclass(frozen=True)
class BridgeSettings:
    """What the pose bridge needs: the robots' kinematics, the pose topics, the timeout."""

    kinematics: Kinematics
    hand_offset: float                      # [m], unicycles
    pose_topics: tuple[str, ...] | None     # four topics, or None for NS/robot_<i>/pose
    pose_timeout: float                     # [s, node clock], > 0


def parse_bridge(raw: Mapping[str, Any]) -> BridgeSettings:
    """Validate the keys the pose bridge reads (one-line :class:`ConfigError` otherwise)."""
    merged = {**{k: v for k, v in KNOWN_KEYS.items() if v is not None}, **_present(raw)}
    kinematics = _kinematics(merged)
    topics = merged.get('pose_topics')
    if topics is not None:
        if (isinstance(topics, str) or not hasattr(topics, '__len__') or len(topics) != 4
                or not all(isinstance(t, str) and t.strip() for t in topics)):
            raise ConfigError(f'pose_topics: expected 4 topic names (robots 1..4), '
                              f'got {topics!r}')
        if len(set(topics)) != 4:
            raise ConfigError(f'pose_topics: each robot needs its own topic, got {topics!r}')
        topics = tuple(str(t) for t in topics)
    return BridgeSettings(kinematics, _float(merged, 'hand_offset', positive=True), topics,
                          _float(merged, 'pose_timeout', positive=True))


@dataclass(frozen=True)
class AgentSettings:
    """What one agent node needs: the formation, its step and the initial z."""

    spec: FormationSpec
    dt: float                  # [s], the simulator's step (z is integrated with it)
    initial_virtual_z: float   # [m], nonzero
    lockstep: bool
    input_timeout: float = 0.5  # [s wall]; real time: stale z -> zero command; 0 disables


def parse_agent(raw: Mapping[str, Any]) -> AgentSettings:
    """Validate the keys an agent node reads (simulator-only keys are ignored)."""
    spec = parse_spec(raw)
    merged = {**{k: v for k, v in KNOWN_KEYS.items() if v is not None}, **_present(raw)}
    z0 = (_float(merged, 'initial_virtual_z', nonzero=True)
          if 'initial_virtual_z' in merged else spec.alpha)
    return AgentSettings(spec, _float(merged, 'dt', positive=True), z0,
                         _bool(merged, 'lockstep'),
                         _float(merged, 'input_timeout', nonneg=True))


def load(path: str, node_names: tuple[str, ...] = ('/simulator',),
         strict: bool = True, positions_required: bool = True) -> FormationConfig:
    """:func:`load_yaml` then :func:`parse`: the validated scenario of one node."""
    return parse(load_yaml(path, node_names), strict=strict,
                 positions_required=positions_required)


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


def live_value(key: str, value: Any) -> Any:
    """
    Validate the value of a live key on its own (no Euler check); return it converted.

    Raises :class:`ConfigError` (one line) for a read-only key or a bad value.
    """
    if key not in LIVE_KEYS:
        raise ConfigError(f'{key}: read-only while the node runs')
    raw = {key: value}
    if key == 'agent_gains':
        return tuple(float(g) for g in _vector(raw, key, 4, positive=True))
    if key == 'input_timeout':
        return _float(raw, key, nonneg=True)
    return _float(raw, key, positive=True)   # gain, virtual_gain, command_timeout


def apply_live(settings: AgentSettings, key: str, value: Any) -> AgentSettings:
    """
    Validate a live change of ``key`` on an agent; return its new settings.

    ``gain``, ``agent_gains`` and ``virtual_gain`` are checked as at start-up (positive,
    finite) and against the explicit-Euler bound with the agent's ``dt``; of ``agent_gains``
    (a 4-list) each agent applies its own entry.  Raises :class:`ConfigError`, or
    ``StabilityError`` past the bound, with a one-line reason; the old settings stay.
    """
    from .model import config_warnings   # local: model imports this module

    v = live_value(key, value)
    if key == 'input_timeout':
        return replace(settings, input_timeout=v)
    if key not in ('gain', 'virtual_gain', 'agent_gains'):
        return settings                   # command_timeout: the simulator's
    spec = replace(settings.spec, **{key: v})
    config_warnings(spec, settings.dt, conditioning=False)  # StabilityError past the bound
    return replace(settings, spec=spec)


def scenario_of(spec: FormationSpec, dt: float, lockstep: bool,
                initial_virtual_z: float) -> dict[str, Any]:
    """Return the values of :data:`SCENARIO_KEYS` a node runs with (JSON-ready)."""
    return {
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
        'kinematics': spec.kinematics.value,
        'max_speed': spec.max_speed,
        'max_turn_rate': spec.max_turn_rate,
        'hand_offset': spec.hand_offset,
        'switch_margin': spec.switch_margin,
        'critical_value': spec.critical_value,
    }


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or isinstance(b, str):
        return a == b
    try:
        return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                                rtol=1e-12, atol=0.0))
    except (TypeError, ValueError):
        return a == b


def first_difference(mine: Mapping[str, Any],
                     theirs: Mapping[str, Any]) -> tuple[str, Any, Any] | None:
    """
    Find the first of :data:`SCENARIO_KEYS` on which two scenarios differ, with both values.

    The virtual-law keys (``virtual_agent``, ``alpha``, ``initial_virtual_z``,
    ``virtual_gain``) are compared only when both run the virtual law.
    """
    virtual = (mine.get('control_law') in ('virtual', 'hybrid')
               and theirs.get('control_law') in ('virtual', 'hybrid'))
    hybrid = mine.get('control_law') == 'hybrid' and theirs.get('control_law') == 'hybrid'
    for key in SCENARIO_KEYS:
        if not virtual and key in ('virtual_agent', 'alpha', 'initial_virtual_z',
                                   'virtual_gain'):
            continue
        if not hybrid and key in ('switch_margin', 'critical_value'):
            continue
        a, b = mine.get(key), theirs.get(key)
        if not _same(a, b):
            return key, a, b
    return None
