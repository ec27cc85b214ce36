"""Random formations of the paper's size, valid as check_config sees them (bench helper)."""

from __future__ import annotations

import numpy as np
from k4_formation_agent.core.checks import parse_spec
from k4_formation_agent.core.errors import ConfigError
from k4_formation_agent.core.geometry import pairwise_squared_distances

PAPER_D2 = [16.0, 25.0, 10.0, 17.0, 18.0, 5.0]
PAPER_SIZE = float(np.sqrt(np.mean(PAPER_D2)))


def random_specs(n: int, rng: np.random.Generator):
    """Yield n FormationSpecs: four points uniform in a square, rescaled to rms 3.89 m, alpha 1."""
    k = 0
    while k < n:
        d2 = pairwise_squared_distances(rng.uniform(-1, 1, (4, 2)))
        d2 = d2 * (PAPER_SIZE ** 2 / np.mean(d2))
        try:
            spec = parse_spec({'desired_squared_distances': [float(x) for x in d2],
                               'alpha': 1.0})
        except ConfigError:
            continue            # e.g. a virtual base collinear to rounding
        k += 1
        yield spec
