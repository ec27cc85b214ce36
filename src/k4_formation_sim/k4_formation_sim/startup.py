"""
What the simulator waits for before step 0, and the scenarios it checks (rclpy).

Step 0 is taken only once every endpoint of the formation is on the graph (each agent's
measurements subscriber, or the pose bridge's pose subscribers, each agent's command
publisher, the virtual agent's z publisher) and every agent has announced its scenario
(latched, JSON) equal to the simulator's own, with this run's ``run_id`` (the agent has
joined the run: a scenario of an earlier run is not enough) and an empty ``waiting_for``
(it hears the other agents it needs: :mod:`k4_formation_agent.joining`); with
``publish_poses`` also once the pose bridge has announced what it uses (``kinematics``,
``hand_offset``); with ``wait_for_recorder`` once the recorder has latched its ready
message and hears the simulator's topics.  A scenario that differs ends the run (exit
status 2, one line naming the first key that differs and both values).
"""

from __future__ import annotations

import json
from typing import Any, Callable

from k4_formation_agent.core.keys import SCENARIO_KEYS
from k4_formation_agent.core.scenario import BRIDGE_SCENARIO_KEYS, first_difference
from k4_formation_msgs_py import conversions as conv
from k4_formation_msgs_py import qos, topics
from rclpy.node import Node
from std_msgs.msg import String

__all__ = ['StartGate']


class StartGate:
    """
    The simulator's start-up conditions.

    :param node: the simulator node (the gate subscribes in it).
    :param scenario: the simulator's own scenario (:func:`...settings.scenario_of`).
    :param run_id: this run's id (the agents' scenarios must carry it).
    :param endpoints: ``(measurement or pose publishers, command subscriptions, z
        subscription or None, state publisher, clock publisher)``.
    :param publish_poses: the simulator publishes poses for a pose bridge.
    :param wait_for_recorder: step 0 also waits for the recorder.
    :param mismatch: called with the one-line reason when an agent runs another scenario.
    :param reject: called with a :class:`MessageError` for a malformed scenario message.
    """

    def __init__(self, node: Node, scenario: dict[str, Any], run_id: int, endpoints: tuple,
                 publish_poses: bool, wait_for_recorder: bool,
                 mismatch: Callable[[str], None],
                 reject: Callable[[conv.MessageError], None]) -> None:
        self._node = node
        self._scenario = scenario
        self._run_id = run_id
        (self._meas_pubs, self._cmd_subs, self._z_sub, self._state_pub,
         self._clock_pub) = endpoints
        self._publish_poses = publish_poses
        self._wait_for_recorder = wait_for_recorder
        self._mismatch = mismatch
        self._reject = reject
        self._recorder_ready = False
        self.agent_scenarios: dict[int, dict[str, Any]] = {}
        self._runs_seen: dict[int, Any] = {}       # agent -> the run id it last announced
        self._waits: dict[int, list] = {}          # agent -> what it said it waits for
        self.bridge_scenario: dict[str, Any] | None = None
        if publish_poses:
            node.create_subscription(String, topics.BRIDGE_SCENARIO, self._on_bridge,
                                     qos.latched_qos())
        self.closed = False                # after the run ended: scenarios are not checked
        if wait_for_recorder:
            node.create_subscription(String, topics.RECORDER_READY, self._on_recorder_ready,
                                     qos.latched_qos())
        for i in range(1, 5):
            node.create_subscription(String, topics.agent_topic(i, topics.SCENARIO),
                                     lambda m, i=i: self._on_scenario(i, m), qos.latched_qos())

    def missing(self) -> list[str]:
        """List what step 0 still waits for (graph, scenarios, recorder)."""
        missing = []
        if self._wait_for_recorder and not (
                self._recorder_ready and self._state_pub.get_subscription_count() > 0
                and self._clock_pub.get_subscription_count() > 0
                and all(p.get_subscription_count() > 1 for p in self._meas_pubs)):
            missing.append('recorder')
        for i in range(4):
            if self._meas_pubs[i].get_subscription_count() < 1:
                missing.append(f'robot {i + 1} pose subscriber (pose_bridge)'
                               if self._publish_poses else
                               f'agent {i + 1} measurements subscriber')
            if self._cmd_subs[i].get_publisher_count() < 1:
                missing.append(f'agent {i + 1} cmd_vel publisher')
        if self._z_sub is not None and self._z_sub.get_publisher_count() < 1:
            missing.append('virtual z publisher')
        for i in range(1, 5):
            if i in self.agent_scenarios:
                continue
            seen = self._runs_seen.get(i)
            if seen is None:
                missing.append(f'agent {i} scenario')
            elif seen != self._run_id:
                missing.append(f'agent {i} to join run {self._run_id} (it is in run {seen})')
            else:
                missing.append(f'agent {i} to hear {" and ".join(self._waits[i])}')
        if self._publish_poses and self.bridge_scenario is None:
            missing.append('pose bridge scenario')
        return missing

    def _on_recorder_ready(self, msg: String) -> None:
        if not self._recorder_ready:
            self._recorder_ready = True
            self._node.get_logger().info('recorder ready')

    def _read(self, msg: String, what: str,
              names: tuple[str, ...] = SCENARIO_KEYS) -> dict[str, Any] | None:
        """
        Return the scenario ``what`` announced, or None (closed, malformed or mismatched).

        A malformed one is rejected (counted); one that differs from ours on ``names`` ends
        the run (one line naming the key and both values).
        """
        if self.closed:
            return None
        try:
            theirs = json.loads(msg.data)
            if not isinstance(theirs, dict):
                raise ValueError
        except ValueError:
            self._reject(conv.MessageError(f'scenario of {what}: not a JSON object'))
            return None
        diff = first_difference(self._scenario, theirs, names)
        if diff is not None:
            key, mine, other = diff
            self._mismatch(f'scenario mismatch: {what} runs {key} = {other!r}, the simulator '
                           f'{key} = {mine!r} (start every node with the same params file)')
            return None
        return theirs

    def _on_scenario(self, agent_id: int, msg: String) -> None:
        """Check an agent's scenario (latched): it must be the simulator's own."""
        theirs = self._read(msg, f'agent {agent_id}')
        if theirs is None:
            return
        self._runs_seen[agent_id] = theirs.get('run_id')
        waits = theirs.get('waiting_for') or []
        self._waits[agent_id] = [str(w) for w in waits] if isinstance(waits, list) else [
            str(waits)]
        if theirs.get('run_id') == self._run_id and not self._waits[agent_id]:
            self.agent_scenarios[agent_id] = theirs
        else:
            self.agent_scenarios.pop(agent_id, None)

    def _on_bridge(self, msg: String) -> None:
        """Check the pose bridge's scenario: its kinematics and hand offset are ours."""
        theirs = self._read(msg, 'the pose bridge', BRIDGE_SCENARIO_KEYS)
        if theirs is None:
            return
        self.bridge_scenario = theirs
