"""
Foreign publishers: endpoints on a node's input topics that are not the formation's own (rclpy).

rclpy 7.1.6 gives no publisher identity per message and the PyPI Fast DDS has no DDS
Security, so a message cannot be traced to its sender.  Two things can be seen:

* **the graph**: every node knows which node of its formation publishes each topic it reads
  (:func:`...topics.own_publishers`) and that each of those has **one** endpoint on it.
  :class:`ForeignWatch` lists the publishers the graph shows and names everything else once
  (kept in :attr:`ForeignWatch.seen`, the simulator's summary ``foreign_publishers``): a node
  that is not the formation's (``/teleop on /agent_2/cmd_vel``), a second endpoint under a
  formation node's name (``2 publishers as /agent_2/agent on /agent_2/cmd_vel``), an endpoint
  the graph has no node name for (``an unnamed DDS participant (gid) on ...``).
* **the matched status** of the node's own subscriptions: a writer is matched before any of
  its messages can arrive, and often before the graph knows its node name; the status's
  ``total_count`` (every writer ever matched) still counts one that has already left while
  its messages wait in the queue (a ``ros2 topic pub --once``).  With ``strict``
  (``foreign_publishers: hold``), :meth:`ForeignWatch.admits` reads it on every message
  (about 2.5 us).

Fail closed (``strict``): an endpoint with no node name yet counts at once (without
``strict`` it is named only after :data:`UNNAMED_GRACE`, when a legitimate node's name has
had time to follow), and so does every writer matched since the last vetting, until a later
listing is clean; the owner then drops what was queued meanwhile (:meth:`ForeignWatch.drain`).

**A restarted node.**  A process killed with SIGKILL leaves its endpoints on the graph until
its DDS participant's lease ends (20 s with Fast DDS's defaults), so a restarted agent shows
as a second endpoint under its own name.  The endpoint GIDs tell the two apart where they
can: a Fast DDS GID holds the vendor (``01 0f``), the host id and the low 16 bits of the
process id.  An endpoint on this host whose process id no running process has is dead: it
can send nothing, and it is ignored, if it is one this watch had vetted before, or it is
under this node's own name (a predecessor of this node, on a topic this node does not read).
A new endpoint that claims a dead process is not ignored (a forged GID).  Elsewhere (another
host, another RMW) a duplicate holds until the graph drops the old endpoint.

Cost: :meth:`ForeignWatch.poll` counts each topic's publishers (about 14-35 us a topic) and
lists them (about 230 us a topic) only when a count changed, a listing is pending, or every
:data:`FULL_PERIOD` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
import time
from typing import Callable

from k4_formation_msgs_py import topics
from rclpy.event_handler import QoSSubscriptionEventType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from .runtime import take_queued

__all__ = ['FULL_PERIOD', 'ForeignWatch', 'UNNAMED_GRACE', 'pid16_alive']

#: Seconds an endpoint may stay without a node name before it is named (not ``strict``).
UNNAMED_GRACE = 2.0
#: Seconds between full listings even when no count changed (a swap of publishers).
FULL_PERIOD = 2.0
#: What rmw reports for an endpoint whose participant has not told its node names yet.
_UNKNOWN = ('_NODE_NAME_UNKNOWN_', '_NODE_NAMESPACE_UNKNOWN_', '')
#: Fast DDS's vendor id, the first two bytes of its GIDs.
_FASTDDS = b'\x01\x0f'


def pid16_alive(pid16: int) -> bool:
    """
    Tell whether a running (not zombie) process on this host has ``pid & 0xffff == pid16``.

    Conservative: True when it cannot tell (no ``/proc``).
    """
    try:
        entries = os.listdir('/proc')
    except OSError:
        return True
    for entry in entries:
        if not entry.isdigit() or int(entry) & 0xFFFF != pid16:
            continue
        try:
            with open(f'/proc/{entry}/stat', 'rb') as f:
                stat = f.read()
        except OSError:
            continue                      # it ended as we looked
        if stat[stat.rfind(b')') + 2:][:1] != b'Z':
            return True
    return False


def _matched_status(sub):
    """
    Return an event handle on ``sub``'s matched status, or None where rmw has none.

    rclpy offers the status only as an executor callback, which the EventsExecutor runs after
    the messages that came with it (measured); the same handle, read at once, is current.
    """
    try:
        with sub.handle:
            return _rclpy.EventHandle(sub.handle,
                                      QoSSubscriptionEventType.RCL_SUBSCRIPTION_MATCHED)
    except Exception:   # noqa: B902 - an RMW without the event: fall back on the count
        return None


@dataclass
class _Topic:
    expected: frozenset[str]          # the formation's nodes that publish it
    control: bool                     # a topic of the control loop (hold acts on those)
    limit: int                        # how many endpoints the formation has on it
    sub: object = None                # this node's subscription on it (the matched status)
    status: object = None             # its matched-status event handle (strict), or None
    known: set[bytes] = field(default_factory=set)   # endpoints vetted as own
    allowed: int = 0                  # endpoints the last listing vetted (live own + dead)
    total_vetted: int = 0             # writers ever matched, as of the last clean listing
    listed: set[bytes] = field(default_factory=set)   # every endpoint ever listed on it
    named: set[bytes] = field(default_factory=set)    # ... and those listed with a node name
    listed_vetted: int = 0            # len(listed) at the last clean listing
    listed_now: int = 0               # endpoints the last listing showed on it

    def total(self) -> int:
        """Return the writers ever matched (or, without the status, matched now)."""
        if self.status is None:
            return self.sub.get_publisher_count()
        with self.status:
            return self.status.take_event().total_count

    def newcomer(self) -> bool:
        """Tell whether a writer matched since the last clean listing (or one too many)."""
        if self.status is None:
            return self.sub.get_publisher_count() > self.allowed
        return self.total() > self.total_vetted


class ForeignWatch:
    """
    Watch the publishers of some topics against the nodes that should publish them.

    :param node: the node whose graph view is used (and whose remappings name the topics).
    :param formation: the formation namespace (the expected nodes live in it).
    :param warn: ``warn(text)``: a foreign publisher appeared (once per name and topic).
    :param info: ``info(text)``: it left.
    :param strict: fail closed (``foreign_publishers: hold``): an unnamed endpoint, or a
        matched writer no listing vetted, counts as foreign at once.
    """

    def __init__(self, node: Node, formation: str, warn: Callable[[str], None],
                 info: Callable[[str], None], strict: bool = False) -> None:
        self._node = node
        self._formation = formation
        self._warn = warn
        self._info = info
        self.strict = strict
        self._me = topics.node_name(node.get_namespace(), node.get_name())
        self._topics: dict[str, _Topic] = {}
        self._counts: dict[str, int] = {}
        self._last_full = -1e9
        self._unnamed: dict[tuple[str, bytes], float] = {}   # (topic, gid) -> first seen [s]
        self._host: bytes | None | bool = False        # False: not found yet; None: not Fast DDS
        #: Control topics with an endpoint not vetted yet (strict): unnamed, or matched only.
        self.unvetted: set[str] = set()
        #: Foreign publishers on the graph now: ``'NAME on TOPIC'`` -> whether on a control topic.
        self.present: dict[str, bool] = {}
        #: Every foreign publisher seen, in order: ``'NAME on TOPIC'``.
        self.seen: list[str] = []
        # A status handle holds its subscription, and so the node and its DDS participant,
        # past destroy_node (until the garbage collector runs): give them up at shutdown.
        node.context.on_shutdown(self.close)

    def close(self) -> None:
        """Destroy the matched-status handles (the node's subscriptions can then go)."""
        for t in self._topics.values():
            if t.status is not None:
                t.status.destroy_when_not_in_use()
                t.status = None

    def add(self, topic: str, name: str, agent_id: int | None = None,
            control: bool = True, sub: object = None) -> None:
        """
        Watch ``topic`` (as the node names it: relative, absolute, remapped alike).

        ``name`` and ``agent_id`` say whose it is (:func:`...topics.own_publishers`);
        ``control``: a topic of the control loop (``hold`` acts on those); ``sub``: this
        node's subscription on it (:meth:`admits` reads its matched count).
        """
        expected = topics.own_publishers(self._formation, name, agent_id)
        limit = len(expected) if name == topics.EDGE_POTENTIAL else 1
        status = _matched_status(sub) if sub is not None and self.strict else None
        self._topics[self._node.resolve_topic_name(topic)] = _Topic(expected, control, limit,
                                                                    sub, status)

    def add_formation(self, virtual_agent: int | None, hybrid: bool, poses: bool,
                      subs: dict[str, object] | None = None) -> None:
        """
        Watch every topic of the formation (the simulator's view of the whole run).

        ``subs``: the simulator's subscriptions by topic (as it names them).
        """
        subs = subs or {}
        for i in range(1, 5):
            self.add(topics.agent_topic(i, topics.MEASUREMENTS), topics.MEASUREMENTS)
            cmd = topics.agent_topic(i, topics.CMD_VEL)
            self.add(cmd, topics.CMD_VEL, i, sub=subs.get(cmd))
            self.add(topics.agent_topic(i, topics.SCENARIO), topics.SCENARIO, i, False)
            if poses:
                self.add(topics.robot_topic(i, topics.POSE), topics.POSE)
        if virtual_agent is not None:
            self.add(topics.VIRTUAL_Z, topics.VIRTUAL_Z, virtual_agent,
                     sub=subs.get(topics.VIRTUAL_Z))
        if hybrid:
            self.add(topics.EDGE_POTENTIAL, topics.EDGE_POTENTIAL)
        self.add(topics.RUN, topics.RUN, control=False)
        if poses:
            self.add(topics.BRIDGE_SCENARIO, topics.BRIDGE_SCENARIO, control=False)

    def resolve(self, topic: str) -> str:
        """Return ``topic`` as this watch keys it (fully qualified, remapped)."""
        return self._node.resolve_topic_name(topic)

    @property
    def on_control(self) -> bool:
        """Tell whether a foreign publisher (strict: or an unvetted one) is on a control topic."""
        return any(self.present.values()) or bool(self.strict and self.unvetted)

    @property
    def naming(self) -> int:
        """Return how many endpoints still wait for their node name (within the grace)."""
        return len(self._unnamed)

    def unlisted(self) -> list[str]:
        """List the topics whose subscription matched more writers than the listing shows."""
        return [topic for topic, t in self._topics.items()
                if t.sub is not None and t.sub.get_publisher_count() > t.listed_now]

    def admits(self, topic: str) -> bool:
        """
        Tell whether a message that just came on ``topic`` (a key of this watch) may be used.

        False when a foreign publisher is on a control topic, or when a writer matched the
        subscription since the last clean listing (it is unvetted until a later listing is
        clean).  Call it only with ``strict``.
        """
        if self.on_control:
            return False
        t = self._topics[topic]
        if t.sub is not None and t.newcomer():
            self.unvetted.add(topic)
            return False
        return True

    def admits_now(self, topic: str) -> bool:
        """
        :meth:`admits`, and a message it refuses lists the graph at once (``strict``).

        A newcomer is vetted, or found foreign (:attr:`on_control`), by that listing; the
        message is dropped either way: it may be the newcomer's.
        """
        if self.admits(topic):
            return True
        self.poll(time.monotonic(), full=True)
        return False

    def drain(self) -> None:
        """Drop every message queued on the watched subscriptions (a hold ended)."""
        for t in self._topics.values():
            if t.sub is not None:
                take_queued(t.sub)

    def foreign_on_control(self) -> list[str]:
        """Name what is on the control topics and not vetted (for a log line)."""
        names = [name for name, control in self.present.items() if control]
        names += [f'an endpoint not vetted yet on {t}' for t in sorted(self.unvetted)
                  if not any(n.endswith(f' on {t}') for n in names)]
        return names

    def poll(self, now: float, full: bool = False) -> bool:
        """
        Look at the graph (``now``: steady clock [s]); tell whether anything foreign changed.

        Returns whether :attr:`on_control` or :attr:`present` changed.  Safe to call often:
        it lists publishers only when something may have changed (``full``: list now).
        """
        before = (self.on_control, dict(self.present))
        node = self._node
        changed = False
        for topic in self._topics:
            n = node.count_publishers(topic)
            if n != self._counts.get(topic):
                self._counts[topic] = n
                changed = True
        over = any(t.sub is not None and t.newcomer() for t in self._topics.values())
        if (full or changed or self._unnamed or over or self.unvetted
                or now - self._last_full >= FULL_PERIOD):
            self._list(now)
        return (self.on_control, self.present) != before

    def _list(self, now: float) -> None:
        self._last_full = now
        present: dict[str, bool] = {}
        unnamed: dict[tuple[str, bytes], float] = {}
        unvetted: set[str] = set()
        alive: dict[int, bool] = {}
        gone: list[str] = []
        for topic, t in self._topics.items():
            own: dict[str, list[bytes]] = {}
            dead = 0

            def mark(name: str) -> None:
                present[f'{name} on {topic}'] = t.control or present.get(
                    f'{name} on {topic}', False)

            infos = self._node.get_publishers_info_by_topic(topic)
            t.listed_now = len(infos)
            for info in infos:
                gid = bytes(info.endpoint_gid)
                t.listed.add(gid)
                if info.node_name in _UNKNOWN or info.node_namespace in _UNKNOWN:
                    first = self._unnamed.get((topic, gid), now)
                    unnamed[(topic, gid)] = first
                    if t.control:
                        unvetted.add(topic)
                    if now - first >= UNNAMED_GRACE:
                        mark(f'an unnamed DDS participant ({gid[:6].hex()})')
                    continue
                who = topics.node_name(info.node_namespace, info.node_name)
                t.named.add(gid)
                if who not in t.expected:
                    mark(who)
                else:
                    own.setdefault(who, []).append(gid)
            if sum(len(g) for g in own.values()) > t.limit:   # more than its own: any dead?
                for who, gids in own.items():
                    ended = [g for g in gids if (g in t.known or who == self._me)
                             and self._dead(g, alive)]   # a killed process's: sends nothing
                    dead += len(ended)
                    own[who] = [g for g in gids if g not in ended]
                own = {who: gids for who, gids in own.items() if gids}
            live = sum(len(g) for g in own.values())
            for who, gids in own.items():
                if len(gids) > 1:
                    mark(f'{len(gids)} publishers as {who}')
                elif live <= t.limit:
                    t.known.add(gids[0])
            if live > t.limit and all(len(g) == 1 for g in own.values()):
                mark(f"{live} publishers of the formation's {t.limit}")
            t.allowed = dead + min(live, t.limit)
            if t.sub is not None and self.strict:
                self._vet(topic, t, unvetted, present, gone)
        if self.strict:                  # unnamed ones that held the formation, gone unnamed
            gone += [f'an unnamed DDS participant ({gid[:6].hex()}) on {topic}, gone before it '
                     'was named' for topic, gid in self._unnamed.keys() - unnamed.keys()
                     if gid not in self._topics[topic].named and self._topics[topic].control]
        self._unnamed = unnamed
        self.unvetted = unvetted if self.strict else set()
        for name in present.keys() - self.present.keys():
            if name not in self.seen:
                self.seen.append(name)
                topic = name.rsplit(' on ', 1)[1]
                self._warn(f'foreign publisher: {name} (expected only one endpoint of '
                           f'{", ".join(sorted(self._topics[topic].expected))})')
        for name in self.present.keys() - present.keys():
            self._info(f'foreign publisher gone: {name}')
        self.present = present
        for name in gone:
            self.name(name)

    @staticmethod
    def _vet(topic: str, t: _Topic, unvetted: set[str], present: dict[str, bool],
             gone: list[str]) -> None:
        """
        Vet the writers matched on ``t.sub`` since the last clean listing (``strict``).

        Clean (every matched writer listed, named and own): they are vetted, and what they
        may have queued is dropped (one that already left, a ``--once`` publisher, leaves
        its messages behind); writers counted but never listed are named as gone.  Not
        clean: the topic stays unvetted.
        """
        total = t.total()
        if total <= t.total_vetted:
            return
        if (t.sub.get_publisher_count() > t.allowed or topic in unvetted
                or any(name.endswith(f' on {topic}') for name in present)):
            if t.control:
                unvetted.add(topic)
            return
        unlisted = total - t.total_vetted - (len(t.listed) - t.listed_vetted)
        t.total_vetted, t.listed_vetted = total, len(t.listed)
        take_queued(t.sub)
        if unlisted > 0 and t.status is not None:
            gone.append(f'{unlisted} writer(s) gone before they were listed on {topic}')

    def name(self, text: str) -> None:
        """Name ``text`` (``'WHAT on TOPIC'``) in :attr:`seen` once: evidence not on the graph."""
        if text not in self.seen:
            self.seen.append(text)
            self._warn(f'foreign publisher: {text}')

    def _dead(self, gid: bytes, alive: dict[int, bool]) -> bool:
        """Tell whether the endpoint ``gid`` is of a process on this host that has ended."""
        host = self._local_host()
        if host is None or gid[:2] != _FASTDDS or gid[2:4] != host:
            return False                 # another host or RMW: it cannot be told
        pid16 = int.from_bytes(gid[4:6], 'little')
        if pid16 not in alive:
            alive[pid16] = pid16_alive(pid16)
        return not alive[pid16]

    def _local_host(self) -> bytes | None:
        """Return this host's id in Fast DDS GIDs, or None when the layout is not that."""
        if self._host is False:        # looked up once found (not cached while unknown)
            for info in self._node.get_publishers_info_by_topic('/rosout'):
                gid = bytes(info.endpoint_gid)
                if topics.node_name(info.node_namespace, info.node_name) == self._me:
                    fast = (gid[:2] == _FASTDDS
                            and int.from_bytes(gid[4:6], 'little') == os.getpid() & 0xFFFF)
                    self._host = gid[2:4] if fast else None
                    break
        return self._host or None
