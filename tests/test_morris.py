"""Tests of kinsens.gsa.morris: SALib equivalence, analytic values, batch invariance, timing."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
from SALib.analyze import morris as salib_morris
from SALib.sample import morris as salib_sampler
from SALib.test_functions import Ishigami

from kinsens.gsa import morris_indices
from kinsens.gsa.morris import MorrisEstimate, morris_delta, salib_resample_index
from kinsens.mechanisms import compiled as _compiled

KEYS = ("mu", "mu_star", "sigma", "mu_star_conf")
TOL = 1e-12
#: the two bootstrap paths of mu_star_conf: the numba kernel and numpy's
PATHS = [pytest.param(True, id="kernel", marks=pytest.mark.skipif(not _compiled.available(), reason="no numba")),
         pytest.param(False, id="numpy")]


def problem(D, bounds=None):
    return {"num_vars": D, "names": [f"x{j}" for j in range(D)],
            "bounds": bounds if bounds is not None else [[-1.0, 1.0]] * D}


def design(D, T, num_levels=4, seed=1, bounds=None):
    return salib_sampler.sample(problem(D, bounds), T, num_levels=num_levels, seed=seed)


def salib(prob, X, y, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = salib_morris.analyze(dict(prob), X, np.ascontiguousarray(y), **kw)
    return {k: np.asarray(r[k], dtype=float) for k in KEYS}


def rel_err(a, b, scale):
    """max |a - b| / scale, ``scale`` = the output's largest SALib mu_star (NaNs must coincide).

    The effects' scale is the natural unit of all four statistics: a
    confidence or a sigma that is 0 up to rounding (a linear model) is compared
    in units of the effects, not relative to its own rounding noise.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    f = ~np.isnan(b)
    if not f.any():
        return 0.0
    d = float(np.abs(a[f] - b[f]).max())
    return d / scale if scale > 0 and np.isfinite(scale) else d


def salib_scale(r):
    m = r["mu_star"][np.isfinite(r["mu_star"])]
    return float(np.abs(m).max()) if m.size else 0.0


def assert_salib(est, prob, X, Y, seeds, sub=(), **kw):
    """Every output of ``est[sub]`` equals a per-output SALib call on ``Y[sub]`` with its seed.

    Returns the worst errors (in units of each output's largest mu_star).
    """
    worst = dict.fromkeys(KEYS, 0.0)
    Y = Y[sub]
    lead = Y.shape[:-1]
    seeds = np.broadcast_to(np.asarray(seeds), est.output_shape)[sub]
    for idx in np.ndindex(*lead):
        r = salib(prob, X, Y[idx], seed=int(seeds[idx]), **kw)
        for k in KEYS:
            worst[k] = max(worst[k], rel_err(getattr(est, k)[sub][idx], r[k], salib_scale(r)))
    assert max(worst.values()) <= TOL, worst
    return worst


