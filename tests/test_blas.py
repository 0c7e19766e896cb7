"""single_thread_blas: nested sections; the threads of the threading backend are tested in
tests/test_montecarlo.py (test_threading_backend_from_a_fresh_process: bit for bit the sequential run)."""

import numpy as np  # noqa: F401 - loads the BLAS that threadpoolctl reports

from threadpoolctl import threadpool_info

from kinsens._blas import single_thread_blas


def _blas_threads():
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_nested_sections_restore_the_count_at_the_end():
    original = _blas_threads()
    with single_thread_blas():
        with single_thread_blas():  # nested
            assert set(_blas_threads()) == {1}
        assert set(_blas_threads()) == {1}
    assert _blas_threads() == original
