"""numba settings shared by every package of the project; import before any parallel kernel runs.

Threading layer: numba prefers GNU OpenMP, whose worker threads busy-wait between parallel
regions. On this project's 2-core machines the fusion node runs beside the tracker (and the
benchmark beside whatever else runs), and a spinning worker then fights the other process for
its core. Measured with ``occ-mocap bench-fusion /tmp/fseq_hard --frames 10 --threads 2`` back to
back on one machine: 6.8 and 14.5 fps with the OpenMP layer, 40.8 and 43.4 fps with the
``workqueue`` layer (41.0 and 43.8 with OpenMP and ``OMP_WAIT_POLICY=PASSIVE``). So the
``workqueue`` layer is the default here; ``NUMBA_THREADING_LAYER`` in the environment still wins.
"""

import os

import numba

DEFAULT_THREADING_LAYER = 'workqueue'

if 'NUMBA_THREADING_LAYER' not in os.environ:
    numba.config.THREADING_LAYER = DEFAULT_THREADING_LAYER
