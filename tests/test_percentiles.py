"""percentile_rows: np.percentile's values along the last axis, bit for bit, on both paths."""

import numpy as np
import pytest

from kinsens.mechanisms import compiled
from kinsens.montecarlo import percentiles as pr
from kinsens.montecarlo.percentiles import percentile_rows

needs_numba = pytest.mark.skipif(not compiled.available(), reason="numba is not installed (the numpy path is used)")

QS = [95, 95.0, 50, [0.135, 50.0, 99.865], 0, 100, [0, 100], [12.5, 12.5, 99.9], 0.001]


def _same(got, want):
    """Equal values, NaN where NaN, the same shape and dtype."""
    assert got.shape == want.shape and got.dtype == want.dtype
    assert np.array_equal(got, want, equal_nan=True)


def _rows(kind, m, n, rng):
    if kind == "normal":
        return rng.normal(size=(m, n))
    if kind == "ties":  # few distinct values; + 0.0 turns np.round's -0.0 into 0.0 (see test_signed_zero_ties)
        return np.round(rng.normal(size=(m, n)) * 2) + 0.0
    if kind == "heavy":
        return rng.standard_cauchy(size=(m, n))
    if kind == "constant":
        return np.full((m, n), 0.25)
    if kind == "nan":
        a = rng.normal(size=(m, n))
        a[1, rng.integers(n)] = np.nan
        return a
    if kind == "inf":
        a = rng.normal(size=(m, n))
        a[0, rng.integers(n)] = np.inf
        a[2, rng.integers(n)] = -np.inf
        return a
    raise AssertionError(kind)


@needs_numba
@pytest.mark.parametrize("n", [1, 2, 3, 17, pr.SHORT, pr.SHORT + 1, 5003, 40000])
@pytest.mark.parametrize("kind", ["normal", "ties", "heavy", "constant", "nan", "inf"])
def test_compiled_equals_numpy(n, kind):
    rng = np.random.default_rng([n, len(kind)])
    a = _rows(kind, 4, n, rng)
    with np.errstate(invalid="ignore"):  # inf - inf in the interpolation, numpy's too
        for q in QS:
            _same(percentile_rows(a, q, compiled=True), np.percentile(a, q, axis=-1))


@needs_numba
def test_layouts_and_leading_axes():
    """A strided view (a chunk's error norm is one plane of its outputs) and several leading axes."""
    rng = np.random.default_rng(7)
    Y = rng.normal(size=(5, 3, 6000))
    view = Y[:, 1, :]
    assert not view.flags.c_contiguous
    q = [0.135, 50.0, 99.865]
    _same(percentile_rows(view, 95, compiled=True), np.percentile(view, 95, axis=-1))
    _same(percentile_rows(Y, q, compiled=True), np.percentile(Y, q, axis=-1))
    _same(percentile_rows(Y[0, 0], q, compiled=True), np.percentile(Y[0, 0], q, axis=-1))  # one row


@needs_numba
def test_missed_brackets_fall_back_exactly():
    """A row whose strided sample is unrepresentative: every sampled value is 0 and the rest are not, so the
    brackets miss the wanted ranks and the row is selected whole; the values are still numpy's."""
    rng = np.random.default_rng(3)
    n = 50000
    step = n // pr.SAMPLE
    a = rng.uniform(1.0, 2.0, size=(3, n))
    a[:, ::step] = 0.0
    a[1, ::step] = 5.0
    for q in QS:
        _same(percentile_rows(a, q, compiled=True), np.percentile(a, q, axis=-1))


@needs_numba
def test_monte_carlo_shaped_rows():
    """Rows like a flagship chunk's (14 Saltelli rows per base sample, QMC-like structure, 57,344 values)."""
    rng = np.random.default_rng(11)
    base = np.sort(rng.normal(size=4096))
    a = np.stack([np.repeat(base, 14) * s + rng.normal(scale=1e-3, size=4096 * 14) for s in (1.0, -2.0, 0.5)])
    for q in ([0.135, 50.0, 99.865], 95):
        _same(percentile_rows(a, q, compiled=True), np.percentile(a, q, axis=-1))


def test_numpy_path_is_numpy():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3000))
    for q in QS:
        _same(percentile_rows(a, q, compiled=False), np.percentile(a, q, axis=-1))
    with compiled.numpy_paths():
        _same(percentile_rows(a, 95), np.percentile(a, 95, axis=-1))


@needs_numba
def test_signed_zero_ties():
    """-0.0 and 0.0 compare equal, so which of them lands on a rank depends on the selection algorithm
    (numpy's introselect or this one): the values are equal, a zero's sign may differ."""
    a = np.array([[-0.0, 0.0, 1.0, -1.0] * 1000])
    got, want = percentile_rows(a, 50, compiled=True), np.percentile(a, 50, axis=-1)
    assert got == want  # 0.0 == -0.0


def test_bad_percentiles_refused():
    a = np.zeros((2, 3000))
    for compiled_path in ([True] if compiled.available() else []) + [False]:
        with pytest.raises(ValueError, match=r"range \[0, 100\]"):
            percentile_rows(a, 101, compiled=compiled_path)


def test_other_dtypes_shapes_and_read_only_rows_take_numpys_path():
    """numpy divides q by 100 in q's own dtype, keeps q's shape and takes read-only rows: those cases are
    np.percentile's own result, whatever the path."""
    rng = np.random.default_rng(9)
    a = rng.normal(size=(3, 5000))
    ro = a.copy()
    ro.flags.writeable = False
    cases = [(a, np.float32(99.865)), (a, np.array([95.0, 50.0], dtype=np.float32)), (a, np.float16(95)),
             (a, np.array([[5.0, 50.0], [95.0, 99.0]])), (ro, 95), (a.astype(np.float32), 95), (np.arange(5000), 50)]
    for x, q in cases:
        want = np.percentile(x, q, axis=-1)
        got = percentile_rows(x, q)
        assert got.shape == want.shape and got.dtype == want.dtype
        assert np.array_equal(got, want)


@needs_numba
def test_the_kernel_is_built_once_from_several_threads():
    """The first calls from several threads at once (the threading backend, a dask worker's threads) build the
    kernel once; a second build after cache_clear finds its helpers compiled and does not fail."""
    import threading

    pr._build.cache_clear()
    a = np.random.default_rng(2).normal(size=(2, 4000))
    want = np.percentile(a, 95, axis=-1)
    out, errors = [], []

    def call():
        try:
            out.append(percentile_rows(a, 95, compiled=True))
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=call) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:1]
    assert all(np.array_equal(o, want) for o in out) and len(out) == 4
    pr._build.cache_clear()
    assert np.array_equal(percentile_rows(a, 95, compiled=True), want)
