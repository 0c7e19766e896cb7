"""per_sample: a mechanism's per-machine preparation kept for read-only sample blocks, and PAR2's use of it."""

import gc

import numpy as np
import pytest

from kinsens.mechanisms import base, compiled
from kinsens.mechanisms.par2 import PAR2


def _read_only(a):
    a.flags.writeable = False
    return a


def _kept_blocks(n, key):
    """``n`` read-only blocks, each given one 800-byte preparation under ``key``, oldest first."""
    blocks = [_read_only(np.zeros((2, 2))) for _ in range(n)]
    for r in blocks:
        base.per_sample(r, key, lambda: (np.zeros(100),))
    return blocks


def _counting():
    calls = []

    def build():
        calls.append(1)
        return (np.arange(4.0),)

    return calls, build


def test_read_only_rows_build_once_writable_rows_every_time():
    rows = np.zeros((5, 3))
    calls, build = _counting()
    base.per_sample(rows, "k", build)
    base.per_sample(rows, "k", build)
    assert len(calls) == 2  # writable: may have changed under the same identity
    rows.flags.writeable = False
    first = base.per_sample(rows, "k", build)
    assert base.per_sample(rows, "k", build) is first and len(calls) == 3
    base.per_sample(rows, "other key", build)
    assert len(calls) == 4


def test_kept_preparation_is_dropped_with_its_rows():
    rows = _read_only(np.zeros((5, 3)))
    base.per_sample(rows, "k", lambda: (np.ones(3),))
    ident = id(rows)
    assert ident in base._PER_SAMPLE
    del rows
    gc.collect()
    assert ident not in base._PER_SAMPLE


def test_byte_bound_drops_the_oldest_and_never_keeps_an_oversized_block(monkeypatch):
    monkeypatch.setattr(base, "PER_SAMPLE_MAX_BYTES", 3 * 800)
    monkeypatch.setattr(base, "_PER_SAMPLE", {})
    blocks = _kept_blocks(4, "k")
    assert [id(b) for b in blocks[1:]] == list(base._PER_SAMPLE)  # the oldest dropped
    big = _read_only(np.zeros((2, 2)))
    value = base.per_sample(big, "k", lambda: (np.zeros(1000),))
    assert value[0].shape == (1000,)
    assert "k" not in base._PER_SAMPLE.get(id(big), (None, {}))[1]  # over the bound alone: not kept


@pytest.mark.skipif(not compiled.available(), reason="numba is not installed (the numpy path is used)")
@pytest.mark.parametrize("model", ["closed-loop", "chain-sum"])
def test_par2_kept_geometry_gives_the_same_bits_and_follows_the_geometry(model):
    """A read-only block evaluated twice (kept geometry) and a writable copy (built afresh) give the same bits;
    a PAR2 of another geometry on the same rows gets its own preparation, not the first machine's."""
    rng = np.random.default_rng(4)
    a, b = PAR2(), PAR2(La1=405.0, Lb2=598.0)
    q = a.inverse(np.array([[0.0, 560.0], [40.0, 520.0]]))
    dp = rng.normal(scale=0.05, size=(3000, a.n_sources))
    ro = _read_only(dp.copy())
    fresh = a.perturbed_position(model, q, dp)[0]
    assert a.perturbed_position(model, q, ro)[0].tobytes() == fresh.tobytes()
    assert a.perturbed_position(model, q, ro)[0].tobytes() == fresh.tobytes()  # from the kept preparation
    qb = b.inverse(np.array([[0.0, 560.0], [40.0, 520.0]]))
    assert b.perturbed_position(model, qb, ro)[0].tobytes() == b.perturbed_position(model, qb, dp)[0].tobytes()


def test_an_old_block_gets_a_new_key_and_the_least_recently_used_go(monkeypatch):
    """A block used again is the most recent: a new preparation for it evicts the blocks used least recently,
    not itself; a preparation that shares memory with its rows is not kept (it would keep them alive)."""
    monkeypatch.setattr(base, "PER_SAMPLE_MAX_BYTES", 3 * 800)
    monkeypatch.setattr(base, "_PER_SAMPLE", {})
    blocks = _kept_blocks(3, "a")
    base.per_sample(blocks[0], "b", lambda: (np.zeros(100),))  # 4 x 800 bytes: the least recently used goes
    assert list(base._PER_SAMPLE) == [id(blocks[2]), id(blocks[0])]
    assert set(base._PER_SAMPLE[id(blocks[0])][1]) == {"a", "b"}
    rows = _read_only(np.zeros((4, 3)))
    base.per_sample(rows, "view", lambda: (rows[:, 0],))
    assert id(rows) not in base._PER_SAMPLE


def test_threads_share_the_kept_preparations(monkeypatch):
    """Several threads at once (the threading and dask backends): no error, and every value is its rows' own."""
    import threading

    monkeypatch.setattr(base, "PER_SAMPLE_MAX_BYTES", 20 * 80)
    monkeypatch.setattr(base, "_PER_SAMPLE", {})
    errors = []

    def work(seed):
        rng = np.random.default_rng(seed)
        try:
            for _ in range(3000):
                r = _read_only(rng.normal(size=(2, 5)))
                got = base.per_sample(r, "sum", lambda r=r: (r.sum(axis=0) + np.zeros(5),))
                assert np.array_equal(got[0], r.sum(axis=0))
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:1]


@pytest.mark.skipif(not compiled.available(), reason="numba is not installed (the numpy path is used)")
@pytest.mark.parametrize("model", ["closed-loop", "chain-sum"])
def test_par2_kept_floats_is_what_the_kernel_keeps(model, monkeypatch):
    """The memory estimate's floats per row (PAR2.kept_floats) are the bytes the kernel keeps for a block."""
    monkeypatch.setattr(base, "_PER_SAMPLE", {})
    m = PAR2()
    n = 1000
    rows = _read_only(np.random.default_rng(5).normal(scale=0.05, size=(n, m.n_sources)))
    m.perturbed_position(model, m.inverse(np.array([[0.0, 560.0]])), rows)
    (_, kept), = base._PER_SAMPLE.values()
    (_, nbytes), = kept.values()
    assert nbytes == 8 * n * m.kept_floats(model)


def test_expected_says_what_enabled_says_without_importing_numba(monkeypatch):
    for flag in ("", "0", "1", "yes"):
        monkeypatch.setenv("KINSENS_NO_NUMBA", flag)
        assert compiled.expected() == compiled.enabled()