# --------------------------------------------------------------------------- #
# equality with SALib
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("compiled", PATHS)
def test_linear_model_equals_salib_and_analytic(compiled):
    D, T = 5, 20
    bounds = [[-0.1 * (j + 1), 0.2 * (j + 1)] for j in range(D)]
    X = design(D, T, num_levels=6, bounds=bounds)
    c = np.array([3.0, -2.0, 0.5, 0.0, -7.25])
    Y = (X @ c + 4.0)[None, :]
    est = morris_indices(X, Y, num_levels=6, num_resamples=50, seed=11, compiled=compiled)
    assert_salib(est, problem(D, bounds), X, Y, 11, num_levels=6, num_resamples=50)
    width = np.array([b - a for a, b in bounds])
    # an effect is dy/dx times the width of the input's range, whatever the step sign
    np.testing.assert_allclose(est.mu_star[0], np.abs(c) * width, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(est.mu[0], c * width, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(est.sigma[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(est.mu_star_conf[0], 0.0, atol=1e-12)


@pytest.mark.parametrize("compiled", PATHS)
def test_ishigami_equals_salib(compiled):
    prob = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-np.pi, np.pi]] * 3}
    X = salib_sampler.sample(prob, 100, num_levels=4, seed=3)
    Y = Ishigami.evaluate(X)
    for seed in (0, 1, 2**31 + 5):
        est = morris_indices(X, Y, num_levels=4, num_resamples=200, conf_level=0.9, seed=seed, compiled=compiled)
        assert est.mu_star.shape == (3,)
        worst = assert_salib(est, prob, X, Y, seed, num_levels=4, num_resamples=200, conf_level=0.9)
        # mu, mu_star, sigma are bit-for-bit SALib's on this machine (same numpy reductions, same layout)
        assert worst["mu"] == worst["mu_star"] == worst["sigma"] == 0.0
        if compiled:  # the kernel: SALib's draws, gather and numpy's summation order (200 resamples: > 128)
            assert worst["mu_star_conf"] == 0.0
    # the known screening: x1 and x3 interact (sigma large), x2 additive
    assert est.mu_star[1] > est.mu_star[0] > est.mu_star[2] * 0.5


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("D,T,levels", [(1, 6, 4), (4, 9, 4), (12, 32, 8)])
def test_multi_output_several_leading_axes(D, T, levels, compiled):
    X = design(D, T, num_levels=levels, seed=D)
    rng = np.random.default_rng(D)
    base = rng.normal(size=(2, 3, 4, 1))
    # outputs with structure: a nonlinear function of X plus noise, per leading index
    Y = base * np.sin(X @ rng.normal(size=D))[None, None, None] + rng.normal(size=(2, 3, 4, X.shape[0]))
    seeds = rng.integers(0, 2**32, size=(2, 3, 4))
    est = morris_indices(X, Y, num_levels=levels, num_resamples=60, seed=seeds, compiled=compiled)
    assert isinstance(est, MorrisEstimate)
    for k in KEYS:
        assert getattr(est, k).shape == (2, 3, 4, D)
    assert est.D == D and est.output_shape == (2, 3, 4)
    worst = assert_salib(est, problem(D), X, Y, seeds, num_levels=levels, num_resamples=60)
    print(f"\nD={D}: max relative error vs SALib " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    # broadcast seeds (one per first axis), and one seed for all
    est_b = morris_indices(X, Y, num_levels=levels, num_resamples=60, seed=seeds[:, :1, :1], compiled=compiled)
    assert_salib(est_b, problem(D), X, Y, seeds[:, :1, :1], sub=np.s_[:, :2, :2], num_levels=levels,
                 num_resamples=60)
    est_1 = morris_indices(X, Y, num_levels=levels, num_resamples=60, seed=42, compiled=compiled)
    assert_salib(est_1, problem(D), X, Y, 42, sub=np.s_[1:, 1:, 2:], num_levels=levels, num_resamples=60)
    for k in ("mu", "mu_star", "sigma"):  # the seed only enters the confidence
        assert np.array_equal(getattr(est_1, k), getattr(est, k))


def test_resamples_are_salib_draws():
    """The indices SALib draws: rng = default_rng(seed), then rng.integers(T, (R, T)) per input in turn."""
    for seed, D, T, R in ((7, 3, 10, 5), (0, 4, 7, 3), (2**32 - 1, 5, 3, 1), (12, 2, 1000, 7)):
        idx = salib_resample_index(seed, D, T, R)  # odd sizes: the spare 32-bit half carries over
        rng = np.random.default_rng(seed)
        assert np.array_equal(idx, np.stack([rng.integers(T, size=(R, T)) for _ in range(D)]))
    # a Generator seed: SALib spawns one child; the same for a fresh equal generator
    X = design(3, 10)
    Y = np.random.default_rng(0).normal(size=X.shape[0])
    est = morris_indices(X, Y, num_resamples=30, seed=np.random.default_rng(5))
    r = salib(problem(3), X, Y, num_resamples=30, seed=np.random.default_rng(5))
    assert rel_err(est.mu_star_conf, r["mu_star_conf"], salib_scale(r)) <= TOL
    # a stateful seed is drawn once, also when a non-finite output needs the counts again
    Y2 = np.stack([Y, Y])
    Y2[1, 3] = np.nan
    for seed in (np.random.default_rng(6), np.random.PCG64(6), None):
        est2 = morris_indices(X, Y2, num_resamples=30, seed=seed)
        assert np.isfinite(est2.mu_star_conf[0]).all() and np.isnan(est2.mu_star[1]).all()
    est3 = morris_indices(X, Y2, num_resamples=30, seed=np.random.PCG64(6))
    r3 = salib(problem(3), X, Y, num_resamples=30, seed=np.random.PCG64(6))
    assert rel_err(est3.mu_star_conf[0], r3["mu_star_conf"], salib_scale(r3)) <= TOL


@pytest.mark.parametrize("compiled", PATHS)
def test_general_design_path_equals_salib(compiled):
    """A design where an input never moves (zero-width range) takes SALib's einsum route."""
    D, T = 4, 12
    X = design(D, T, seed=5).copy()
    X[:, 2] = 0.3  # input 2 fixed: its effects are 0 in SALib
    rng = np.random.default_rng(1)
    Y = np.stack([np.cos(X @ rng.normal(size=D)) for _ in range(3)])
    est = morris_indices(X, Y, num_resamples=40, seed=9, compiled=compiled)
    assert_salib(est, problem(D), X, Y, 9, num_resamples=40)
    assert np.all(est.mu_star[:, 2] == 0)


@pytest.mark.parametrize("compiled", PATHS)
def test_constant_and_nonfinite_outputs_match_salib(compiled):
    D, T = 3, 10
    X = design(D, T)
    rng = np.random.default_rng(2)
    Y = rng.normal(size=(4, X.shape[0]))
    Y[0] = 2.5  # constant: every statistic 0, as in SALib
    Y[1, 7] = np.nan  # one non-finite output: its trajectory's effects are NaN
    Y[2, 0] = np.inf
    est = morris_indices(X, Y, num_resamples=30, seed=4, compiled=compiled)
    for k in KEYS:
        assert np.all(getattr(est, k)[0] == 0.0)
    assert_salib(est, problem(D), X, Y, 4, num_resamples=30)
    assert np.isnan(est.mu_star[1]).all() and np.isnan(est.mu_star_conf[2]).all()


@pytest.mark.skipif(not _compiled.available(), reason="no numba")
@pytest.mark.parametrize("D,T,R", [(2, 3, 5), (3, 7, 130), (4, 13, 17), (2, 150, 300), (2, 260, 9)])
def test_kernel_sizes_and_seeds_equal_salib_bit_for_bit(D, T, R):
    """The kernel's branches: T < 8, T > 128 and R > 128 (numpy's pairwise summation beyond one block), an odd
    number of draws per input (the spare 32-bit half carries over to the next input), a T that is not a power of
    two, and seeds of one, two and three 32-bit words (SeedSequence's entropy)."""
    X = design(D, T, seed=T)
    rng = np.random.default_rng(T)
    Y = np.stack([np.sin(X @ rng.normal(size=D)) * rng.uniform(0.5, 2.0) + X[:, 0] ** 2 for _ in range(4)])
    seeds = np.array([0, 2**32 - 1, 2**32 + 7, 2**64 - 1], dtype=np.uint64)
    est = morris_indices(X, Y, num_resamples=R, seed=seeds, compiled=True)
    worst = assert_salib(est, problem(D), X, Y, seeds, num_resamples=R)
    assert max(worst.values()) == 0.0, worst  # SALib's draws, gather and summation order: the same bits
    big = 2**70 + 3  # a scalar seed beyond 64 bits (no array of those)
    est = morris_indices(X, Y[:2], num_resamples=R, seed=big, compiled=True)
    for k in range(2):
        r = salib(problem(D), X, Y[k], num_resamples=R, seed=big)
        assert np.array_equal(est.mu_star_conf[k], r["mu_star_conf"])


@pytest.mark.skipif(not _compiled.available(), reason="no numba")
def test_kernel_draws_equal_numpy_integers():
    """The kernel's own SeedSequence, PCG64 and Lemire draws are Generator.integers', rejections included."""
    from kinsens.gsa import morris as km

    assert km._compiled() is not None
    draws, _ = km._jitted()
    seeds = (0, 1, 7, 99, 2**31 + 5, 2**32 - 1, 2**32, 2**40 + 3, 2**64 - 1, 2**64, 2**127 + 11, 2**200 + 1)
    ent, n_ent = km._entropy_words(seeds)
    assert list(n_ent) == [1, 1, 1, 1, 1, 1, 2, 2, 2, 3, 4, 7]
    # 1.5e9 and 2**31 + 1 reject ~30 % and ~50 % of the 32-bit values
    for T in (2, 3, 7, 32, 33, 1000, 100003, 1_500_000_000, 2**31 - 1, 2**31 + 1):
        got = np.empty((len(seeds), 2049), dtype=np.uint64)
        draws(ent, n_ent, T, got)
        for s, row in zip(seeds, got):
            assert np.array_equal(row, np.random.default_rng(s).integers(T, size=2049)), (s, T)


def test_kernel_selection(monkeypatch):
    """compiled=None follows KINSENS_NO_NUMBA; stateful seeds and T >= 2**31 take the numpy path."""
    from kinsens.gsa import morris as km

    assert km._use_kernel(False, [1], 10) is None
    assert km._use_kernel(None, [np.random.default_rng(1)], 10) is None
    monkeypatch.setenv("KINSENS_NO_NUMBA", "1")
    assert km._use_kernel(None, [1], 10) is None
    if _compiled.available():
        assert km._use_kernel(True, [1, 2], 10) is km._compiled() is not None
        assert km._use_kernel(True, [1], 2**31) is None
        monkeypatch.delenv("KINSENS_NO_NUMBA")
        assert km._use_kernel(None, [1], 10) is not None
    X = design(3, 10)
    Y = np.random.default_rng(0).normal(size=(2, X.shape[0]))
    a, b = (morris_indices(X, Y, num_resamples=20, seed=[3, 4], compiled=c) for c in (None, False))
    for k in KEYS:
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=TOL * float(np.abs(b.mu_star).max()))


# --------------------------------------------------------------------------- #
# batch invariance and determinism
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("compiled", PATHS)
def test_batch_invariance_bit_identical(compiled):
    D, T = 6, 16
    X = design(D, T)
    rng = np.random.default_rng(3)
    Y = rng.normal(size=(150, X.shape[0])) * np.exp(rng.normal(size=(150, 1)))
    seeds = rng.integers(0, 1000, size=150) % 7  # several outputs per seed, as poses x outputs
    full = morris_indices(X, Y, num_resamples=50, seed=seeds, compiled=compiled)
    again = morris_indices(X, Y, num_resamples=50, seed=seeds, compiled=compiled)
    for k in KEYS:
        assert np.array_equal(getattr(full, k), getattr(again, k))
    for i in (0, 63, 64, 101, 149):
        alone = morris_indices(X, Y[i], num_resamples=50, seed=int(seeds[i]), compiled=compiled)
        for k in KEYS:
            assert np.array_equal(getattr(alone, k), getattr(full, k)[i]), (i, k)
    part = morris_indices(X, Y[70:140].reshape(7, 10, -1), num_resamples=50, seed=seeds[70:140].reshape(7, 10),
                          compiled=compiled)
    for k in KEYS:
        assert np.array_equal(getattr(part, k).reshape(70, D), getattr(full, k)[70:140])


def test_empty_batch():
    X = design(2, 4)
    est = morris_indices(X, np.empty((0, X.shape[0])), seed=1)
    assert est.mu_star.shape == (0, 2) and est.mu_star_conf.shape == (0, 2)


# --------------------------------------------------------------------------- #
# validation
# --------------------------------------------------------------------------- #
def test_validation_messages():
    X = design(3, 5)
    Y = np.zeros(X.shape[0])
    with pytest.raises(ValueError, match=r"The 'X' parameter of morris_indices must be a 2-D array .* Got shape"):
        morris_indices(X[:-1], Y[:-1])
    with pytest.raises(ValueError, match=r"The 'Y' parameter of morris_indices must have shape \(\.\.\., 20\)"):
        morris_indices(X, Y[:-1])
    with pytest.raises(TypeError, match=r"The 'num_levels' parameter of morris_indices must be an int"):
        morris_indices(X, Y, num_levels=4.0)
    with pytest.raises(ValueError, match=r"The 'num_resamples' parameter of morris_indices must be an int >= 2"):
        morris_indices(X, Y, num_resamples=1)
    with pytest.raises(ValueError, match=r"The 'conf_level' parameter of morris_indices must be a number in \(0, 1\)"):
        morris_indices(X, Y, conf_level=1.0)
    with pytest.raises(ValueError, match=r"The 'seed' parameter of morris_indices must be broadcastable"):
        morris_indices(X, np.zeros((2, X.shape[0])), seed=np.arange(3))
    with pytest.raises(ValueError, match=r"The 'seed' parameter of morris_indices must be a non-negative int"):
        morris_indices(X, Y, seed=-1)
    with pytest.raises(TypeError, match=r"The 'Y' parameter of morris_indices must be a real array"):
        morris_indices(X, Y.astype(complex))
    assert morris_delta(4) == 4 / 6


@pytest.mark.parametrize("compiled", PATHS)
def test_flagship_shape_equals_salib(compiled):
    """The flagship's layout: 105 poses x 3 outputs, D = 12, 32 trajectories, 100 resamples, a seed per pose.

    A nonlinear model with pose-dependent coefficients (an error norm among the
    outputs, as in the kernel); the whole batch is estimated in one call and a
    spread subset of 15 poses (45 outputs) is checked against one SALib call per
    output with that pose's seed.
    """
    D, T, R, P = 12, 32, 100, 105
    X = design(D, T, seed=7)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(P, 2, D))
    W = rng.uniform(0.5, 3.0, size=(P, 1, D))
    e = np.einsum("pkd,pnd->pkn", A, np.sin(W * X[None])) + 0.3 * np.einsum("pkd,nd->pkn", A, X) ** 2
    Y = np.concatenate([e, np.sqrt((e * e).sum(axis=1, keepdims=True))], axis=1)  # (P, 3, n_rows)
    seeds = rng.integers(0, 2**32, size=P)[:, None]
    est = morris_indices(X, Y, num_resamples=R, seed=seeds, compiled=compiled)
    assert est.output_shape == (P, 3)
    sub = np.arange(0, P, 7)
    worst = assert_salib(est, problem(D), X, Y, seeds, sub=(sub,), num_resamples=R)
    assert max(worst.values()) <= TOL


