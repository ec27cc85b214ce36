"""Helpers for the tests: the paper example, in-process systems, subprocess runs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_YAML = os.path.join(ROOT, 'config', 'paper_example.yaml')
PAPER_D2 = np.array([16.0, 25.0, 10.0, 17.0, 18.0, 5.0])
PAPER_REALIZATION = np.array([[0.0, 0.0], [4.0, 0.0], [3.0, 4.0], [1.0, 3.0]])


def paper_params(**overrides: Any) -> dict[str, Any]:
    """The paper example's parameters as the YAML gives them (integers included)."""
    from k4_formation_agent.core.config import load_yaml
    params = load_yaml(PAPER_YAML)
    params.update(overrides)
    return params


@dataclass
class SystemRun:
    """What an in-process run of the five nodes produced."""

    summary: dict
    trajectory: np.ndarray        # (steps + 1, 17), recording.COLUMNS
    sim: Any
    agents: list


def make_system(context, params: dict[str, Any], sim_extra: dict[str, Any] | None = None):
    """Create the simulator and the four agents in ``context`` with ``params`` overrides."""
    from k4_formation_agent.agent_node import AgentNode
    from k4_formation_msgs_py import topics
    from k4_formation_sim.sim_node import SimulatorNode
    from rclpy.parameter import Parameter

    def overrides(d):
        return [Parameter(k, value=v) for k, v in d.items()]

    sim = SimulatorNode(context=context, parameter_overrides=overrides({**params,
                                                                        **(sim_extra or {})}))
    agent_keys = {k: v for k, v in params.items()
                  if k in ('desired_squared_distances', 'desired_distances', 'alpha',
                           'control_law', 'gain', 'virtual_agent', 'dt', 'initial_virtual_z',
                           'lockstep')}
    agents = [AgentNode(context=context, namespace=topics.agent_namespace(i),
                        parameter_overrides=overrides({**agent_keys, 'agent_id': i}))
              for i in range(1, 5)]
    return sim, agents


def run_system(context, params: dict[str, Any], timeout: float = 60.0,
               sim_extra: dict[str, Any] | None = None) -> SystemRun:
    """Run simulator + four agents on one EventsExecutor until the simulator finishes.

    Fails (AssertionError) if the simulator has not finished within ``timeout`` seconds.
    """
    from k4_formation_agent.runtime import make_executor, spin_until

    sim, agents = make_system(context, params, sim_extra)
    executor = make_executor(context)
    try:
        for n in [sim, *agents]:
            executor.add_node(n)
        done = spin_until(executor, sim.finished, timeout)
        assert done, f'simulator not finished after {timeout} s (step {sim.step})'
        return SystemRun(sim.summary, sim.trajectory.array(), sim, agents)
    finally:
        executor.shutdown()
        for n in [sim, *agents]:
            n.destroy_node()


def run_script(args: list[str], timeout: float = 120.0, env: dict | None = None,
               **kw: Any) -> subprocess.CompletedProcess:
    """Run a project script or executable with a bounded wait."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(args, cwd=ROOT, env=full_env, capture_output=True, text=True,
                          timeout=timeout, **kw)


def python() -> str:
    """The interpreter running the tests (the one rclpy lives in)."""
    return sys.executable


def wait_for(predicate, timeout: float, period: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())
