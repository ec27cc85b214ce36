"""
An agent's inputs under ``foreign_publishers: hold`` (rclpy): stale while one is not its own.

The agent fails closed as the simulator does (:mod:`.graphwatch`): a message on an input
whose subscription matched a writer no clean listing has vetted yet is dropped and the topic
listed at once; a foreign, duplicate or unnamed publisher on any input makes the inputs stale:
one zero command in real time (a robot it has commanded stops), then nothing is used until
a listing is clean again; what came meanwhile is dropped.  Under ``warn`` nothing is guarded
(the callbacks are the agent's own: not a call more).
"""

from __future__ import annotations

import time
from typing import Callable

from rclpy.node import Node

from .graphwatch import ForeignWatch

__all__ = ['InputGuard']


class InputGuard:
    """
    An agent's inputs under ``hold``: stale while one carries a publisher not the formation's.

    It owns the agent's :class:`ForeignWatch` (:attr:`watch`) and polls it on a steady timer
    (every 0.1 s under ``hold``, 0.5 s under ``warn``).

    :param node: the agent node; ``formation``: its formation namespace.
    :param strict: ``foreign_publishers: hold``.
    :param stop: called once as the inputs go stale (the agent forgets the step it was
        answering and, in real time, stops a robot it has commanded: one zero command).
    :param lockstep: the simulator's step waits (the log says "holding still").
    :param clock: the node's steady clock (the poll timer runs on it).
    """

    def __init__(self, node: Node, formation: str, strict: bool, stop: Callable[[], None],
                 lockstep: bool, clock) -> None:
        self._node = node
        self._logger = logger = node.get_logger()
        #: The agent's watch over its input topics.
        self.watch = ForeignWatch(node, formation, logger.warning, logger.info, strict)
        node.create_timer(0.1 if strict else 0.5, lambda: self.poll(time.monotonic()),
                          clock=clock)
        self._stop = stop
        self._lockstep = lockstep
        #: The inputs carry a foreign, duplicate or unvetted publisher: nothing is used.
        self.stale = False

    def admitted(self, topic: str) -> bool:
        """
        Tell whether a message that just came on input ``topic`` may be used.

        Always under ``warn``.  Under ``hold`` only while every input topic carries only the
        formation's own, vetted endpoints; a writer matched since the last listing is vetted
        at once (one listing), anything else makes the inputs stale.
        """
        watch = self.watch
        if not watch.strict:
            return True
        if self.stale:
            return watch.admits(topic)            # (no listing per message while stale)
        if watch.admits_now(topic):
            return True
        if watch.on_control:
            self._go_stale()
        return False

    def subscribe(self, msg_type: type, topic: str, callback: Callable[[bytes], None],
                  qos_profile, name: str, agent_id: int | None = None, **kwargs):
        """
        Subscribe the agent to input ``topic`` (serialized), guarded, and watch its publishers.

        ``name`` and ``agent_id``: whose topic it is (:meth:`ForeignWatch.add`); ``kwargs`` go
        to ``create_subscription``.  Returns the subscription.
        """
        sub = self._node.create_subscription(msg_type, topic, self.guard(topic, callback),
                                             qos_profile, raw=True, **kwargs)
        self.watch.add(topic, name, agent_id, sub=sub)
        return sub

    def guard(self, topic: str, callback: Callable[[bytes], None]) -> Callable[[bytes], None]:
        """Return ``callback`` for input ``topic``, called only for messages :meth:`admitted`."""
        key = self.watch.resolve(topic)

        def guarded(data: bytes) -> None:
            if self.admitted(key):
                callback(data)

        return guarded if self.watch.strict else callback

    def poll(self, now: float) -> None:
        """Poll the graph (``now``: steady clock [s]); under ``hold`` go stale or resume."""
        self.watch.poll(now)
        if not self.watch.strict:
            return
        if self.watch.on_control:
            self._go_stale()
        elif self.stale:
            self.stale = False
            self.watch.drain()                  # what came while stale: never used
            self._logger.info("foreign_publishers: my inputs carry only the formation's own "
                              'publishers again: resuming')

    def _go_stale(self) -> None:
        if self.stale:
            return
        self.stale = True
        self._logger.warning(
            "foreign_publishers: hold: an input carries a publisher that is not the formation's"
            ' own (' + '; '.join(self.watch.foreign_on_control()) + '): '
            + ('holding still' if self._lockstep else 'commanding zero velocity'))
        self._stop()
