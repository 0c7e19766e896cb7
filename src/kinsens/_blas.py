"""Single-threaded BLAS sections, with one cached :class:`threadpoolctl.ThreadpoolController`.

``threadpool_limits(...)`` inspects every loaded shared library at each call
(~0.4 ms, several ms on a loaded machine); the estimators enter such a
section once per chunk, so the controller is built once per process (numpy's
BLAS, the one ``np.matmul`` calls, is loaded with numpy, before any call).
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_thread_blas():
    """A context manager limiting the BLAS libraries of this process to one thread."""
    return _controller().limit(limits=1, user_api="blas")
