"""
Topic, node and frame names (the only place they are spelled).

A formation lives under an optional namespace ``NS`` (default: the root ``/``):

* the simulator is ``NS/simulator`` and agent ``i`` is ``NS/agent_<i>/agent``;
* every name below is *relative*: the simulator resolves ``agent_<i>/measurements`` and
  ``formation/virtual_z`` in ``NS``, an agent resolves ``measurements`` and ``cmd_vel`` in its
  own namespace ``NS/agent_<i>``.  The formation-wide topics (``formation/...``) sit one level
  above an agent, where a relative name cannot reach, so an agent resolves them in the
  formation namespace it derives from its own (:func:`formation_of_agent`); remapping the
  fully qualified name still works as usual;
* the simulated clock is ``/clock`` (ROS convention); ``run_formation.sh --namespace NS``
  remaps it to ``NS/clock`` for every node, so two formations keep separate clocks.

With no namespace, names are ``/agent_1/measurements``, ``/formation/virtual_z``, ...
"""

from __future__ import annotations

__all__ = [
    'AGENT_NODE_NAME', 'CLOCK', 'CMD_VEL', 'EDGE_POTENTIAL', 'LOOP', 'MARKERS', 'MEASUREMENTS',
    'SCENARIO',
    'SIM_NODE_NAME', 'STATE', 'SUMMARY', 'VIRTUAL_Z', 'WORLD_FRAME', 'agent_namespace',
    'agent_topic', 'body_frame', 'cmd_vel_topic', 'formation_namespace', 'formation_of_agent',
    'measurements_topic', 'node_name', 'parse_body_frame', 'resolve',
    'BRIDGE_NODE_NAME', 'BRIDGE_SCENARIO', 'POSE', 'RECORDER_NODE_NAME', 'RECORDER_READY',
    'RUN', 'robot_topic',
    'pose_topic', 'own_publishers',
]

#: Node name of every agent (each lives in its own namespace, see :func:`agent_namespace`).
AGENT_NODE_NAME = 'agent'
#: Node name of the simulator (in the formation namespace).
SIM_NODE_NAME = 'simulator'
#: Node name of the pose bridge (in the formation namespace): poses in, measurements out.
BRIDGE_NODE_NAME = 'pose_bridge'
#: Node name of the rosbag2 recorder (in the formation namespace).
RECORDER_NODE_NAME = 'recorder'

#: Relative topic names inside an agent's namespace.
MEASUREMENTS = 'measurements'
CMD_VEL = 'cmd_vel'
#: Latched scenario an agent started with (JSON), checked by the simulator.
SCENARIO = 'scenario'
#: The world's report of an agent's loop (real time): for each state it publishes, how late
#: the agent's last integrated command was (PointStamped: the state's stamp, point.x [s]).
LOOP = 'loop'

#: Relative topics shared by the whole formation (resolved in the formation namespace).
VIRTUAL_Z = 'formation/virtual_z'
#: Hybrid law: each agent's share of the gradient potential at a step (PointStamped, x); the
#: switch itself rides on VIRTUAL_Z (see conversions.virtual_z_to_cdr).
EDGE_POTENTIAL = 'formation/edge_potential'
STATE = 'formation/state'
SUMMARY = 'formation/summary'
MARKERS = 'formation/markers'
#: Latched by the recorder once it hears every topic of the formation.
RECORDER_READY = 'formation/recorder_ready'
#: Latched by the simulator: the run it is (a random id), which agents join before step 0.
RUN = 'formation/run'
#: Latched by the pose bridge: what it uses (kinematics, hand_offset), checked by the simulator.
BRIDGE_SCENARIO = 'formation/pose_bridge_scenario'

#: Relative pose topic inside a robot's namespace ``NS/robot_<i>`` (geometry_msgs/PoseStamped,
#: world frame): the simulator's ``publish_poses`` output and the pose bridge's default input.
POSE = 'pose'

#: The simulated clock (absolute by ROS convention; remapped per formation by the script).
CLOCK = '/clock'

#: Frame of the simulator's ground truth and of the RViz markers.
WORLD_FRAME = 'world'


def _check_id(agent_id: int) -> int:
    if isinstance(agent_id, bool) or int(agent_id) != agent_id or not 1 <= agent_id <= 4:
        raise ValueError(f'agent_id: must be 1..4, got {agent_id!r}')
    return int(agent_id)


