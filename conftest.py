"""The whole suite's set-up (tests/ and every package's src/*/test/ alike)."""

import multiprocessing

# One BLAS thread, the packages' choice, made on their import (k4_formation_agent/__init__):
# imported here before any test module imports numpy, so the workers and every process they
# start inherit it.
import k4_formation_agent  # noqa: F401
import pytest

# The suite runs in pytest-xdist workers, processes full of DDS threads: a fork there copies
# whatever lock a thread held at that moment.  The one user of multiprocessing, flake8 in the
# lint tests, then hung a worker until its timeout (seen once in a parallel run).  Spawned
# children start clean.  (`colcon test` runs each package's lint alone: not affected.)
multiprocessing.set_start_method('spawn', force=True)


#: The xdist group (``--dist loadgroup``) of the tests marked ``realtime``: one worker runs
#: them all, one after another.
REALTIME_GROUP = 'realtime'


def pytest_collection_modifyitems(items):
    """
    Run the tests marked ``realtime`` first, in one lane; then those marked ``slow``.

    ``realtime``: a test that judges a real-time loop (its convergence, its delays, its
    watchdogs).  Two or three of them at once, beside the other workers' CPU-bound tests and
    a loaded machine, starved one another's 50 ms loops (measured: one run in four failed).
    They go to one xdist group, so one worker runs them one after another while the other
    workers run the rest; they are mostly waiting, so the lane costs little CPU.

    ``slow`` (whole systems, tens of seconds each): started last, one of them would keep a
    worker busy after the others have run out of tests.  Order and grouping are all this
    changes: every test claims its own set-up.
    """
    for item in items:
        if item.get_closest_marker('realtime') is not None:
            item.add_marker(pytest.mark.xdist_group(REALTIME_GROUP))
    items.sort(key=lambda item: (item.get_closest_marker('realtime') is None,
                                 item.get_closest_marker('slow') is None))
