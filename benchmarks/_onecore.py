"""Import first in a benchmark: one BLAS/OpenMP thread (set before numpy loads) and, where
the OS allows, this process pinned to one CPU, so figures are "on one core"."""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"


def pin_to_one_core() -> None:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
