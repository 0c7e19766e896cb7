"""Single-threaded BLAS sections, with one cached :class:`threadpoolctl.ThreadpoolController`.

``threadpool_limits(...)`` inspects every loaded shared library at each call
(~0.4 ms, several ms on a loaded machine); the estimators enter such a
section once per chunk, so the controller is built once per process (numpy's
BLAS, the one ``np.matmul`` calls, is loaded with numpy, before any call).

Concurrent threads (the threading backend, a dask worker's threads) share one
section: each thread entering sets one thread, and only the last to leave
restores the original count. With a limiter per thread, one thread's exit
restored multi-threaded BLAS while another thread was inside its section, and
that gemm then rounded differently (bootstrap replicates ~1e-17 off the
sequential run's).
"""

from __future__ import annotations

import contextlib
import functools
import threading

_LOCK = threading.Lock()
_ACTIVE = {"depth": 0, "limiter": None}


@functools.lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def single_thread_blas():
    """A context manager limiting the BLAS libraries of this process to one thread (shared by the threads
    inside one at the same time; nested sections are fine)."""
    with _LOCK:
        # every entry sets one thread: where the BLAS keeps its count per calling thread (seen with two OpenBLAS
        # libraries loaded), the first thread's setting would not reach the others; the first entry's limiter
        # holds the original count, which the last thread out restores
        limiter = _controller().limit(limits=1, user_api="blas")
        if _ACTIVE["depth"] == 0:
            _ACTIVE["limiter"] = limiter
        _ACTIVE["depth"] += 1
    try:
        yield
    finally:
        with _LOCK:
            _ACTIVE["depth"] -= 1
            if _ACTIVE["depth"] == 0:
                _ACTIVE["limiter"].restore_original_limits()
                _ACTIVE["limiter"] = None