def formation_namespace(namespace: str = '/') -> str:
    """Normalise a formation namespace: ``''``, ``'/'`` -> ``'/'``; ``'a/b/'`` -> ``'/a/b'``."""
    parts = [p for p in str(namespace).split('/') if p]
    return '/' + '/'.join(parts)


def resolve(namespace: str, relative: str) -> str:
    """Fully qualified name of ``relative`` in ``namespace`` (``'/'``: the root)."""
    ns = formation_namespace(namespace)
    return f'{ns.rstrip("/")}/{relative}'


def agent_namespace(agent_id: int, formation: str = '/') -> str:
    """Namespace of agent ``agent_id`` (1..4) in ``formation``, e.g. ``/agent_1``."""
    return resolve(formation, f'agent_{_check_id(agent_id)}')


def node_name(namespace: str, name: str) -> str:
    """Fully qualified node name, e.g. ``/agent_1/agent`` or ``/NS/simulator``."""
    return resolve(namespace, name)


def formation_of_agent(node_namespace: str, agent_id: int) -> str | None:
    """
    Return the formation namespace of an agent node in ``node_namespace``, or None.

    ``/agent_2`` -> ``/``; ``/lab/f1/agent_2`` -> ``/lab/f1``; ``/robot_2`` -> None.
    """
    ns = formation_namespace(node_namespace)
    tail = f'/agent_{_check_id(agent_id)}'
    if not ns.endswith(tail):
        return None
    return formation_namespace(ns[:-len(tail)])


def body_frame(agent_id: int) -> str:
    """Frame id of agent ``agent_id``'s body frame, e.g. ``agent_1``."""
    return f'agent_{_check_id(agent_id)}'


def parse_body_frame(frame_id: str) -> int | None:
    """Agent id of a body frame id, or None if ``frame_id`` is not one."""
    prefix = 'agent_'
    if frame_id.startswith(prefix) and frame_id[len(prefix):] in ('1', '2', '3', '4'):
        return int(frame_id[len(prefix):])
    return None


def agent_topic(agent_id: int, name: str) -> str:
    """Topic ``name`` of agent ``agent_id`` relative to the formation, e.g. ``agent_1/cmd_vel``."""
    return f'agent_{_check_id(agent_id)}/{name}'


def measurements_topic(agent_id: int, formation: str = '/') -> str:
    """Fully qualified measurements topic of an agent in ``formation``."""
    return resolve(formation, agent_topic(agent_id, MEASUREMENTS))


def cmd_vel_topic(agent_id: int, formation: str = '/') -> str:
    """Fully qualified command topic of an agent in ``formation``."""
    return resolve(formation, agent_topic(agent_id, CMD_VEL))


def robot_topic(robot_id: int, name: str) -> str:
    """Topic ``name`` of robot ``robot_id`` relative to the formation, e.g. ``robot_1/pose``."""
    return f'robot_{_check_id(robot_id)}/{name}'


def pose_topic(robot_id: int, formation: str = '/') -> str:
    """Fully qualified pose topic of a robot in ``formation``."""
    return resolve(formation, robot_topic(robot_id, POSE))


def own_publishers(formation: str, name: str, agent_id: int | None = None) -> frozenset[str]:
    """
    Return the nodes of ``formation`` that publish topic ``name`` (fully qualified names).

    ``name`` is one of this module's relative names; for a per-agent topic (``cmd_vel``,
    ``scenario``) and for ``formation/virtual_z`` (the virtual agent's) ``agent_id`` says
    whose.  Anything else on the topic is a foreign publisher (``graphwatch``).
    """
    sim = node_name(formation, SIM_NODE_NAME)
    bridge = node_name(formation, BRIDGE_NODE_NAME)

    def agent(i: int) -> str:
        return node_name(agent_namespace(i, formation), AGENT_NODE_NAME)

    if name == MEASUREMENTS:
        return frozenset((sim, bridge))      # the simulator's own, or from poses
    if name == LOOP:
        return frozenset((sim,))             # the world's own report (none from a bridge)
    if name in (CMD_VEL, SCENARIO, VIRTUAL_Z):
        return frozenset((agent(agent_id),))
    if name == EDGE_POTENTIAL:
        return frozenset(agent(i) for i in range(1, 5))
    if name in (RUN, POSE):
        return frozenset((sim,))
    if name == BRIDGE_SCENARIO:
        return frozenset((bridge,))
    raise ValueError(f'own_publishers: no publishers listed for {name!r}')
