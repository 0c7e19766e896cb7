"""kinsens' Saltelli design equals SALib's sampler bit for bit."""

import numpy as np
import pytest
from SALib.sample import sobol as salib_sample

from kinsens.montecarlo.designs import saltelli_sample


@pytest.mark.parametrize("second", [False, True])
@pytest.mark.parametrize("D, N, seed", [(1, 4, 0), (3, 16, 7), (12, 64, 2026)])
def test_saltelli_sample_is_salib_bit_for_bit(second, D, N, seed):
    dists = ["unif", "norm", "triang"] * 4
    bounds = {"unif": [-0.1, 0.1], "norm": [0.0, 0.05], "triang": [-0.2, 0.3, 0.5]}
    problem = {"num_vars": D, "names": [f"s{j}" for j in range(D)], "dists": dists[:D],
               "bounds": [bounds[d] for d in dists[:D]]}
    ref = salib_sample.sample(problem, N, calc_second_order=second, scramble=True, seed=seed)
    got = saltelli_sample(problem, N, calc_second_order=second, seed=seed)
    assert got.shape == ref.shape == (N * (2 * D + 2 if second else D + 2), D)
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("second", [False, True])
def test_saltelli_sample_in_blocks_is_salib_bit_for_bit(monkeypatch, second):
    """Built and scaled a few base points at a time; and the rows assembled from the scaled A and B
    (SaltelliRows, what the Monte-Carlo workers keep), placed in the active columns of a wider array."""
    from kinsens.montecarlo import designs

    monkeypatch.setattr(designs, "_SALTELLI_BLOCK", 5)  # 64 base points: 13 blocks, the last one short
    D, N = 4, 64
    problem = {"num_vars": D, "names": [f"s{j}" for j in range(D)], "dists": ["unif", "norm", "triang", "truncnorm"],
               "bounds": [[-0.1, 0.1], [0.0, 0.05], [-0.2, 0.3, 0.5], [-0.1, 0.1, 0.0, 0.03]]}
    ref = salib_sample.sample(dict(problem), N, calc_second_order=second, scramble=True, seed=11)
    got = saltelli_sample(problem, N, calc_second_order=second, seed=11)
    assert problem["sample_scaled"]
    np.testing.assert_array_equal(got, ref)
    from scipy.stats import qmc
    from SALib.util import scale_samples

    base = qmc.Sobol(d=2 * D, scramble=True, seed=11).random(N)
    A, B = (scale_samples(np.ascontiguousarray(base[:, k]), dict(problem)) for k in (slice(0, D), slice(D, None)))
    cols = np.array([0, 2, 3, 5])
    rows = designs.SaltelliRows(A, B, np.eye(D, dtype=bool), second, 7, cols)
    full = rows.full()
    assert full.shape == (len(ref), 7) == rows.shape
    assert full[:, cols].tobytes() == np.ascontiguousarray(ref).tobytes() and not full[:, [1, 4, 6]].any()
    for max_rows in (1, 7, 100):  # whole base points per block, at least one
        got = np.concatenate([b for _, _, b in rows.blocks(max_rows)])
        assert got.tobytes() == full.tobytes()


def test_saltelli_rows_keep_their_assembled_blocks_within_the_bound(monkeypatch):
    """A design within ASSEMBLED_MAX_FLOATS assembles its blocks once (read-only, the same bits); a task still
    pickles the base matrices only; a larger design is assembled on every call."""
    import pickle

    from kinsens.montecarlo import designs

    rng = np.random.default_rng(3)
    A, B = rng.random((32, 3)), rng.random((32, 3))
    rows = designs.SaltelliRows(A, B, np.eye(3, dtype=bool), False, 5, np.array([0, 1, 3]))
    fresh = designs.SaltelliRows(A, B, np.eye(3, dtype=bool), False, 5, np.array([0, 1, 3]))
    calls = []
    base = designs.SaltelliRows.base_rows
    monkeypatch.setattr(designs.SaltelliRows, "base_rows", lambda self, *a: calls.append(1) or base(self, *a))
    first = list(rows.blocks(40))
    again = list(rows.blocks(40))
    assert len(calls) == len(first) == 4  # 8 base points (5 rows each) a block: assembled once
    assert all(a is b and not a.flags.writeable for (_, _, a), (_, _, b) in zip(first, again))
    assert np.concatenate([b for *_, b in again]).tobytes() == fresh.full().tobytes()
    assert len(pickle.dumps(rows)) == len(pickle.dumps(fresh))  # the kept rows do not travel
    monkeypatch.setattr(designs, "ASSEMBLED_MAX_FLOATS", rows.shape[0] * rows.shape[1] - 1)
    calls.clear()
    list(fresh.blocks(40))
    list(fresh.blocks(40))
    assert len(calls) == 8