# --------------------------------------------------------------------------- #
# timing (printed, not asserted)
# --------------------------------------------------------------------------- #
def test_timing_vs_salib_printed():
    """315 outputs, D = 12, 32 trajectories, 100 resamples: one seed for all, and one seed per pose.

    CPU time of this process (``time.process_time``; BLAS single-threaded) as
    well as wall time, since other jobs may share the machine.
    """
    D, T, R = 12, 32, 100
    X = design(D, T)
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(315, X.shape[0]))
    prob = problem(D)
    layouts = {"one seed for all": np.full(315, 12345),
               "105 poses x 3 outputs, a seed per pose (the flagship's layout)": np.repeat(
                   rng.integers(0, 2**32, size=105), 3),
               "35 poses x 9 outputs, a seed per pose": np.repeat(rng.integers(0, 2**32, size=35), 9)}
    morris_indices(X, Y[:1], num_resamples=R, seed=1)  # warm-up (threadpoolctl, scipy import, self-check)
    lines = []
    for name, seeds in layouts.items():
        c0, w0 = time.process_time(), time.perf_counter()
        ref = [salib(prob, X, Y[k], num_resamples=R, seed=int(seeds[k])) for k in range(315)]
        c_salib, w_salib = time.process_time() - c0, time.perf_counter() - w0
        lines.append(f"  {name}: SALib {c_salib / 315 * 1e3:.2f} ms CPU per output ({w_salib:.2f} s wall for 315)")
        for path in ([True] if _compiled.available() else []) + [False]:
            morris_indices(X, Y[:1], num_resamples=R, seed=1, compiled=path)  # warm-up (kernel load)
            c_best = w_best = np.inf
            for _ in range(5):
                c0, w0 = time.process_time(), time.perf_counter()
                est = morris_indices(X, Y, num_resamples=R, seed=seeds, compiled=path)
                c_best, w_best = min(c_best, time.process_time() - c0), min(w_best, time.perf_counter() - w0)
            worst = max(rel_err(getattr(est, k)[o], ref[o][k], salib_scale(ref[o])) for k in KEYS for o in range(315))
            assert worst <= TOL
            lines.append(f"    {'kernel' if path else 'numpy '}: {c_best * 1e3:.1f} ms CPU ({w_best * 1e3:.1f} ms wall): "
                         f"{c_salib / c_best:.0f}x CPU, {w_salib / w_best:.0f}x wall; max error {worst:.1e}")
    print("\nMorris, 315 outputs, D=12, T=32, R=100\n" + "\n".join(lines))


