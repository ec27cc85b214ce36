"""Topic, node and frame names (the only place they are spelled)."""

from __future__ import annotations

__all__ = [
    'AGENT_NODE_NAME', 'CMD_VEL', 'MARKERS', 'MEASUREMENTS', 'SIM_NODE_NAME', 'STATE',
    'SUMMARY', 'VIRTUAL_Z', 'WORLD_FRAME', 'agent_namespace', 'body_frame', 'cmd_vel_topic',
    'measurements_topic', 'parse_body_frame',
]

#: Node name of every agent (each lives in its own namespace, see :func:`agent_namespace`).
AGENT_NODE_NAME = 'agent'
#: Node name of the simulator.
SIM_NODE_NAME = 'simulator'

#: Relative topic names inside an agent's namespace.
MEASUREMENTS = 'measurements'
CMD_VEL = 'cmd_vel'

#: Absolute topics shared by the whole formation.
VIRTUAL_Z = '/formation/virtual_z'
STATE = '/formation/state'
SUMMARY = '/formation/summary'
MARKERS = '/formation/markers'

#: Frame of the simulator's ground truth and of the RViz markers.
WORLD_FRAME = 'world'


def _check_id(agent_id: int) -> int:
    if isinstance(agent_id, bool) or int(agent_id) != agent_id or not 1 <= agent_id <= 4:
        raise ValueError(f'agent_id: must be 1..4, got {agent_id!r}')
    return int(agent_id)


def agent_namespace(agent_id: int) -> str:
    """Namespace of agent ``agent_id`` (1..4), e.g. ``/agent_1``."""
    return f'/agent_{_check_id(agent_id)}'


def body_frame(agent_id: int) -> str:
    """Frame id of agent ``agent_id``'s body frame, e.g. ``agent_1``."""
    return f'agent_{_check_id(agent_id)}'


def parse_body_frame(frame_id: str) -> int | None:
    """Agent id of a body frame id, or None if ``frame_id`` is not one."""
    prefix = 'agent_'
    if frame_id.startswith(prefix) and frame_id[len(prefix):] in ('1', '2', '3', '4'):
        return int(frame_id[len(prefix):])
    return None


def measurements_topic(agent_id: int) -> str:
    """Absolute measurements topic of an agent (the simulator publishes there)."""
    return f'{agent_namespace(agent_id)}/{MEASUREMENTS}'


def cmd_vel_topic(agent_id: int) -> str:
    """Absolute command topic of an agent (the simulator subscribes there)."""
    return f'{agent_namespace(agent_id)}/{CMD_VEL}'
