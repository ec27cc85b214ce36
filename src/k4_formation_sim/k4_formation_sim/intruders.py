"""
The simulator's side of ``foreign_publishers`` (rclpy): the watch, the hold, its evidence.

* ``warn``: every foreign publisher on a formation topic is named once
  (:class:`...graphwatch.ForeignWatch`), before step 0 too: step 0 waits until every endpoint
  is named or its grace is over.
* ``hold`` fails closed.  Step 0 and every resume wait until the control topics carry only
  the formation's own endpoints; an endpoint with no node name yet counts.  Every command and
  z that comes is checked against the writers the last clean listing vetted (the matched
  status's total), so an intruder's first message that reaches the simulator holds the
  formation and is never integrated, even when it has left already.
  While held: no measurements, zero velocities (real time), the lockstep step waits with the
  answers collected so far dropped.
* Lockstep: a second, different answer for a step from one agent (not the zero a stopping
  agent sends) is evidence of a second sender: counted, named, and under ``hold`` the step's
  answers are dropped and the formation held until a clean listing.
"""

from __future__ import annotations

import time
from typing import Callable

from k4_formation_agent.graphwatch import ForeignWatch, UNNAMED_GRACE
from k4_formation_msgs_py import topics
from rclpy.node import Node

__all__ = ['IntruderHold']


class IntruderHold:
    """
    Watch the formation's topics; under ``hold`` hold the run while one is not its own.

    :param node: the simulator node (its graph, its logger).
    :param hold: ``foreign_publishers: hold``.
    :param virtual_agent: 1..4, or None (no z).
    :param hybrid: a switching law (edge potentials are watched).
    :param poses: the simulator publishes poses for a pose bridge.
    :param cmd_subs: its four command subscriptions; ``z_sub``: its z subscription or None.
    :param on_hold: called as a hold begins (drop what was collected).
    :param on_resume: called as it ends (lockstep: publish the held step again).
    """

    def __init__(self, node: Node, hold: bool, virtual_agent: int | None, hybrid: bool,
                 poses: bool, cmd_subs: list, z_sub, on_hold: Callable[[], None],
                 on_resume: Callable[[], None]) -> None:
        self._log = node.get_logger()
        self.policy_hold = hold
        self.watch = ForeignWatch(node, node.get_namespace(), self._log.warning,
                                  self._log.info, strict=hold)
        subs = {topics.agent_topic(i + 1, topics.CMD_VEL): s for i, s in enumerate(cmd_subs)}
        self._cmd_topics = [self.watch.resolve(t) for t in subs]
        if z_sub is not None:
            subs[topics.VIRTUAL_Z] = z_sub
        self._z_topic = self.watch.resolve(topics.VIRTUAL_Z)
        self.watch.add_formation(virtual_agent, hybrid, poses, subs)
        self._on_hold = on_hold
        self._on_resume = on_resume
        self.holding = False              # hold: the formation is held still now
        self.t_hold = 0.0                 # [s, monotonic] when the hold began
        self._held_s = 0.0
        self.conflicting_answers = 0      # lockstep: a second, different answer for a step
        self._t_unlisted: float | None = None    # since when a matched writer is not listed

    def held_s(self, now: float) -> float:
        """Return how long the formation was held so far [s] (the summary's ``foreign_hold_s``)."""
        return self._held_s + (now - self.t_hold if self.holding else 0.0)

    def before_step_0(self, now: float) -> list[str]:
        """List what step 0 waits for on the graph (a full listing; [] when it may go)."""
        watch = self.watch
        watch.poll(now, full=True)
        if self.policy_hold and watch.on_control:
            return ["only the formation's own publishers on the control topics (now also: "
                    + '; '.join(watch.foreign_on_control()) + ')']
        if watch.naming:
            return [f'the graph to name {watch.naming} endpoint(s)']
        unlisted = watch.unlisted()      # matched, not on the graph yet: named soon (bounded)
        if not unlisted:
            self._t_unlisted = None
            return []
        if self._t_unlisted is None:
            self._t_unlisted = now
        if now - self._t_unlisted < UNNAMED_GRACE:
            return ['the graph to list the writers matched on ' + ', '.join(unlisted)]
        return []

    def poll(self, now: float, running: bool) -> None:
        """Poll the graph (a steady timer); ``running``: the run is between step 0 and its end."""
        watch = self.watch
        watch.poll(now, full=self.holding)
        if not self.policy_hold or not running:
            return
        if watch.on_control and not self.holding:
            self._hold(now, '; '.join(watch.foreign_on_control()))
        elif self.holding and not watch.on_control:
            self._held_s += now - self.t_hold
            self.holding = False
            watch.drain()                       # what came while held: never used
            self._log.info('foreign publishers gone: resuming')
            self._on_resume()

    def admits_command(self, agent_id: int, running: bool) -> bool:
        """Tell whether a command of agent ``agent_id`` that just came may be used."""
        return self._admits(self._cmd_topics[agent_id - 1], running)

    def admits_z(self, running: bool) -> bool:
        """Tell whether a z message that just came may be used."""
        return self._admits(self._z_topic, running)

    def second_answer(self, agent_id: int, step: int) -> None:
        """Lockstep: a second, different answer for ``step`` came from agent ``agent_id``."""
        self.conflicting_answers += 1
        topic = self._cmd_topics[agent_id - 1]
        self.watch.name(f'a second sender on {topic} (two different answers for a step)')
        if self.policy_hold:
            self._hold(time.monotonic(), f'two different answers for step {step} on {topic}')

    def _admits(self, topic: str, running: bool) -> bool:
        if not self.policy_hold or self.holding:
            return not self.holding
        watch = self.watch
        if watch.admits_now(topic):
            return True
        if running and watch.on_control:
            self._hold(time.monotonic(), '; '.join(watch.foreign_on_control()))
        return False

    def _hold(self, now: float, why: str) -> None:
        if self.holding:
            return
        self.holding = True
        self.t_hold = now
        self._on_hold()
        self._log.warning('foreign_publishers: hold: every agent held still while a foreign '
                          f'publisher is on a control topic ({why})')
