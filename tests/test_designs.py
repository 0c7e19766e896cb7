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
