"""
k4_formation_sim: the simulator node, the centralised runner and analysis tools.

Its nodes start numpy with one BLAS thread, as :mod:`k4_formation_agent` chooses (and says
why): imported here, before any module of this package imports numpy.
"""

import k4_formation_agent  # noqa: F401
