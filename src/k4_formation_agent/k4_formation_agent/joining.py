"""
What an agent tells the simulator before step 0: its scenario, its run, what it waits for (rclpy).

The agent latches its scenario (JSON, :func:`.core.scenario.scenario_of`) on its
``scenario`` topic with ``run_id``, the simulator run it has joined (0: none), and
``waiting_for``: the other agents' publishers it needs and has not matched yet (the virtual
z publisher for a non-virtual agent under the virtual or hybrid law; the three edge
potential publishers for the hybrid virtual agent).  The simulator takes step 0 only when
all four have joined its run waiting for nothing (:mod:`k4_formation_sim.startup`), so an
agent never starts a run unable to hear the virtual agent.  Measured under load before this:
agents that had not discovered the virtual agent yet sat still for over a second of a
real-time run while it moved alone.
"""

from __future__ import annotations

import json
from typing import Any, Callable

from k4_formation_msgs_py import qos, topics
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

__all__ = ['Announcer']

#: How often [s, steady clock] the matched publishers are counted.
POLL_PERIOD = 0.05


class Announcer:
    """
    Latch an agent's scenario, run and ``waiting_for``; announce again when they change.

    :param node: the agent's node.
    :param scenario: the scenario it runs (JSON-serialisable).
    :param run_id: returns the run joined (0: none).
    """

    def __init__(self, node: Node, scenario: dict[str, Any],
                 run_id: Callable[[], int]) -> None:
        self._node = node
        self._scenario = scenario
        self._run_id = run_id
        self._pub = node.create_publisher(String, topics.SCENARIO, qos.latched_qos())
        self._needs: list[tuple[Any, int, str]] = []
        self._said: list[str] | None = None
        self._timer = None

    def need(self, subscription: Any, count: int, what: str) -> Any:
        """Wait for ``count`` matched publishers on ``subscription``; return it."""
        self._needs.append((subscription, count, what))
        if self._timer is None:
            self._timer = self._node.create_timer(
                POLL_PERIOD, self.poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        return subscription

    def waiting_for(self) -> list[str]:
        """List what the agent needs and has not matched yet."""
        return [what for sub, count, what in self._needs if sub.get_publisher_count() < count]

    def announce(self) -> None:
        """Latch the scenario with the run joined and what the agent still waits for."""
        self._said = self.waiting_for()
        self._pub.publish(String(data=json.dumps(
            {**self._scenario, 'run_id': self._run_id(), 'waiting_for': self._said})))

    def poll(self) -> None:
        """Announce again if what the agent waits for has changed."""
        if self.waiting_for() != self._said:
            self.announce()
