"""Tests of kinsens.gsa.sobol: SALib equivalence, analytic values, batch invariance."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from SALib.analyze import sobol as salib_analyze
from SALib.sample import sobol as salib_sample

from kinsens.gsa import sobol
from kinsens.gsa.sobol import (
    SobolEstimate,
    aggregate_gamboa,
    aggregate_gamboa_bootstrap,
    draw_resample_index,
    salib_resample_index,
    saltelli_indices,
    split_saltelli,
)

PI = np.pi
ISHIGAMI = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-PI, PI]] * 3}
ISHIGAMI_AB = [(7.0, 0.1), (5.0, 0.3), (1.0, 1.0), (0.0, 0.5)]


def ishigami(X, a=7.0, b=0.1):
    return np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0])


def ishigami_truth(a=7.0, b=0.1):
    """Analytic S1 and ST of the Ishigami function."""
    v1 = 0.5 * (1 + b * PI**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * PI**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def sample(problem, N, second, seed):
    return salib_sample.sample(problem, N, calc_second_order=second, seed=seed)


def salib(problem, Y, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SALib's own warnings are not ours
        return salib_analyze.analyze(problem, Y, **kw)


@pytest.fixture
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# --------------------------------------------------------------------------- #
# 1. exact agreement with SALib
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("second", [False, True])
def test_equals_salib_point_estimates_and_conf_same_resamples(second):
    N, R, seed = 1024, 100, 7
    X = sample(ISHIGAMI, N, second, seed=3)
    Y = np.stack([ishigami(X, a, b) for a, b in ISHIGAMI_AB])
    r = salib_resample_index(seed, N, R)
    est = saltelli_indices(Y, 3, calc_second_order=second, resample_index=r, keep_resamples=True)
    # the default draw for an int seed > 0 is SALib's draw (transposed)
    est_seed = saltelli_indices(Y, 3, calc_second_order=second, seed=seed)
    for i, y in enumerate(Y):
        ref = salib(ISHIGAMI, y, calc_second_order=second, num_resamples=R, seed=seed,
                    keep_resamples=True)
        for e in (est, est_seed):
            np.testing.assert_allclose(e.S1[i], ref["S1"], rtol=0, atol=1e-10)
            np.testing.assert_allclose(e.ST[i], ref["ST"], rtol=0, atol=1e-10)
            np.testing.assert_allclose(e.S1_conf[i], ref["S1_conf"], rtol=0, atol=1e-10)
            np.testing.assert_allclose(e.ST_conf[i], ref["ST_conf"], rtol=0, atol=1e-10)
            if second:
                # same NaN pattern (lower triangle) and values
                np.testing.assert_allclose(e.S2[i], ref["S2"], rtol=0, atol=1e-10)
                np.testing.assert_allclose(e.S2_conf[i], ref["S2_conf"], rtol=0, atol=1e-10)
            else:
                assert e.S2 is None and e.S2_conf is None
        np.testing.assert_allclose(est.S1_boot[i], ref["S1_conf_all"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.ST_boot[i], ref["ST_conf_all"], rtol=0, atol=1e-10)
        ab = np.r_[y[0 :: X.shape[0] // N], y[X.shape[0] // N - 1 :: X.shape[0] // N]]
        np.testing.assert_allclose(est.variance[i], np.var(ab), rtol=1e-13)
    assert est.S1.shape == (4, 3) and est.S1_boot.shape == (4, R, 3)
    assert est.variance_boot.shape == (4, R) and est.num_resamples == R


def test_resample_index_layout_is_salib_transposed():
    N, R = 64, 5
    r = salib_resample_index(7, N, R)
    assert r.shape == (R, N)
    np.testing.assert_array_equal(r, np.random.default_rng(7).integers(N, size=(N, R)).T)  # same code path (or ints/bools): bit-identical
    np.testing.assert_array_equal(draw_resample_index(N, R, seed=7), r)  # same code path (or ints/bools): bit-identical
    with pytest.raises(ValueError, match="SALib ignores a falsy seed"):
        salib_resample_index(0, N, R)
    with pytest.raises(TypeError, match="'seed' parameter of salib_resample_index"):
        salib_resample_index(None, N, R)


def test_seed_zero_is_a_real_seed():
    X = sample(ISHIGAMI, 256, False, seed=1)
    Y = ishigami(X)
    e0 = saltelli_indices(Y, 3, seed=0)
    assert np.array_equal(e0.S1_conf, saltelli_indices(Y, 3, seed=0).S1_conf)  # same code path (or ints/bools): bit-identical
    assert not np.array_equal(e0.S1_conf, saltelli_indices(Y, 3, seed=1).S1_conf)  # same code path (or ints/bools): bit-identical
    np.testing.assert_array_equal(draw_resample_index(256, 10, 0), draw_resample_index(256, 10, 0))  # same code path (or ints/bools): bit-identical


def test_split_saltelli_matches_salib_layout():
    D, N = 3, 16
    rng = np.random.default_rng(0)
    for second in (False, True):
        step = 2 * D + 2 if second else D + 2
        Y = rng.standard_normal((2, 3, N * step))
        A, B, AB, BA = split_saltelli(Y, D, calc_second_order=second)
        assert A.shape == B.shape == (2, 3, N) and AB.shape == (2, 3, D, N)
        for p in range(2):
            for o in range(3):
                rA, rB, rAB, rBA = salib_analyze.separate_output_values(Y[p, o], D, N, second)
                np.testing.assert_array_equal(A[p, o], rA)  # same code path (or ints/bools): bit-identical
                np.testing.assert_array_equal(B[p, o], rB)  # same code path (or ints/bools): bit-identical
                np.testing.assert_array_equal(AB[p, o], rAB.T)  # same code path (or ints/bools): bit-identical
                if second:
                    np.testing.assert_array_equal(BA[p, o], rBA.T)  # same code path (or ints/bools): bit-identical
                else:
                    assert BA is None


# --------------------------------------------------------------------------- #
# 2. intervals agree statistically with SALib for different resamples
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("salib_seed, our_seed", [(11, 12345), (3, 0)])
def test_conf_statistically_agrees_with_salib(salib_seed, our_seed):
    # Same data, independent bootstrap draws. Each half-width is Z times a
    # sample std over R = 200 replicates, whose relative sampling s.d. is about
    # 1/sqrt(2(R-1)) = 0.05 for near-normal replicates; the ratio of two
    # independent ones has relative s.d. about 0.07, so [0.7, 1.4] is more than
    # 4 s.d. on either side (log scale: -0.36 and +0.34 vs 0.07): the test
    # fails only if the bootstrap definitions differ (e.g. a wrong scale, ddof,
    # Z or resampling of only some blocks), not by chance.
    N, R = 2048, 200
    X = sample(ISHIGAMI, N, False, seed=5)
    Y = ishigami(X)
    ref = salib(ISHIGAMI, Y, calc_second_order=False, num_resamples=R, seed=salib_seed)
    est = saltelli_indices(Y, 3, num_resamples=R, seed=our_seed)
    for ours, theirs in [(est.S1_conf, ref["S1_conf"]), (est.ST_conf, ref["ST_conf"])]:
        ratio = ours / theirs
        assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


# --------------------------------------------------------------------------- #
# 3. analytic values
# --------------------------------------------------------------------------- #
def _close(est, conf, truth, floor):
    # 3 half-widths = ~6 bootstrap s.d.; the floor covers indices whose
    # replicates are almost degenerate. QMC errors are smaller than the iid
    # bootstrap suggests, so this holds for any seed.
    return np.all(np.abs(est - truth) < np.maximum(3 * conf, floor))


@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_ishigami_analytic(seed):
    X = sample(ISHIGAMI, 1024, False, seed=seed)
    est = saltelli_indices(ishigami(X, 7.0, 0.1), 3, seed=seed)
    s1, st = ishigami_truth(7.0, 0.1)
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=1e-4)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=1e-4)
    assert _close(est.S1, est.S1_conf, s1, 0.01), (est.S1, est.S1_conf)
    assert _close(est.ST, est.ST_conf, st, 0.01), (est.ST, est.ST_conf)


@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_linear_model_analytic(seed):
    b = np.array([1.0, 2.0, -3.0, 0.5])
    t = np.array([1.0, 0.5, 2.0, 3.0])
    problem = {"num_vars": 4, "names": list("abcd"), "bounds": [[-ti, ti] for ti in t]}
    X = sample(problem, 1024, False, seed=seed)
    est = saltelli_indices(X @ b, 4, seed=seed)
    truth = b**2 * t**2 / np.sum(b**2 * t**2)  # Var(X_i) = t_i^2 / 3 cancels
    assert _close(est.S1, est.S1_conf, truth, 0.01), (est.S1, truth)
    assert _close(est.ST, est.ST_conf, truth, 0.01), (est.ST, truth)


@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_sobol_g_function_analytic(seed):
    a = np.array([0.0, 1.0, 4.5, 9.0, 99.0, 99.0])
    D = a.size
    problem = {"num_vars": D, "names": [f"x{i}" for i in range(D)], "bounds": [[0, 1]] * D}
    X = sample(problem, 2048, False, seed=seed)
    Y = np.prod((np.abs(4 * X - 2) + a) / (1 + a), axis=1)
    Vi = 1 / (3 * (1 + a) ** 2)
    V = np.prod(1 + Vi) - 1
    s1 = Vi / V
    st = Vi * np.prod(1 + Vi) / (1 + Vi) / V
    est = saltelli_indices(Y, D, seed=seed)
    assert _close(est.S1, est.S1_conf, s1, 0.01), (est.S1, s1)
    assert _close(est.ST, est.ST_conf, st, 0.01), (est.ST, st)


@pytest.mark.parametrize("seed", [0, 12345])
def test_single_active_source(seed):
    X = sample(ISHIGAMI, 1024, True, seed=seed)
    Y = np.sin(X[:, 0]) + 0.3 * X[:, 0] ** 3
    est = saltelli_indices(Y, 3, calc_second_order=True, seed=seed)
    assert _close(est.S1[0], est.S1_conf[0], 1.0, 0.01)
    assert _close(est.ST[0], est.ST_conf[0], 1.0, 0.01)
    # inactive sources: AB_j == A row by row, so exactly zero with zero width
    assert np.all(est.S1[1:] == 0) and np.all(est.ST[1:] == 0)
    assert np.all(est.S1_conf[1:] == 0) and np.all(est.ST_conf[1:] == 0)
    assert est.S2[1, 2] == 0 and est.S2_conf[1, 2] == 0


def test_gamboa_aggregate_estimates_vector_output_index():
    # Y1 = X1, Y2 = 3 X2 with X ~ U(-1, 1): Var(Y1) = 1/3, Var(Y2) = 3, so the
    # generalised index of (Y1, Y2) is S1 = ST = (0.1, 0.9, 0).
    problem = {"num_vars": 3, "names": list("abc"), "bounds": [[-1, 1]] * 3}
    X = sample(problem, 1024, False, seed=4)
    Y = np.stack([X[:, 0], 3 * X[:, 1]])
    est = saltelli_indices(Y, 3, seed=4, keep_resamples=True)
    agg = aggregate_gamboa(est.S1, est.variance)
    conf, boot = aggregate_gamboa_bootstrap(est.S1_boot, est.variance_boot)
    assert boot.shape == (100, 3) and conf.shape == (3,)
    assert _close(agg, conf, [0.1, 0.9, 0.0], 0.01), (agg, conf)
    np.testing.assert_allclose(est.variance, [1 / 3, 3], rtol=0.02)


# --------------------------------------------------------------------------- #
# degenerate outputs
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("second", [False, True])
def test_constant_output_is_nan_without_warnings(second, no_warnings):
    D, N = 3, 256
    X = sample(ISHIGAMI, N, second, seed=2)
    n = X.shape[0]
    step = n // N
    ab_const = np.random.default_rng(0).standard_normal(n)
    ab_const[0::step] = 2.5  # A and B constant, AB (and BA) varying
    ab_const[step - 1 :: step] = 2.5
    Y = np.stack([ishigami(X), np.full(n, 3.7), np.full(n, 0.1), np.zeros(n), ab_const])
    est = saltelli_indices(Y, D, calc_second_order=second, seed=1, keep_resamples=True)
    assert np.all(np.isfinite(est.S1[0])) and np.all(est.S1_conf[0] > 0)
    assert np.all(np.isnan(est.S1[1:])) and np.all(np.isnan(est.ST[1:]))
    assert np.all(est.S1_conf[1:] == 0) and np.all(est.ST_conf[1:] == 0)
    np.testing.assert_array_equal(est.variance[1:], 0.0)  # same code path (or ints/bools): bit-identical
    np.testing.assert_array_equal(est.variance_boot[1:], 0.0)  # same code path (or ints/bools): bit-identical
    np.testing.assert_array_equal(est.S1_boot[1:], 0.0)  # same code path (or ints/bools): bit-identical
    if second:
        iu = np.triu_indices(D, 1)
        assert np.all(np.isnan(est.S2[1:][:, iu[0], iu[1]]))
        assert np.all(est.S2_conf[1:][:, iu[0], iu[1]] == 0)
    # the constant outputs do not perturb the others
    alone = saltelli_indices(Y[0], D, calc_second_order=second, seed=1)
    assert np.array_equal(alone.S1, est.S1[0]) and np.array_equal(alone.ST_conf, est.ST_conf[0])  # same code path (or ints/bools): bit-identical
    # and drop out of the aggregate (zero weight)
    agg = aggregate_gamboa(est.S1, est.variance)
    # (V S + 0) / V: two roundings, so S to 4 ulp (not bit for bit: numpy's SIMD kernels differ between CPUs)
    np.testing.assert_allclose(agg, est.S1[0], rtol=4 * np.finfo(float).eps, atol=0)


# --------------------------------------------------------------------------- #
# 4. bit-identity across batch sizes, leading shapes and blocking
# --------------------------------------------------------------------------- #
FIELDS = ["S1", "S1_conf", "ST", "ST_conf", "S2", "S2_conf", "variance",
          "S1_boot", "ST_boot", "S2_boot", "variance_boot"]


def _batch(N=512, second=True, n_out=36, seed=9):
    X = sample(ISHIGAMI, N, second, seed=seed)
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 10, n_out)
    b = rng.uniform(0, 1, n_out)
    scale = 10.0 ** rng.uniform(-3, 3, n_out)
    return np.stack([s * ishigami(X, ai, bi) + s for ai, bi, s in zip(a, b, scale)])


def _equal(e1: SobolEstimate, e2: SobolEstimate, index=...):
    for f in FIELDS:
        x, y = getattr(e1, f), getattr(e2, f)
        assert np.array_equal(x[index] if index is not ... else x, y, equal_nan=True), f  # same code path (or ints/bools): bit-identical


def test_batch_invariance_bit_identical():
    Y = _batch()
    kw = dict(calc_second_order=True, seed=3, keep_resamples=True)
    full = saltelli_indices(Y, 3, **kw)
    for i in [0, 7, 35]:
        _equal(full, saltelli_indices(Y[i], 3, **kw), i)
        _equal(full, saltelli_indices(Y[i : i + 1], 3, **kw), slice(i, i + 1))
    _equal(full, saltelli_indices(Y[5:17], 3, **kw), slice(5, 17))
    for shape in [(4, 9), (2, 3, 6)]:
        e = saltelli_indices(Y.reshape(shape + Y.shape[-1:]), 3, **kw)
        assert e.S1.shape == shape + (3,) and e.S1_boot.shape == shape + (100, 3)
        assert e.variance.shape == shape
        for f in FIELDS:
            x = getattr(e, f)
            # same code path (or ints/bools): bit-identical
            assert np.array_equal(x.reshape((36,) + x.shape[len(shape):]), getattr(full, f),
                                  equal_nan=True), f
    # a non-C-contiguous input is read correctly
    Yt = np.asfortranarray(Y)
    _equal(full, saltelli_indices(Yt, 3, **kw))


def test_output_blocking_does_not_change_results(monkeypatch):
    Y = _batch(n_out=9)
    kw = dict(calc_second_order=True, seed=3, keep_resamples=True)
    ref = saltelli_indices(Y, 3, **kw)
    N = Y.shape[-1] // 8
    # blocks of a couple of outputs, same resample blocks: bit-identical
    monkeypatch.setattr(sobol, "_MAX_BLOCK_FLOATS", 100 * N)
    _equal(ref, saltelli_indices(Y, 3, **kw))
    # resample blocks of 7 and counts recomputed per output block: same to rounding
    monkeypatch.setattr(sobol, "_MAX_BLOCK_FLOATS", 7 * N)
    monkeypatch.setattr(sobol, "_MAX_COUNT_FLOATS", 7 * N)
    e = saltelli_indices(Y, 3, **kw)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(e, f), getattr(ref, f), rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------- #
# 5. Gamboa aggregation
# --------------------------------------------------------------------------- #
def test_aggregate_gamboa_hand_example(no_warnings):
    S = np.array([[0.2, 0.8], [0.6, 0.4]])
    V = np.array([1.0, 3.0])
    np.testing.assert_allclose(aggregate_gamboa(S, V), [0.5, 0.5])
    # axis: S (Q, P, D) with variance (Q, P), aggregate over P
    S3 = np.stack([S, S[::-1]])
    V3 = np.stack([V, V])
    np.testing.assert_allclose(aggregate_gamboa(S3, V3, axis=1), [[0.5, 0.5], [0.3, 0.7]])
    np.testing.assert_allclose(aggregate_gamboa(S3, V3, axis=-1), [[0.5, 0.5], [0.3, 0.7]])
    # zero total variance: NaN, no warning; a zero-variance NaN term is ignored
    out = aggregate_gamboa(np.array([[np.nan, np.nan], [0.1, 0.2]]), np.array([0.0, 0.0]))
    assert np.all(np.isnan(out))
    out = aggregate_gamboa(np.array([[np.nan, np.nan], [0.1, 0.2]]), np.array([0.0, 2.0]))
    np.testing.assert_allclose(out, [0.1, 0.2])


def test_aggregate_gamboa_weighting_and_identical_poses():
    rng = np.random.default_rng(1)
    S = rng.uniform(0, 1, (5, 3, 4))
    V = rng.uniform(0.1, 2, (5, 3))
    expected = np.einsum("pq,pqd->qd", V, S) / V.sum(axis=0)[:, None]
    np.testing.assert_allclose(aggregate_gamboa(S, V), expected, rtol=1e-14)
    assert not np.allclose(aggregate_gamboa(S, V), S.mean(axis=0))  # weighted, not a mean
    same = np.broadcast_to(S[0], S.shape)
    np.testing.assert_allclose(aggregate_gamboa(same, V), S[0], rtol=1e-14)


def test_aggregate_gamboa_bootstrap():
    Y = _batch(N=256, second=False, n_out=6)
    est = saltelli_indices(Y, 3, seed=5, keep_resamples=True)
    # P identical poses: the aggregate and its interval are the pose's own
    P = 4
    S1b = np.broadcast_to(est.S1_boot[0], (P,) + est.S1_boot.shape[1:])
    Vb = np.broadcast_to(est.variance_boot[0], (P,) + est.variance_boot.shape[1:])
    conf, boot = aggregate_gamboa_bootstrap(S1b, Vb)
    np.testing.assert_allclose(conf, est.S1_conf[0], rtol=1e-12)
    np.testing.assert_allclose(boot, est.S1_boot[0], rtol=1e-12)
    # brute force over replicates, poses = the 6 outputs
    conf, boot = aggregate_gamboa_bootstrap(est.ST_boot, est.variance_boot, conf_level=0.9)
    brute = np.array([
        sum(est.variance_boot[p, b] * est.ST_boot[p, b] for p in range(6))
        / sum(est.variance_boot[p, b] for p in range(6))
        for b in range(est.num_resamples)
    ])
    np.testing.assert_allclose(boot, brute, rtol=1e-12)
    from scipy.stats import norm
    np.testing.assert_allclose(conf, norm.ppf(0.95) * brute.std(axis=0, ddof=1), rtol=1e-12)
    # replicate variances are the raw variances of the resampled concat(A, B)
    N = Y.shape[-1] // 5
    A, B, _, _ = split_saltelli(Y, 3)
    r = draw_resample_index(N, 100, seed=5)
    direct = np.var(np.concatenate([A[:, r], B[:, r]], axis=-1), axis=-1)
    np.testing.assert_allclose(est.variance_boot, direct, rtol=1e-9)
    with pytest.raises(ValueError, match="resample axis"):
        aggregate_gamboa_bootstrap(est.ST_boot, est.variance_boot, axis=1)


def test_to_frame():
    Y = _batch(N=256, second=False, n_out=6).reshape(2, 3, -1)
    est = saltelli_indices(Y, 3, seed=1)
    df = est.to_frame()
    assert list(df.columns) == ["output", "source", "index", "value", "conf"]
    assert len(df) == 6 * 2 * 3
    row = df[(df.output == 4) & (df.source == "x2") & (df["index"] == "ST")]
    assert row.value.item() == est.ST[1, 1, 1] and row.conf.item() == est.ST_conf[1, 1, 1]
    names = np.array([["p0y0", "p0y1", "p0y2"], ["p1y0", "p1y1", "p1y2"]])
    df = est.to_frame(output_names=names, source_names=["q1", "q2", "q3"])
    row = df[(df.output == "p0y2") & (df.source == "q1") & (df["index"] == "S1")]
    assert row.value.item() == est.S1[0, 2, 0]
    assert isinstance(df, pd.DataFrame)
    with pytest.raises(ValueError, match="source_names"):
        est.to_frame(source_names=["a"])


# --------------------------------------------------------------------------- #
# 6. bad inputs
# --------------------------------------------------------------------------- #
def test_bad_inputs():
    Y = np.zeros(5 * 64)
    with pytest.raises(ValueError, match=r"N\*\(D\+2\) = N\*5 .* Got 321 rows"):
        saltelli_indices(np.zeros(321), 3)
    with pytest.raises(ValueError, match=r"N\*\(2D\+2\) = N\*8 .*calc_second_order=False\?"):
        saltelli_indices(np.zeros(5 * 65), 3, calc_second_order=True)
    with pytest.raises(ValueError, match="N >= 2"):
        saltelli_indices(np.zeros(5), 3)
    with pytest.raises(ValueError, match="'num_resamples' parameter of saltelli_indices"):
        saltelli_indices(Y, 3, num_resamples=1)
    with pytest.raises(TypeError, match="'num_resamples' parameter .* must be an int"):
        saltelli_indices(Y, 3, num_resamples=10.0)
    for bad in (0, 1, 1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"'conf_level' parameter .* in \(0, 1\)"):
            saltelli_indices(Y, 3, conf_level=bad)
    with pytest.raises(TypeError, match="'conf_level'"):
        saltelli_indices(Y, 3, conf_level="0.9")
    with pytest.raises(ValueError, match="'D' parameter"):
        saltelli_indices(Y, 0)
    with pytest.raises(ValueError, match=r"shape \(num_resamples, N\) = \(>=2, 64\)"):
        saltelli_indices(Y, 3, resample_index=np.zeros((10, 63), dtype=int))
    with pytest.raises(ValueError, match=r"row indices in \[0, 64\)"):
        saltelli_indices(Y, 3, resample_index=np.full((10, 64), 64))
    with pytest.raises(ValueError, match="must equal resample_index.shape"):
        saltelli_indices(Y, 3, resample_index=np.zeros((10, 64), dtype=int), num_resamples=20)
    with pytest.raises(ValueError, match="finite"):
        saltelli_indices(np.r_[np.nan, np.zeros(319)], 3)
    with pytest.raises(ValueError, match="'variance' parameter of aggregate_gamboa"):
        aggregate_gamboa(np.zeros((2, 3)), np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="'variance' parameter of aggregate_gamboa"):
        aggregate_gamboa(np.zeros((2, 3)), np.ones(3))
    with pytest.raises(ValueError, match="'axis' parameter"):
        aggregate_gamboa(np.zeros((2, 3)), np.ones(2), axis=1)


def test_a_read_only_resample_index_is_counted_once_and_gives_the_same_bits(monkeypatch):
    """The chunk tasks of a study pass one cached, read-only resample index: its bootstrap plan (validated
    indices, counts, used rows) is built once and reused; a writable index, or another array, is counted anew;
    the results are the same bits either way."""
    Y = _batch(n_out=4)
    r = draw_resample_index(512, 30, seed=4)
    kw = dict(calc_second_order=True, keep_resamples=True)
    ref = saltelli_indices(Y, 3, resample_index=r.copy(), **kw)  # writable: no plan kept
    calls = []
    count = sobol._count_block
    monkeypatch.setattr(sobol, "_count_block", lambda *a: calls.append(1) or count(*a))
    frozen = r.copy()
    frozen.flags.writeable = False
    for _ in range(3):
        _equal(ref, saltelli_indices(Y, 3, resample_index=frozen, **kw))
    assert len(calls) == 1  # one resample block (R N below the block bound), counted once for three calls
    other = r.copy()
    other.flags.writeable = False
    _equal(ref, saltelli_indices(Y, 3, resample_index=other, **kw))
    writable = r.copy()
    _equal(ref, saltelli_indices(Y, 3, resample_index=writable, **kw))
    _equal(ref, saltelli_indices(Y, 3, resample_index=writable, **kw))
    assert len(calls) == 4  # another array, and a writable one twice: counted every time
    monkeypatch.setattr(sobol, "_PLAN_MAX_FLOATS", r.size - 1)  # over the bound: not kept
    third = r.copy()
    third.flags.writeable = False
    saltelli_indices(Y, 3, resample_index=third, **kw)
    saltelli_indices(Y, 3, resample_index=third, **kw)
    assert len(calls) == 6


def test_the_kept_bootstrap_plan_is_freed_with_its_index():
    import gc

    Y = _batch(n_out=2)
    r = draw_resample_index(512, 10, seed=8)
    r.flags.writeable = False
    saltelli_indices(Y, 3, resample_index=r, calc_second_order=True)
    assert sobol._PLAN.get("plan") is not None
    del r
    gc.collect()
    assert not sobol._PLAN


def test_the_bootstrap_over_a_scrambled_sobol_design_is_conservative():
    """docs/theory.md §4: the row bootstrap treats the Saltelli rows as independent; over 20 scrambles of the
    design the estimates of PAR2's larger indices vary less than the bootstrap says (median ratio of the bootstrap
    standard deviation to the scramble-to-scramble one: ~3 at N = 2048; asserted above 1.5)."""
    from SALib.sample import sobol as sobol_sample

    from kinsens.mechanisms import PAR2
    from kinsens.study.tolerances import tolerance_set

    m = PAR2()
    tol = tolerance_set(m.sources, linear=0.1, angular=0.1)
    q = m.inverse(np.array([[0.0, 560.0], [100.0, 600.0]]))
    D = int(tol.active.sum())
    ests, sds = [], []
    for seed in range(1, 21):
        X = tol.expand(sobol_sample.sample(tol.salib_problem(), 2048, calc_second_order=False, scramble=True,
                                           seed=seed))
        e, ok = m.error("closed-loop", q, X)
        assert ok.all()
        est = saltelli_indices(np.hypot(e[0], e[1]), D, seed=seed, num_resamples=100)
        ests.append(np.concatenate([est.S1.ravel(), est.ST.ravel()]))
        sds.append(np.concatenate([est.S1_conf.ravel(), est.ST_conf.ravel()]) / 1.959963984540054)
    ests, sds = np.array(ests), np.array(sds)
    big = ests.mean(axis=0) > 0.01
    ratio = sds.mean(axis=0)[big] / ests.std(axis=0, ddof=1)[big]
    assert big.sum() >= 10 and np.median(ratio) > 1.5, (big.sum(), np.median(ratio))
