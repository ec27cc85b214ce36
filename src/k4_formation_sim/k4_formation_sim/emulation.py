"""
The agents' own computations in one process, on any world (numpy, no ROS).

The centralised model (:func:`k4_formation_agent.core.model.simulate`) integrates the whole
system in the world frame; a physics world cannot be integrated that way, so
``centralized --world mujoco`` runs this instead: at each step every agent takes its
measurements from the world (in its own frame), computes its law, its command and (the
virtual agent) z(k+1) with exactly the functions the agent nodes call
(:func:`k4_formation_agent.core.laws.agent_control`,
:func:`k4_formation_agent.core.command.agent_command`), the hybrid law's switch is decided
as the virtual agent decides it (on step k's four shares, for step k + 1; the lifted law's
lift too), and the world
holds the commands for one control period (``loop_delay_steps``: each agent predicts its
own motion as the agent nodes do, :mod:`k4_formation_agent.ownmotion`).  A lockstep run of
the five nodes on the same world is therefore this run, step by step (a test checks it to
1e-9).
"""

from __future__ import annotations

import time
from typing import Any

from k4_formation_agent.core.command import agent_command
from k4_formation_agent.core.geometry import edge_index, neighbours
from k4_formation_agent.core.laws import agent_control, AgentLaw
from k4_formation_agent.core.schedule import LawSchedule, window_steps
from k4_formation_agent.core.settings import AgentSettings, FormationConfig
from k4_formation_agent.ownmotion import OwnMotion
from k4_formation_agent.switch import seen_near
from k4_formation_msgs_py.conversions import dt_to_ns
import numpy as np

from .recording import Trajectory
from .run import Run, StopRules

__all__ = ['emulate']


def _share(agent: int, rel: np.ndarray, d2: np.ndarray) -> float:
    """Return agent ``agent``'s share of v [m^4], as :class:`..agent_node.AgentNode` does."""
    own = [edge_index(agent, j) for j in neighbours(agent)]
    e = np.einsum('jd,jd->j', rel, rel) - d2[own]
    return 0.25 * float(e @ e)


def emulate(cfg: FormationConfig, world: Any, log=lambda level, text: None,
            video: Any = None) -> tuple[dict[str, Any], np.ndarray]:
    """
    Run the four agents' computations on ``world`` until the stop rules end the run.

    Returns the summary (as the simulator writes it, ``model`` saying what ran) and the
    trajectory ``(n, 22)`` (the simulator's CSV columns).  ``video`` (a :class:`.video.Video`)
    takes a frame after each step.
    """
    spec, sim = cfg.spec, cfg.sim
    gradient_d2 = np.array(spec.d2, dtype=float)
    target = spec.target_d2
    virtual = spec.virtual_index
    kz = spec.gain * spec.virtual_gain
    stop = StopRules(sim.convergence_tolerance, sim.max_steps, 0.0, spec.scale)
    run = Run(cfg, world, Trajectory(), stop, log)
    z = sim.initial_virtual_z if virtual is not None else 0.0
    # loop_delay_steps: each agent's own-motion compensation, as the agent nodes keep it
    dt_ns = dt_to_ns(sim.dt)
    own = [OwnMotion(AgentSettings(spec, sim.dt, sim.initial_virtual_z, True), dt_ns,
                     lambda text: log('warning', text))
           for _ in range(4)]
    laws = [AgentLaw(spec, i) for i in range(4)]      # the aligned law's images kept
    schedule = (LawSchedule(spec.lifted, spec.switch_potential,
                            window_steps(spec.lift_window, sim.dt)) if spec.switching else None)
    t0 = time.monotonic()
    verdict = None
    while True:
        max_err = run.record()
        run.book()
        verdict = run.stop.verdict(run.step, max_err, 0.0, run.deadlock)
        if verdict is not None:
            break
        measured = world.all_measurements()
        k = run.step
        rel = [own[i].seen(k * dt_ns, measured[i]) for i in range(4)]
        gradient = schedule is not None and schedule.gradient_at(k)
        cmds = np.zeros((4, 2))
        z_next = z
        for i in range(4):
            if gradient:
                u, _ = agent_control(i, rel[i], None, gradient_d2, None)
                cmds[i] = agent_command(run.spec, i, u, rel[i]).command
                continue
            u, uz = laws[i](rel[i], z, target, virtual)
            out = agent_command(run.spec, i, u, rel[i])   # deadlock_then: its escape
            cmds[i] = out.command
            if i == virtual:
                z_next = z + sim.dt * kz * (out.factor * float(uz))
        for i in range(4):
            own[i].sent(k * dt_ns, cmds[i])
        if schedule is not None and not schedule.final:
            v = 0.5 * sum(_share(i, measured[i], gradient_d2) for i in range(4))
            near = spec.lifted and seen_near(measured[virtual], spec.filter_reach)   # as seen
            if schedule.decide(k, v, near) == 'lift':
                z_next = sim.initial_virtual_z          # the virtual phase starts from z0
        z = z_next
        run.take_z(z, schedule is not None and schedule.gradient_at(k + 1), k + 1)
        diverged = run.integrate(cmds)
        if video is not None:
            video.step(run.step)
        if diverged:
            verdict = (False, diverged)
            break
    if video is not None:
        video.close()
    summary = run.summary(verdict[0], time.monotonic() - t0, note=verdict[1])
    summary['model'] = "the agents' computations in one process (emulation)"
    return summary, run.trajectory.array()
