"""
k4_formation_sim: the simulator node, the centralised runner and analysis tools.

One BLAS thread unless the caller chose (``OPENBLAS_NUM_THREADS``): set here, before numpy is
imported.  The thread pool OpenBLAS starts costs every process 0.13 s of CPU (measured here:
importing numpy 0.26 s -> 0.13 s, an agent 0.64 s -> 0.46 s), and a run starts five to seven
of them, each doing 4 x 2 arithmetic.  What a second thread buys: the batch's largest
matmul (200,000 samples) 1.3 x faster; sweeps run one single-threaded worker per core anyway.
"""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
