"""
The key table: every parameter of the system, once, and its generic reader (numpy, no ROS).

One :class:`Key` record per key holds everything the rest of the system needs to know about
it: its ROS type (as rcl types it), its default or how an absent value is derived, its unit,
the checks a value must pass, a description, the nodes that read it, where it may change on
a running node (``live``), and whether it is part of the scenario that every node of one
formation must agree on.  Everything else is derived from :data:`KEYS`:

* the unknown-key check (:func:`check_known_keys`) of ``check_config`` and every node;
* the generic reader :func:`read` that :mod:`.settings` uses (types, counts, ranges,
  choices, one-line errors);
* the ``ParameterDescriptor`` every node declares (``params.py``: type, range, read-only);
* live-set validation (which keys a node accepts while it runs);
* the scenario-consistency check (:data:`SCENARIO_KEYS`, compared in table order);
* the key table of ``docs/configuration.md`` (:mod:`.keydocs` writes it; a test fails when
  the file and the table disagree).

Adding a key is one record here plus the code that uses its value (see
``docs/development.md``, "Adding a key").

Why one module over 450 lines: the table is the one place every key is spelled, with the
reader that applies its records; split, a key's record and its checks would live apart.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import sys
from typing import Any, Iterable, Mapping

import numpy as np

from .errors import ConfigError
from .kinematics import Kinematics
from .laws import ControlLaw
from .safety import ESCAPE_TEXT, ESCAPES

__all__ = ['AGENT', 'ALL_NODES', 'BRIDGE', 'KEYS', 'Key', 'RECORDER', 'SCENARIO_KEYS',
           'SIMULATOR', 'check_known_keys', 'defaults', 'key', 'live_keys', 'node_keys', 'read']

#: The node kinds of a formation (``nodes`` and ``live`` of a key name them).
SIMULATOR, AGENT, BRIDGE, RECORDER = 'simulator', 'agent', 'pose_bridge', 'recorder'
ALL_NODES = (SIMULATOR, AGENT, BRIDGE, RECORDER)

#: The largest double: ranges ``[0, DOUBLE_MAX]`` are "non-negative" in a ROS descriptor.
DOUBLE_MAX = sys.float_info.max
INT32_MAX = 2 ** 31 - 1

#: Value checks a key can carry (strictness a closed ROS range cannot express).
CHECKS = ('positive', 'nonneg', 'nonzero')


@dataclass(frozen=True)
class Key:
    """
    One parameter: its type, default, unit, checks, readers and role.

    :ivar name: the parameter name.
    :ivar ros_type: rcl's type: ``double``, ``double_array``, ``integer``, ``bool``, ``string`` or
        ``string_array`` (integers are accepted wherever a double is expected).
    :ivar default: the value an absent key takes; None when it is required, optional or
        derived (then :attr:`derived` says how).
    :ivar derived: for a key without a fixed default: how its value is found when absent
        (``'required'`` for a key that must be given).
    :ivar unit: the unit of the value (``''``: dimensionless or not a quantity).
    :ivar description: one line, used by the descriptors and the docs.
    :ivar nodes: the nodes that read it (a tool reads the simulator's view).
    :ivar live: the nodes on which it may change while running (``ros2 param set``).
    :ivar scenario: part of the scenario every node announces: ``'always'``, or the laws it
        matters for (``'virtual'``: virtual, hybrid, lifted; ``'hybrid'``: hybrid, lifted);
        ``''`` if not.
    :ivar check: ``positive`` (> 0), ``nonneg`` (>= 0) or ``nonzero``, applied to a number
        or to every element of an array; ``''``: none.
    :ivar size: the element count of an array key (None: any).
    :ivar lo: lower end of an integer's range, or of a double's descriptor range.
    :ivar hi: its upper end (None: open).
    :ivar choices: the values a string key may take.
    :ivar builtin: declared by rclpy itself (``use_sim_time``), not by the nodes.
    :ivar group: the docs' section the key is listed under.
    """

    name: str
    ros_type: str
    default: Any = None
    derived: str = ''
    unit: str = ''
    description: str = ''
    nodes: tuple[str, ...] = (SIMULATOR,)
    live: tuple[str, ...] = ()
    scenario: str = ''
    check: str = ''
    size: int | None = None
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    builtin: bool = False
    group: str = 'formation'

    def __post_init__(self) -> None:
        """Refuse a malformed record (a programming error, caught by the first import)."""
        assert self.ros_type in ('double', 'double_array', 'integer', 'bool', 'string',
                                 'string_array'), self
        assert self.check in ('',) + CHECKS, self
        assert set(self.nodes) <= set(ALL_NODES) and set(self.live) <= set(self.nodes), self
        assert self.scenario in ('', 'always', 'virtual', 'hybrid'), self
        assert self.default is not None or self.derived, f'{self.name}: default or derived'

    def descriptor_range(self) -> tuple[float, float] | None:
        """Return the closed range a ROS descriptor carries (None: no range)."""
        if self.ros_type == 'integer' and self.lo is not None:
            return (self.lo, INT32_MAX if self.hi is None else self.hi)
        if self.ros_type != 'double':
            return None
        if self.lo is not None:
            return (self.lo, DOUBLE_MAX if self.hi is None else self.hi)
        if self.check in ('positive', 'nonneg'):
            return (0.0, DOUBLE_MAX)
        return None


def _k(name: str, type_: str, default: Any = None, **kw: Any) -> Key:
    return Key(name, type_, default, **kw)


_SIM, _AG, _BR, _REC = SIMULATOR, AGENT, BRIDGE, RECORDER
_FORMATION = (_SIM, _AG)
_LAWS = tuple(law.value for law in ControlLaw)
_KINEMATICS = tuple(k.value for k in Kinematics)

#: Every key, in the order the docs list them and the scenario check compares them.
KEYS: tuple[Key, ...] = (
    # --- the formation and the law (simulator and agents) ------------------------------------
    _k('desired_squared_distances', 'double_array', derived='one of the two required',
       unit='m^2', size=6, check='positive', nodes=_FORMATION, scenario='always',
       description='d_ij^2, 6 values, edges 12 13 14 23 24 34'),
    _k('desired_distances', 'double_array', derived='one of the two required', unit='m',
       size=6, check='positive', nodes=_FORMATION,
       description='d_ij, 6 values, edges 12 13 14 23 24 34 (instead of squared)'),
    _k('control_law', 'string', 'virtual', choices=_LAWS, nodes=(_SIM, _AG, _REC),
       scenario='always',
       description="'virtual' (Park et al.), 'gradient' (Krick et al.), 'hybrid' (virtual "
                   "until the gradient potential is below switch_margin x c*) or 'lifted' "
                   '(gradient first, lifted to the virtual law if it stalls above that level '
                   "with no pair within the safety filter's reach r*, the gradient law for good "
                   "below it; docs/safety.md) or 'aligned' (each agent moves to its place in "
                   'the least-squares fit of the shape to what it sees; gain in 1/s; '
                   'docs/analysis.md)'),
    _k('virtual_agent', 'integer', 4, lo=1, hi=4, nodes=_FORMATION, scenario='virtual',
       description='agent 1..4 carrying the virtual coordinate (paper: 4)'),
    _k('alpha', 'double', derived="the formation's size (rms d_ij)", unit='m',
       check='positive', nodes=_FORMATION, scenario='virtual',
       description='virtual tetrahedron height, > 0'),
    _k('dt', 'double', 0.01, unit='s', check='positive', nodes=_FORMATION, scenario='always',
       description='integration step, > 0; dt*gain*lambda_max < 2 required'),
    _k('lockstep', 'bool', True, nodes=_FORMATION, scenario='always',
       description='true: deterministic lockstep; false: fixed-rate real time'),
    _k('initial_virtual_z', 'double', derived='alpha', unit='m', check='nonzero',
       nodes=_FORMATION, scenario='virtual',
       description='initial virtual coordinate p_4z(0), nonzero'),
    _k('gain', 'double', 1.0, unit='1/(m^2 s)', check='positive', nodes=_FORMATION,
       live=(_AG,), scenario='always', description='scalar gain multiplying the law, > 0'),
    _k('agent_gains', 'double_array', (1.0, 1.0, 1.0, 1.0), size=4, check='positive',
       nodes=_FORMATION, live=(_AG,), scenario='always',
       description="each agent's own extra gain, 4 values > 0 (a diagonal metric: the same "
                   'equilibria and stability types, other convergence rates)'),
    _k('virtual_gain', 'double', 1.0, check='positive', nodes=_FORMATION, live=(_AG,),
       scenario='virtual', description="the virtual agent's extra gain on the rate of z, > 0"),
    _k('preconditioner', 'string', 'none', choices=('none', 'jacobi'), nodes=_FORMATION,
       scenario='always',
       description="'jacobi': each agent multiplies its input by the inverse of its own block "
                   "of the potential's Hessian at the target, built from its own measurements "
                   '(a positive definite metric: the same equilibria and stability types; '
                   'kappa about 2 on every shape measured, docs/safety.md); '
                   "'none': the law as it is"),
    # --- the robots ----------------------------------------------------------------------------
    _k('kinematics', 'string', 'single_integrator', choices=_KINEMATICS,
       nodes=(_SIM, _AG, _BR), scenario='always', group='robots',
       description="'single_integrator' (cmd_vel linear.x/y) or 'unicycle' (a "
                   'differential-drive base: linear.x and angular.z, the hand point is '
                   'controlled)'),
    _k('max_speed', 'double', 0.0, unit='m/s', check='nonneg', nodes=_FORMATION,
       scenario='always', group='robots',
       description='limit on the commanded speed (unicycle: |v|), one factor keeping the '
                   'direction; 0 = unlimited'),
    _k('max_turn_rate', 'double', 0.0, unit='rad/s', check='nonneg', nodes=_FORMATION,
       scenario='always', group='robots',
       description='unicycle only: limit on |angular.z|, the same one factor; 0 = unlimited'),
    _k('hand_offset', 'double', 0.1, unit='m', check='positive', nodes=(_SIM, _AG, _BR),
       scenario='always', group='robots',
       description='unicycle only: distance l > 0 of the controlled hand point ahead of the '
                   'robot centre'),
    # --- safety: robots that never touch ------------------------------------------------------
    _k('safety_distance', 'double', 0.0, unit='m', check='nonneg', nodes=_FORMATION,
       scenario='always', group='safety',
       description='no two controlled points closer than this: every agent filters its own '
                   'command (barrier certificates, docs/safety.md); 0 = off; below the '
                   'shortest desired distance'),
    _k('safety_gain', 'double', 40.0, unit='1/s', check='positive', nodes=_FORMATION,
       scenario='always', group='safety',
       description="the barrier's gamma: a pair's |r|^2 - D^2 shrinks by at most gamma dt "
                   'per step; safety_gain * dt <= 1'),
    _k('deadlock_escape', 'string', 'orbit', choices=ESCAPES, nodes=_FORMATION,
       scenario='always', group='safety',
       description='what an agent held by the filter does (docs/safety.md): ' + ESCAPE_TEXT),
    _k('deadlock_then', 'string_array', derived='none: a declared deadlock ends the run',
       choices=ESCAPES, nodes=_FORMATION, scenario='always', group='safety',
       description='the escapes every agent takes in turn, by itself, after each declared '
                   'deadlock (its watch starts again); a deadlock once none is left ends the '
                   'run (docs/safety.md)'),
    # --- delay: the loop's latency and each agent's own-motion compensation -------------------
    _k('delay_compensation', 'string', 'own_motion', choices=('own_motion', 'off'),
       nodes=_FORMATION, scenario='always', group='delay',
       description="'own_motion': each agent predicts its own controlled point (and a "
                   "unicycle's heading) over the loop's delay from its own commands and takes "
                   "its neighbours as measured against it (docs/robustness.md); 'off': the "
                   "paper's law as measured. No effect without a delay"),
    _k('loop_delay_steps', 'integer', 0, lo=0, nodes=_FORMATION, scenario='always',
       group='delay',
       description='lockstep only: a command answering step k is integrated at step k + '
                   'this (zero velocity before the first), a deterministic delayed loop; '
                   'z is not delayed; 0 = none'),
    _k('loop_delay', 'double', 0.0, unit='s', check='nonneg', nodes=(_AG,), live=(_AG,),
       group='delay',
       description='real time, where nothing reports the loop (pose bridge, real robots): '
                   'the whole loop delay, measurement age plus command latency, the agent '
                   "compensates; the simulator's loop report replaces it; below input_timeout"),
    # --- the hybrid law ------------------------------------------------------------------------
    _k('switch_margin', 'double', 0.9, check='positive', nodes=_FORMATION, scenario='hybrid',
       group='hybrid',
       description='hybrid: switch to the gradient law once v(p) < this x c*, in (0, 1]'),
    _k('critical_value', 'double', derived='searched at start-up', unit='m^4',
       check='positive', nodes=_FORMATION, scenario='hybrid', group='hybrid',
       description='hybrid: c*, the smallest incorrect critical value of the gradient '
                   'potential; searched by every node at start-up (0.2 s, deterministic) '
                   'unless given (analyze prints it: give it to pin it across hosts)'),
    _k('lift_window', 'double', 2.0, unit='s', check='positive', nodes=_FORMATION,
       scenario='hybrid', group='hybrid',
       description='lifted: the gradient law is stalled (and lifted to the virtual law) when '
                   'v has fallen by less than 1 % over this long above switch_margin x c*'),
    # --- the simulator: initial conditions and stopping ---------------------------------------
    _k('initial_positions', 'double_array', derived='required (simulator)', unit='m', size=8,
       group='simulator', description='x1 y1 ... x4 y4, world frame, 8 values'),
    _k('headings', 'double_array', (0.0, 0.0, 0.0, 0.0), unit='rad', size=4,
       group='simulator',
       description="each agent's local x-axis in the world, 4 values (hidden from agents)"),
    _k('max_steps', 'integer', 20000, lo=1, group='simulator', description='step limit, >= 1'),
    _k('convergence_tolerance', 'double', derived='1e-4 x the shortest desired distance',
       unit='m', check='nonneg', group='simulator',
       description='stop when max |d_ij(p) - d_ij| <= this (real time: and no agent held '
                   'for want of commands); 0 disables; above 1 % of the shortest d_ij warned, '
                   'above 10 % refused'),
    _k('rate_hz', 'double', 100.0, unit='Hz', check='positive', group='simulator',
       description='real-time mode: wall-clock step rate, > 0'),
    _k('realtime_priority', 'integer', 0, lo=0, hi=99, group='simulator',
       description='real-time mode: the simulator runs its loop at this SCHED_FIFO '
                   'priority, 0..99 (0: normal scheduling; not permitted: one info line, '
                   'normal scheduling); 10 held 400 Hz on two cores (docs/running.md)'),
    _k('command_timeout', 'double', 0.2, unit='s', check='positive', live=(_SIM,),
       group='simulator',
       description='real-time mode: commands older than this (node clock) count as zero'),
    _k('seed', 'integer', 0, lo=0, group='simulator',
       description='random seed of the simulator (noise, drops), >= 0'),
    _k('publish_poses', 'bool', False, nodes=(_SIM, _REC), group='simulator',
       description='publish each robot pose on robot_<i>/pose (for pose_bridge) instead of '
                   'the measurements'),
    # --- the world the simulator integrates --------------------------------------------------
    _k('world', 'string', 'kinematic', choices=('kinematic', 'mujoco'), group='world',
       description="'kinematic' (ideal kinematics, explicit Euler) or 'mujoco' (differential-"
                   'drive robots with wheels, mass and contacts; needs kinematics: unicycle; '
                   'docs/physics.md)'),
    _k('robot_radius', 'double', 0.105, unit='m', check='positive', group='world',
       description='mujoco: radius of each robot body (a TurtleBot3 Burger: about 0.105)'),
    _k('wheel_radius', 'double', 0.033, unit='m', check='positive', group='world',
       description='mujoco: wheel radius'),
    _k('wheel_track', 'double', 0.160, unit='m', check='positive', group='world',
       description='mujoco: distance between the two wheels'),
    _k('robot_mass', 'double', 1.0, unit='kg', check='positive', group='world',
       description='mujoco: mass of each robot'),
    _k('max_wheel_speed', 'double', 6.9, unit='rad/s', check='positive', group='world',
       description='mujoco: wheel-speed limit the set-points are clipped at (0.22 m/s and '
                   '2.84 rad/s need 6.7 and 6.9)'),
    _k('max_wheel_torque', 'double', 0.5, unit='N m', check='positive', group='world',
       description="mujoco: the wheel actuators' torque limit"),
    _k('wheel_gain', 'double', 0.2, unit='N m s/rad', check='positive', group='world',
       description="mujoco: the velocity actuators' gain (stiffness): torque = gain x "
                   'speed error, limited'),
    _k('friction', 'double', 1.0, check='positive', group='world',
       description='mujoco: sliding friction coefficient between the wheels and the floor'),
    _k('physics_timestep', 'double', 0.002, unit='s', check='positive', group='world',
       description='mujoco: the physics step; dt must be a whole number of them'),
    # --- simulated faults --------------------------------------------------------------------
    _k('measurement_noise', 'double', 0.0, check='nonneg', group='faults',
       description='Gaussian noise sigma on each measured coordinate, as a fraction of the '
                   'formation size (rms desired distance), >= 0'),
    _k('measurement_drop', 'double', 0.0, check='nonneg', lo=0.0, hi=1.0, group='faults',
       description='real-time mode: probability that a measurement message is dropped, '
                   'in [0, 1)'),
    _k('measurement_delay', 'double', 0.0, unit='s', check='nonneg', group='faults',
       description='real-time mode: delay of every measurement message (wall), >= 0'),
    _k('measurement_jitter', 'double', 0.0, unit='s', check='nonneg', group='faults',
       description='real-time mode: the delay varies uniformly by +- this, >= 0'),
    _k('command_delay', 'double', 0.0, unit='s', check='nonneg', group='faults',
       description='real-time mode: each command is integrated this much later than it '
                   "arrives (the robot's side of the loop), >= 0"),
    _k('command_jitter', 'double', 0.0, unit='s', check='nonneg', group='faults',
       description='real-time mode: the command delay varies uniformly by +- this, at most '
                   'command_delay; a command overtaken by a newer one is never integrated'),
    # --- agents and the pose bridge ------------------------------------------------------------
    _k('input_timeout', 'double', 0.5, unit='s', check='nonneg', nodes=(_SIM, _AG),
       live=(_AG,),
       group='agent',
       description='real-time mode: an agent whose measurements or virtual z are older than '
                   'this (node clock) commands zero velocity; 0 disables'),
    _k('pose_topics', 'string_array', derived='robot_<i>/pose in its namespace', size=4,
       nodes=(_BR,), group='agent',
       description='pose_bridge: the four geometry_msgs/PoseStamped topics (one world frame)'),
    _k('pose_timeout', 'double', 0.5, unit='s', check='positive', nodes=(_BR,), group='agent',
       description='pose_bridge: publish measurements only from poses received within this '
                   '(node clock), > 0'),
    # --- run-time keys (command line; allowed in a params file) --------------------------------
    _k('agent_id', 'integer', derived='required (agents)', lo=1, hi=4, nodes=(_AG,),
       group='runtime', description='this agent, 1..4 (namespace NS/agent_<id>)'),
    _k('summary_file', 'string', '', group='runtime',
       description='simulator: write the summary JSON here'),
    _k('trajectory_file', 'string', '', group='runtime',
       description='simulator: write the trajectory (CSV, or NPZ by extension) here'),
    _k('wall_timeout', 'double', 0.0, unit='s', check='nonneg', group='runtime',
       description='simulator: stop after this many wall seconds (steady clock); 0 = never'),
    _k('progress_period', 'double', 1.0, unit='s', check='nonneg', group='runtime',
       description='simulator: log progress every this many wall seconds; 0 = never'),
    _k('resend_period', 'double', 0.5, unit='s', check='nonneg', group='runtime',
       description='simulator: re-send a step nobody answered after this idle wall time '
                   '(lockstep; real time: step 0)'),
    _k('start_timeout', 'double', 30.0, unit='s', check='nonneg', group='runtime',
       description='simulator: give up if the agents are not up (real time: have not all '
                   'answered step 0) after this (wall); 0 = wait'),
    _k('marker_rate', 'double', 20.0, unit='Hz', check='nonneg', group='runtime',
       description='simulator: RViz markers per wall second (when subscribed); 0 = off'),
    _k('wait_for_recorder', 'bool', False, group='runtime',
       description='simulator: before step 0 wait until the recorder reports ready'),
    _k('foreign_publishers', 'string', 'warn', choices=('warn', 'hold'), group='runtime',
       nodes=_FORMATION,
       description='a publisher on a formation topic that is not one of the formation nodes, '
                   'or a second endpoint under one of their names, is logged and named in the '
                   'summary (warn); hold fails closed: step 0 waits for, and every agent is '
                   "held still while, a control topic carries anything but the formation's "
                   'own endpoints (anyone on the domain can then stop the formation)'),
    _k('video_file', 'string', '', group='runtime',
       description='simulator, world mujoco: render a top-down video of the run (.mp4, or a '
                   'folder of PNG frames); needs offscreen GL (EGL)'),
    _k('bag', 'string', '', nodes=(_REC,), group='runtime',
       description='recorder: write the rosbag2 (MCAP) into this new folder'),
    _k('use_sim_time', 'bool', False, nodes=ALL_NODES, builtin=True, group='runtime',
       description="every node: follow /clock (the simulator's step time); rclpy's own"),
)

_BY_NAME: dict[str, Key] = {k.name: k for k in KEYS}
assert len(_BY_NAME) == len(KEYS), 'a key is listed twice'

#: The scenario keys every node of one formation must agree on, in the order checked.
SCENARIO_KEYS: tuple[str, ...] = tuple(k.name for k in KEYS if k.scenario)


def key(name: str) -> Key:
    """Return the record of ``name`` (KeyError for a name not in the table)."""
    return _BY_NAME[name]


def node_keys(node: str, *, declared: bool = True) -> tuple[str, ...]:
    """Return the keys ``node`` reads, in table order (``declared``: without rclpy's own)."""
    return tuple(k.name for k in KEYS if node in k.nodes and not (declared and k.builtin))


def live_keys(node: str) -> frozenset[str]:
    """Return the keys that may change on a running ``node``."""
    return frozenset(k.name for k in KEYS if node in k.live)


def defaults() -> dict[str, Any]:
    """Return every key that has a fixed default, with it (lists as lists)."""
    return {k.name: list(k.default) if isinstance(k.default, tuple) else k.default
            for k in KEYS if k.default is not None}


def check_known_keys(keys: Iterable[str]) -> None:
    """
    Raise a one-line :class:`ConfigError` for the first key no node of the formation reads.

    Known are the keys of :data:`KEYS` and QoS overrides of the control topics
    (``qos_overrides``, nested or flattened as rcl gives them; rclpy checks those).
    """
    for k in sorted(keys):
        if k == 'qos_overrides' or k.startswith('qos_overrides.'):
            continue
        if k not in _BY_NAME:
            known = sorted(x.name for x in KEYS if x.group != 'runtime')
            raise ConfigError(f'{k}: unknown key (known: {", ".join(known)})')


# --- the generic reader ------------------------------------------------------------------------

def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _number(name: str, v: Any, check: str) -> float:
    if not _is_number(v):
        raise ConfigError(f'{name}: expected a number, got {v!r}')
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(f'{name}: must be finite, got {v!r}')
    if check == 'positive' and x <= 0.0:
        raise ConfigError(f'{name}: must be > 0, got {v!r}')
    if check == 'nonneg' and x < 0.0:
        raise ConfigError(f'{name}: must be >= 0, got {v!r}')
    if check == 'nonzero' and x == 0.0:
        raise ConfigError(f'{name}: must be nonzero, got {v!r}')
    return x


def _vector(name: str, v: Any, n: int | None, check: str) -> np.ndarray:
    if isinstance(v, (str, bytes)) or not hasattr(v, '__len__'):
        raise ConfigError(f'{name}: expected a list of {n} numbers, got {v!r}')
    vals = list(v)
    if n is not None and len(vals) != n:
        raise ConfigError(f'{name}: expected {n} values, got {len(vals)}: {vals!r}')
    for x in vals:
        if not _is_number(x):
            raise ConfigError(f'{name}: expected numbers, got {x!r} in {vals!r}')
        if not math.isfinite(float(x)):
            raise ConfigError(f'{name}: values must be finite, got {x!r} in {vals!r}')
        if check == 'positive' and float(x) <= 0.0:
            raise ConfigError(f'{name}: values must be > 0, got {x!r} in {vals!r}')
        if check == 'nonneg' and float(x) < 0.0:
            raise ConfigError(f'{name}: values must be >= 0, got {x!r} in {vals!r}')
    return np.array([float(x) for x in vals])


def _integer(name: str, v: Any, lo: float | None, hi: float | None) -> int:
    if isinstance(v, bool) or not (isinstance(v, (int, np.integer))
                                   or (isinstance(v, float) and v.is_integer())):
        raise ConfigError(f'{name}: expected an integer, got {v!r}')
    x = int(v)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        rng = f'{int(lo)}..{int(hi)}' if hi is not None else f'>= {int(lo)}'
        raise ConfigError(f'{name}: must be in {rng}, got {v!r}')
    return x


def _choice(name: str, v: Any, choices: tuple[str, ...]) -> str:
    if isinstance(v, str) and (not choices or v in choices):
        return v
    if not choices:
        raise ConfigError(f'{name}: expected a string, got {v!r}')
    quoted = [f"'{c}'" for c in choices]
    options = ', '.join(quoted[:-1]) + f' or {quoted[-1]}' if len(quoted) > 1 else quoted[0]
    raise ConfigError(f'{name}: expected {options}, got {v!r}')


def _strings(name: str, v: Any, n: int | None, choices: tuple[str, ...]) -> tuple[str, ...]:
    if (isinstance(v, str) or not hasattr(v, '__len__') or (n is not None and len(v) != n)
            or not all(isinstance(t, str) and t.strip() for t in v)):
        raise ConfigError(f"{name}: expected {n or 'a list of'} non-empty strings, got {v!r}")
    return tuple(_choice(name, str(t), choices) for t in v)


def read(raw: Mapping[str, Any], name: str) -> Any:
    """
    Return the validated value of key ``name`` in ``raw``, or its default.

    Numbers come back as float (int for integers), arrays as numpy arrays (tuples of str for
    string lists), None for an absent key without a fixed default.  Raises
    :class:`ConfigError` (one line naming the key and the value) for a bad value, and
    KeyError for a name that is not in the key table.
    """
    rec = key(name)
    v = raw.get(name)
    if v is None:
        v = rec.default
        if v is None:
            return None
    if rec.ros_type == 'double':
        return _number(name, v, rec.check)
    if rec.ros_type == 'double_array':
        return _vector(name, v, rec.size, rec.check)
    if rec.ros_type == 'integer':
        return _integer(name, v, rec.lo, rec.hi)
    if rec.ros_type == 'bool':
        if not isinstance(v, (bool, np.bool_)):
            raise ConfigError(f'{name}: expected true or false, got {v!r}')
        return bool(v)
    if rec.ros_type == 'string':
        return _choice(name, v, rec.choices)
    return _strings(name, v, rec.size, rec.choices)
