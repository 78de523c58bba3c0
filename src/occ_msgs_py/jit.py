"""numba settings shared by every package of the project; import before any parallel kernel runs.

Threading layer: numba prefers GNU OpenMP, whose worker threads busy-wait between parallel
regions. On this project's 2-core machines the fusion node runs beside the tracker (and the
benchmark beside whatever else runs), and a spinning worker then fights the other process for
its core. Measured with ``occ-mocap bench-fusion /tmp/fseq_hard --frames 10 --threads 2`` back to
back on one machine: 6.8 and 14.5 fps with the OpenMP layer, 40.8 and 43.4 fps with the
``workqueue`` layer (41.0 and 43.8 with OpenMP and ``OMP_WAIT_POLICY=PASSIVE``). So the
``workqueue`` layer is the default here; ``NUMBA_THREADING_LAYER`` in the environment still wins.

The ``workqueue`` layer is not thread safe: two threads that launch parallel kernels at the same
time abort the process (seen with two fusion nodes in one process, each fusing on its own
thread). Code that runs parallel kernels on a thread of its own holds :data:`PARALLEL_LOCK`
around them (the fusion node's work thread does).
"""

import os
import threading

import numba

#: Held around parallel kernels launched from threads other than the main one (see above).
PARALLEL_LOCK = threading.Lock()

DEFAULT_THREADING_LAYER = 'workqueue'

if 'NUMBA_THREADING_LAYER' not in os.environ:
    numba.config.THREADING_LAYER = DEFAULT_THREADING_LAYER
