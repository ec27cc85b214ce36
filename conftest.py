"""The whole suite's set-up (tests/ and every package's src/*/test/ alike)."""

import multiprocessing

# The suite runs in pytest-xdist workers, processes full of DDS threads: a fork there copies
# whatever lock a thread held at that moment.  The one user of multiprocessing, flake8 in the
# lint tests, then hung a worker until its timeout (seen once in a parallel run).  Spawned
# children start clean.  (`colcon test` runs each package's lint alone: not affected.)
multiprocessing.set_start_method('spawn', force=True)


def pytest_collection_modifyitems(items):
    """
    Run the tests marked ``slow`` first (whole systems in real time, tens of seconds each).

    In parallel the suite's length is the busiest worker's: started last, one of them would
    keep a worker busy after the other has run out of tests.  (Order is all it changes:
    every test claims its own set-up.)
    """
    items.sort(key=lambda item: item.get_closest_marker('slow') is None)
