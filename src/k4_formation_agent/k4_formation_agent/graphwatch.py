"""
Foreign publishers: endpoints on a node's input topics that are not the formation's own (rclpy).

rclpy 7.1.6 gives no publisher identity per message and the PyPI Fast DDS has no DDS
Security, so a message cannot be traced to its sender.  The ROS graph can: every node knows
which nodes of its formation publish each topic it reads (:func:`...topics.own_publishers`),
and :class:`ForeignWatch` compares that with the publishers the graph shows.  Any other
publisher is logged once (node name and namespace, topic) and kept in :attr:`seen` (the
simulator's summary: ``foreign_publishers``).

What it cannot do: tell a spoofer that takes an expected node's name (a second
``/simulator``), or one that publishes through DDS under no ROS node (it shows as an unnamed
participant after :data:`UNNAMED_GRACE` seconds; a legitimate node's name usually follows its
endpoints within a second of discovery, so unnamed endpoints are not reported before that).

Cost: :meth:`ForeignWatch.poll` counts each topic's publishers (about 35 us a topic, measured)
and lists them (about 230 us a topic) only when a count changed, a listing is pending, or
every :data:`FULL_PERIOD` seconds.
"""

from __future__ import annotations

from typing import Callable

from k4_formation_msgs_py import topics
from rclpy.node import Node

__all__ = ['FULL_PERIOD', 'ForeignWatch', 'UNNAMED_GRACE']

#: Seconds an endpoint may stay without a node name before it is reported.
UNNAMED_GRACE = 2.0
#: Seconds between full listings even when no count changed (a swap of publishers).
FULL_PERIOD = 2.0
#: What rmw reports for an endpoint whose participant has not told its node names yet.
_UNKNOWN = ('_NODE_NAME_UNKNOWN_', '_NODE_NAMESPACE_UNKNOWN_', '')


class ForeignWatch:
    """
    Watch the publishers of some topics against the nodes that should publish them.

    :param node: the node whose graph view is used (and whose remappings name the topics).
    :param formation: the formation namespace (the expected nodes live in it).
    :param warn: ``warn(text)``: a foreign publisher appeared (once per node and topic).
    :param info: ``info(text)``: it left.
    """

    def __init__(self, node: Node, formation: str, warn: Callable[[str], None],
                 info: Callable[[str], None]) -> None:
        self._node = node
        self._formation = formation
        self._warn = warn
        self._info = info
        self._topics: dict[str, tuple[frozenset[str], bool]] = {}
        self._counts: dict[str, int] = {}
        self._last_full = -1e9
        self._unnamed: dict[tuple[str, bytes], float] = {}   # (topic, gid) -> first seen [s]
        #: Foreign publishers on the graph now: ``'NODE on TOPIC'`` -> whether on a control topic.
        self.present: dict[str, bool] = {}
        #: Every foreign publisher seen, in order: ``'NODE on TOPIC'``.
        self.seen: list[str] = []

    def add(self, topic: str, name: str, agent_id: int | None = None,
            control: bool = True) -> None:
        """
        Watch ``topic`` (as the node names it: relative, absolute, remapped alike).

        ``name`` and ``agent_id`` say whose it is (:func:`...topics.own_publishers`);
        ``control``: a topic of the control loop (``hold`` acts on those).
        """
        self._topics[self._node.resolve_topic_name(topic)] = (
            topics.own_publishers(self._formation, name, agent_id), control)

    def add_formation(self, virtual_agent: int | None, hybrid: bool,
                      poses: bool) -> None:
        """Watch every topic of the formation (the simulator's view of the whole run)."""
        for i in range(1, 5):
            self.add(topics.agent_topic(i, topics.MEASUREMENTS), topics.MEASUREMENTS)
            self.add(topics.agent_topic(i, topics.CMD_VEL), topics.CMD_VEL, i)
            self.add(topics.agent_topic(i, topics.SCENARIO), topics.SCENARIO, i, False)
            if poses:
                self.add(topics.robot_topic(i, topics.POSE), topics.POSE)
        if virtual_agent is not None:
            self.add(topics.VIRTUAL_Z, topics.VIRTUAL_Z, virtual_agent)
        if hybrid:
            self.add(topics.EDGE_POTENTIAL, topics.EDGE_POTENTIAL)
        self.add(topics.RUN, topics.RUN, control=False)
        if poses:
            self.add(topics.BRIDGE_SCENARIO, topics.BRIDGE_SCENARIO, control=False)

    @property
    def on_control(self) -> bool:
        """Tell whether a foreign publisher is on a control topic now."""
        return any(self.present.values())

    def poll(self, now: float) -> bool:
        """
        Look at the graph (``now``: steady clock [s]); return whether :attr:`present` changed.

        Safe to call often: it lists publishers only when something may have changed.
        """
        node = self._node
        changed_topics = []
        for topic in self._topics:
            n = node.count_publishers(topic)
            if n != self._counts.get(topic):
                self._counts[topic] = n
                changed_topics.append(topic)
        if not changed_topics and not self._unnamed and now - self._last_full < FULL_PERIOD:
            return False
        self._last_full = now
        present: dict[str, bool] = {}
        unnamed: dict[tuple[str, bytes], float] = {}
        for topic, (expected, control) in self._topics.items():
            for info in node.get_publishers_info_by_topic(topic):
                if info.node_name in _UNKNOWN or info.node_namespace in _UNKNOWN:
                    gid = bytes(info.endpoint_gid)
                    first = self._unnamed.get((topic, gid), now)
                    unnamed[(topic, gid)] = first
                    if now - first < UNNAMED_GRACE:
                        continue
                    who = f'an unnamed DDS participant ({gid[:6].hex()})'
                else:
                    who = topics.node_name(info.node_namespace, info.node_name)
                    if who in expected:
                        continue
                present[f'{who} on {topic}'] = control or present.get(f'{who} on {topic}', False)
        self._unnamed = unnamed
        if present == self.present:
            return False
        for name in present.keys() - self.present.keys():
            if name not in self.seen:
                self.seen.append(name)
                topic = name.rsplit(' on ', 1)[1]
                self._warn(f'foreign publisher: {name} (expected only '
                           f'{", ".join(sorted(self._topics[topic][0]))})')
        for name in self.present.keys() - present.keys():
            self._info(f'foreign publisher gone: {name}')
        self.present = present
        return True
