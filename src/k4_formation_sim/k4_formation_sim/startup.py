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

In real time the world then stands at step 0 until every agent has answered it
(:class:`FirstAnswers`): the ticks integrate from the first one after the last first answer.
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

__all__ = ['FirstAnswers', 'StartGate']


class StartGate:
    """
    The simulator's start-up conditions.

    :param node: the simulator node (the gate subscribes in it).
    :param scenario: the simulator's own scenario (:func:`...settings.scenario_of`).
    :param run_id: this run's id (the agents' scenarios must carry it).
    :param endpoints: ``(measurement or pose publishers, command subscriptions, z
        subscription or None, state publisher, clock publisher, summary publisher)``.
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
         self._clock_pub, self._summary_pub) = endpoints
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
                and self._summary_pub.get_subscription_count() > 0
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


class FirstAnswers:
    """
    Real time: step 0 is integrated once every agent has answered it.

    Until then the world stands still at step 0; its measurements go out again every
    ``resend_period`` (one lost, or sent before an agent's reader matched, is not waited for
    in vain), and after ``limit`` the run ends (not converged, naming the silent agents).
    Why: on a loaded machine an agent's first answers came 18-20 ticks after step 0 (its
    process still busy starting), and a world already integrating measured them 20 steps
    late.  At gain 1 (dt*gain*lambda_max = 1.45) a loop d steps late is stable only below
    2 sin(pi/(2(2d+1))): it diverged at step 23 (in a test, once in four loaded runs).  With
    quick agents nothing changes: the first tick after the last answer integrates step 0.

    :param held: the simulator's held commands (:class:`.run.HeldCommands`).
    :param resend_period: re-send step 0 after this long [s, steady]; 0 = never.
    :param limit: give up after this long [s, steady] since step 0; 0 = wait for ever.
    :param resend: publishes step 0 again.
    :param give_up: called with the one-line reason.
    """

    def __init__(self, held, resend_period: float, limit: float, resend: Callable[[], None],
                 give_up: Callable[[str], None]) -> None:
        self._held = held
        self._resend_period = resend_period
        self._limit = limit
        self._resend = resend
        self._give_up = give_up
        self._last = None                # when step 0 last went out [s, steady]
        self.waiting = True              # until every agent has commanded (then never again)
        self.resends = 0

    def silent(self) -> list[int]:
        """Return the agents (1..4) that have not commanded yet."""
        return [i for i in range(1, 5) if not self._held.commanded(i)]

    def poll(self, now: float, t_start: float) -> bool:
        """
        Tell whether step 0 still waits (``now`` [s, steady]; step 0 went out at ``t_start``).

        While it waits: re-send step 0 when due, or give up past the limit.
        """
        if not self.waiting:
            return False
        silent = self.silent()
        if not silent:
            self.waiting = False
            return False
        if self._limit > 0 and now - t_start > self._limit:
            names = ', '.join(map(str, silent))
            self._give_up(f'agent(s) {names} sent no command {self._limit:g} s after step 0 '
                          '(real time integrates step 0 once every agent has answered it)')
        elif self._resend_period > 0 and now - (self._last or t_start) >= self._resend_period:
            self._last = now
            self.resends += 1
            self._resend()
        return True
