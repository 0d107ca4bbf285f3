"""One BLAS thread for the process: the MPC's small matrix products without thread contention.

NumPy's OpenBLAS starts one thread per core for every product above a small size. The MPC's
products are small (at N = 20 on the UR5 the Gauss-Newton Hessian ``A^T A`` of 160 x 114, the
rows ``G u`` of 564 x 114), and on a machine whose cores are busy with other work the BLAS
threads wait for each other: measured on the shared 2-core development machine at load average
3-4, ``A^T A`` took 1.7-2.9 ms with OpenBLAS's default threads and 0.18 ms with one, and the
UR5's N = 20 MPC step had a median of 9.3 ms against 1.8 ms (docs/performance.md, "Issue 10 at
N = 20"). A controller's process wants one thread per controller; the ``vampc`` command line
asks for it (:func:`limit_blas_threads`, through threadpoolctl, which finds the BLAS libraries
the process loaded: OpenBLAS, MKL, BLIS) unless the environment chose a number.

The results do not depend on it: OpenBLAS splits a product into blocks whose sums are rounded
the same way whatever the thread count (docs/reliability.md, "Reproducibility": the same
``trajectory.csv`` with ``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import os

__all__ = ["THREAD_VARIABLES", "limit_blas_threads"]

#: Environment variables that choose the BLAS thread count; when one is set it is respected.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")


def limit_blas_threads(n_threads: int = 1) -> bool:
    """Use ``n_threads`` BLAS threads in this process and in the processes it starts.

    Does nothing when one of :data:`THREAD_VARIABLES` is set (the user chose). Otherwise sets
    ``OPENBLAS_NUM_THREADS`` for child processes (a Dask worker reads it when it imports NumPy)
    and limits the BLAS libraries this process has loaded (NumPy's) with
    ``threadpoolctl.threadpool_limits``.

    Args:
        n_threads: Number of BLAS threads, >= 1.

    Returns:
        Whether a BLAS library of this process was limited (False: the environment chose, or
        threadpoolctl found none; then nothing changed here).

    Raises:
        ValueError: If ``n_threads`` < 1.
    """
    if n_threads < 1:
        raise ValueError(f"n_threads must be >= 1, got {n_threads}")
    if any(os.environ.get(name) for name in THREAD_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = str(n_threads)
    import numpy  # noqa: F401  (the BLAS to limit is the one NumPy loads)
    from threadpoolctl import threadpool_info, threadpool_limits

    if not any(lib.get("user_api") == "blas" for lib in threadpool_info()):
        return False
    threadpool_limits(limits=n_threads, user_api="blas")
    return True
