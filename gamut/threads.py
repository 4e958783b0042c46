"""One BLAS thread, so that a mapping gives the same bits in every process.

OpenBLAS divides a matrix product among its threads, for some shapes along the inner
dimension, so the thread count changes how each sum is rounded: on the card of
:func:`gamut.document.examples.card` (10 ppi, the cluster method) the composite weights of
one BLAS thread and of two differ in 4,089 of 40,698 values, by up to 0.0105, and error
diffusion turns that into thousands of different dots. The count differs between the
processes that prepare one job: a daemon's workers (OpenBLAS's default, one thread a core),
Dask's workers (its nanny sets ``OPENBLAS_NUM_THREADS=1``, and in the process that starts a
local cluster too, for every child started after it), ``printerctl proof``, a job prepared
again after a restart on another machine. A resumed sheet must print the dots of its first
preparation, so the mapping's products run on one BLAS thread wherever they run; the
mapping's parallelism is its own (numba kernels, band threads), whose results do not
depend on the thread count.

The limit is process-wide and stays set (:func:`one_blas_thread` is called where a mapping
or a halftone starts): a limit set and restored around each call would let one thread's
restore change the thread count of a product another thread is computing.

References
----------
threadpoolctl, https://github.com/joblib/threadpoolctl (the BLAS libraries loaded in the
process, and their thread counts at run time).
"""

from __future__ import annotations

__all__ = ["one_blas_thread"]


def one_blas_thread() -> None:
    """Set every BLAS library loaded in this process to one thread (idempotent, cheap)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
