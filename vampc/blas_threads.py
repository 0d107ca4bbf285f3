"""One BLAS thread for the process: the MPC's small matrix products without thread contention.

NumPy's OpenBLAS starts one thread per core for every product above a small size. The MPC's
products are small (at N = 20 on the UR5 the Gauss-Newton Hessian ``A^T A`` of 160 x 114, the
rows ``G u`` of 564 x 114), and on a machine whose cores are busy with other work the BLAS
threads wait for each other: measured on the shared 2-core development machine at load average
3-4, ``A^T A`` took 1.7-2.9 ms with OpenBLAS's default threads and 0.18 ms with one, and the
UR5's N = 20 MPC step had a median of 9.3 ms against 1.8 ms (docs/performance.md, "Issue 10 at
N = 20"). A controller's process wants one thread per controller; the ``vampc`` command line
asks for it (:func:`limit_blas_threads`) unless the environment chose a number.

The results do not depend on it: OpenBLAS splits a product into blocks whose sums are rounded
the same way whatever the thread count (docs/reliability.md, "Reproducibility": the same
``trajectory.csv`` with ``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import ctypes
import glob
import os

__all__ = ["THREAD_VARIABLES", "limit_blas_threads"]

#: Environment variables that choose the BLAS thread count; when one is set it is respected.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")

# The setter of the thread count in NumPy's bundled OpenBLAS (scipy-openblas, 64-bit integers
# and plain) and in a system OpenBLAS.
_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)


def _openblas_libraries() -> list[str]:
    """Paths of the OpenBLAS libraries bundled with NumPy (``numpy.libs``), possibly none."""
    import numpy as np

    site = os.path.dirname(os.path.dirname(os.path.abspath(np.__file__)))
    return sorted(glob.glob(os.path.join(site, "numpy.libs", "*openblas*")))


def limit_blas_threads(n_threads: int = 1) -> bool:
    """Use ``n_threads`` BLAS threads in this process and in the processes it starts.

    Does nothing when one of :data:`THREAD_VARIABLES` is set (the user chose). Otherwise sets
    ``OPENBLAS_NUM_THREADS`` for child processes (a Dask worker reads it when it imports NumPy)
    and calls OpenBLAS's ``set_num_threads`` in NumPy's already loaded library.

    Args:
        n_threads: Number of BLAS threads, >= 1.

    Returns:
        Whether this process's OpenBLAS was told (False: the environment chose, or NumPy's BLAS
        is not an OpenBLAS with a known setter; then nothing changed here).

    Raises:
        ValueError: If ``n_threads`` < 1.
    """
    if n_threads < 1:
        raise ValueError(f"n_threads must be >= 1, got {n_threads}")
    if any(os.environ.get(name) for name in THREAD_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = str(n_threads)
    handles: list[ctypes.CDLL] = []
    for path in _openblas_libraries():
        try:
            handles.append(ctypes.CDLL(path))
        except OSError:
            continue
    handles.append(ctypes.CDLL(None))  # a system OpenBLAS NumPy was linked against
    for handle in handles:
        for name in _SETTERS:
            setter = getattr(handle, name, None)
            if setter is not None:
                setter(ctypes.c_int(n_threads))
                return True
    return False
