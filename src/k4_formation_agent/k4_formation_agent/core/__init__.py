"""
Pure numerical core of k4_formation: numpy (and PyYAML to read files), never rclpy.

The layers, lowest first; a module imports only from layers below its own (a test checks
it, and that no import, function-local or not, closes a circle):

0. ``errors``: the one-line refusals every layer raises (ConfigError, StabilityError);
   ``scalar``: one agent's step in plain floats, the only implementation of its decision
   (the agents run it as Python, ``jit`` compiles the same functions).
1. ``geometry``: the K4 graph, realizability, MDS; ``rosyaml``: params files as rcl types them;
   ``barrier``: the safety filter's exact solver and escapes on component arrays (batches);
   ``schedule``: which law a switching law (hybrid, lifted) runs at each step.
2. ``laws``: the paper's two laws (and their enum); ``kinematics``: robots' command maps and
   limits (and their enum); ``safety``: the safety filter and the deadlock escapes;
   ``separation``: what a run records about safety (closest approach, deadlocks).
3. ``keys``: the key table, one record per parameter; ``spec``: FormationSpec, the formation's
   data and derived geometry; ``world``: the simulated world; ``critical``: the gradient
   potential's critical points (it needs only the laws); ``jit``: the scalar tier compiled
   (numba, optional), with its loop over samples; ``prediction``: each agent's own motion over
   the loop's delay (``delay_compensation``).
4. ``settings``: per-node settings read from the key table (no model, no analysis);
   ``scenario``: what every node announces, and the check that they agree;
   ``command``: one agent's command (gain, safety filter, limits);
   ``batch``: many samples' Euler steps at once (the basin study's kernel); ``keydocs``:
   the docs' key table, generated from the key table.
5. ``model``: the centralised model (one step of every agent, whole runs);
   ``linearization``: the law at its target (its fit, Hessian, spectrum, the Euler bound).
6. ``analysis``: convergence rates, the recommended virtual agent, alpha and gains;
   ``watch``: the deadlock watch on one agent's measurements (it needs the model);
   ``basin_events``: the schedule and the watch, vectorised for the basin's checks.
7. ``checks``: the refusals, resolutions and warnings that need the model or the analysis;
   ``latency``: the loop's delay judged at the target (the bound, the compensation, the
   per-agent gains for a long loop: it needs the analysis).
8. ``basin``: basins of attraction over many samples; ``report``: run summaries.
9. ``basin_delay``: the basin of the delayed loop (``loop_delay_steps``) at the scenario's dt.

New code goes into the lowest layer whose imports it needs (see docs/development.md).
"""

#: The layers of the core, lowest first (see the module docstring).
LAYERS: tuple[tuple[str, ...], ...] = (
    ('errors', 'scalar'),
    ('geometry', 'rosyaml', 'barrier', 'schedule'),
    ('laws', 'kinematics', 'safety', 'separation'),
    ('keys', 'spec', 'world', 'critical', 'jit', 'prediction'),
    ('settings', 'scenario', 'command', 'batch', 'keydocs'),
    ('model', 'linearization'),
    ('analysis', 'watch', 'basin_events'),
    ('checks', 'latency'),
    ('basin', 'report'),
    ('basin_delay',),
)

__all__ = ['LAYERS']
