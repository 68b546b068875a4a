"""One BLAS thread per process. The planners' matrix products are small (a few hundred surface samples × a few
hundred candidates), where OpenBLAS's threads only add hand-offs, and a loaded core turns those into waits:
the same set-cover decision took 151 ms with two OpenBLAS threads beside a busy core and 56 ms with one."""
from __future__ import annotations

import os
import sys

_applied = False


def one_blas_thread() -> None:
    """Caps numpy's BLAS at one thread for the rest of the process and the processes it starts (torch's and
    Open3D's pools are their own). An ``OPENBLAS_NUM_THREADS`` the user set wins."""
    global _applied
    if _applied:
        return
    _applied = True
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # read when OpenBLAS loads: later in this process, and in children
    if "numpy" in sys.modules:  # loaded already: capped at run time
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