# --------------------------------------------------------------------------- #
# the Monte-Carlo kernel: the vectorised call equals the former per-output SALib loop
# --------------------------------------------------------------------------- #
def test_chunk_task_morris_equals_salib_loop():
    from kinsens.montecarlo import MCConfig
    from kinsens.montecarlo.designs import sample_methods
    from kinsens.montecarlo.kernel import chunk_task, error_outputs
    from kinsens.seeds import seed_int, spawn, study_seeds
    from kinsens.study.tolerances import tolerance_set

    from .test_montecarlo import LinearMechanism

    class Bent(LinearMechanism):
        """Nonlinear in the errors; pose 2 fails for some machines."""

        name = "bent-test"

        def perturbed_position(self, model, q, dp):
            pos, ok = super().perturbed_position(model, q, dp)
            pos = pos + 3.0 * np.sin(7.0 * pos) * pos[::-1]
            ok = ok.copy()
            ok[2] = dp[:, 0] < 0.05
            return pos, ok

    rng = np.random.default_rng(0)
    mech = Bent(rng.normal(size=(4, 2, 5)))
    q = np.arange(4.0)[:, None]
    tol = tolerance_set(mech.sources, linear=0.1, angular=0.0, overrides={"s2": 0.2})
    cfg = MCConfig(samples=64, bootstrap=40, trajectories=12, n_jobs=1, convergence=False)
    seeds = study_seeds(77)
    X = dict(sample_methods(["morris"], tol, cfg, seeds))  # a read-only Design: its arrays in a dict
    X["_stats"] = tol.sample(cfg.samples, np.random.default_rng(seeds["stats"]))
    active = tol.active
    D = int(active.sum())
    pose_seeds = spawn(seeds["pose"], len(q))
    res = chunk_task(mech, "closed-loop", q, mech.jacobian("closed-loop", q), active, X, None, pose_seeds, cfg, [])
    # the former kernel code, verbatim
    em, okm = mech.error("closed-loop", q, X["morris"])
    Ym = error_outputs(em, [r for _, r in mech.group_rows()])
    prob = {"num_vars": D, "names": [f"s{j}" for j in range(D)], "bounds": [[-1, 1]] * D}
    Xa = X["morris"][:, active]
    assert not okm[2].all() and okm[[0, 1, 3]].all()
    worst = 0.0
    for p in range(len(q)):
        for k in range(Ym.shape[1]):
            got = [res[f"morris_{key}"][p, k] for key in ("mu_star", "sigma", "mu_star_conf")]
            if not okm[p].all():
                assert all(np.isnan(g).all() for g in got)
                continue
            r = salib_morris.analyze(prob, Xa, Ym[p, k], num_levels=cfg.morris_levels, num_resamples=cfg.bootstrap,
                                     conf_level=cfg.conf_level, seed=seed_int(pose_seeds[p]))
            for g, key in zip(got, ("mu_star", "sigma", "mu_star_conf")):
                worst = max(worst, rel_err(g, np.asarray(r[key]), salib_scale(r)))
    assert worst <= TOL


def test_raw_pcg64_draws_equal_numpy_integers():
    """The fast draw (raw PCG64 halves, Lemire) is numpy's Generator.integers, rejections included."""
    from kinsens.gsa import morris as km

    assert km._raw_path_ok()
    for seed in (0, 1, 99, 2**32 - 1, 2**40 + 3):
        for T in (1, 2, 3, 7, 32, 33, 1000, 100003):
            n = 5001
            got = km._pcg64_integers_raw(seed, T, n)
            ref = np.random.default_rng(seed).integers(T, size=n)
            if got is None:  # a rejection: the caller falls back to numpy's loop
                continue
            assert np.array_equal(got, ref), (seed, T)
    # ranges of 2**31 and above take numpy's own loop
    assert km._pcg64_integers(5, 2**31 + 5, 100) is None
    got = km._pcg64_integers(5, 2**31 - 1, 1000)
    assert got is None or np.array_equal(got, np.random.default_rng(5).integers(2**31 - 1, size=1000))
    idx = salib_resample_index(5, 2, 3, 4)
    rng = np.random.default_rng(5)
    assert np.array_equal(idx, np.stack([rng.integers(3, size=(4, 3)) for _ in range(2)]))
