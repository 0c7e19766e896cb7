"""The compiled (numba) exact-FK kernels equal the numpy paths they replace, flags included.

Tolerances (the arithmetic that differs, kinsens.mechanisms.compiled):

* PAR2 (closed loop and chain sum): the kernel takes cos/sin of (commanded + offset) by the angle-addition
  formulas, the numpy path takes cos/sin of the rounded sum: they differ by a
  few ulp of 1 (≤ ~1e-15), times the arm lengths (≤ 10³ mm) and the
  amplification of the circle intersection (≤ ~10 away from the singularity):
  ``PAR2_ATOL = 1e-11 mm``, i.e. 1e-14 of La + Lb (measured at most 7e-13 mm).
  Near tangency of the two circles (half-chord h → 0) the amplification grows
  as Lb / h: machines with errors of ±150 mm / ±150° come that close, and
  there ``PAR2_ATOL_TANGENT = 1e-9 mm`` (measured 1.3e-11 mm).
* hexapod: Newton stops once max |Φ| ≤ ftol = 1e-11 mm; paths whose residuals
  differ by rounding may stop a step apart, each within ~‖Φ_x⁻¹‖·ftol of the
  root: ``HEX_ATOL = 1e-9 mm`` on the tool point, ``HEX_RTOL_ROT = 1e-11 rad``
  on the rotation vector (1e-9 mm over the 100 mm platform radius); measured
  at most 8e-14 mm at tolerance-sized errors and 7e-12 mm at 3 mm errors.

The outcome flags (ok, and every status count) must be identical.
"""

import numpy as np
import pytest

from kinsens.mechanisms import compiled
from kinsens.mechanisms.gough_stewart import GoughStewart
from kinsens.mechanisms.par2 import PAR2

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not installed (the numpy path is used)")

PAR2_ATOL = 1e-11  # mm
PAR2_ATOL_TANGENT = 1e-9  # mm, machines near tangency (errors of ±150 mm / ±150°)
HEX_ATOL = 1e-9  # mm
HEX_ATOL_ROT = 1e-11  # rad


def _par2_case(seed, scale):
    rng = np.random.default_rng(seed)
    g = {k: v * rng.uniform(0.9, 1.1) for k, v in (("La", 400.0), ("Lb", 600.0), ("D", 150.0), ("d", 25.0))}
    mech = PAR2(**g)
    pts = np.column_stack([rng.uniform(-150, 150, 9), rng.uniform(500, 620, 9)])
    q = mech.inverse(pts)
    dp = np.zeros((700, 12))
    dp[:, [0, 1, 2, 3, 6, 7, 8, 9]] = rng.uniform(-scale, scale, (700, 8))
    dp[:, [4, 5, 10, 11]] = np.radians(rng.uniform(-scale, scale, (700, 4)))
    return mech, q, dp


@pytest.mark.parametrize("seed, scale, atol", [(0, 0.1, PAR2_ATOL), (1, 1.0, PAR2_ATOL), (2, 30.0, PAR2_ATOL),
                                               (3, 150.0, PAR2_ATOL_TANGENT)])
def test_par2_kernel_equals_numpy(seed, scale, atol):
    mech, q, dp = _par2_case(seed, scale)
    a, oka = mech._closed_loop_position(q, dp, compiled=True)
    b, okb = mech._closed_loop_position(q, dp, compiled=False)
    np.testing.assert_array_equal(oka, okb)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    if scale >= 150.0:  # ±150 mm / ±150° errors: some machines do not assemble, both paths flag the same
        assert 0 < (~oka).sum() < oka.size
    np.testing.assert_allclose(a[:, oka], b[:, okb], rtol=0, atol=atol)


@pytest.mark.parametrize("seed, scale", [(0, 0.1), (1, 1.0), (2, 30.0), (3, 150.0)])
def test_par2_chain_sum_kernel_equals_numpy(seed, scale):
    """The chain-sum model has no circle intersection to amplify the ulp of cos/sin: PAR2_ATOL at every scale."""
    mech, q, dp = _par2_case(seed, scale)
    a, oka = mech._chain_sum_position(q, dp, compiled=True)
    b, okb = mech._chain_sum_position(q, dp, compiled=False)
    assert oka.all() and okb.all() and a.shape == b.shape == (2, len(q), len(dp))
    np.testing.assert_allclose(a, b, rtol=0, atol=PAR2_ATOL)
    default = mech.perturbed_position("chain-sum", q, dp)[0]  # the kernel unless KINSENS_NO_NUMBA is set
    np.testing.assert_array_equal(default, a if compiled.enabled() else b)


def test_numpy_paths_context_selects_numpy_and_restores():
    mech, q, dp = _par2_case(5, 0.1)
    before = compiled.enabled()
    with compiled.numpy_paths():
        assert not compiled.enabled()
        got = mech.perturbed_position("closed-loop", q, dp)[0]
    assert compiled.enabled() == before
    np.testing.assert_array_equal(got, mech._closed_loop_position(q, dp, compiled=False)[0])


def test_par2_default_follows_the_switch(monkeypatch):
    mech, q, dp = _par2_case(4, 0.1)
    ref = mech._closed_loop_position(q, dp, compiled=False)[0]
    monkeypatch.setenv("KINSENS_NO_NUMBA", "1")
    assert not compiled.enabled()
    np.testing.assert_array_equal(mech.perturbed_position("closed-loop", q, dp)[0], ref)
    monkeypatch.setenv("KINSENS_NO_NUMBA", "0")
    assert compiled.enabled()
    got = mech.perturbed_position("closed-loop", q, dp)[0]
    np.testing.assert_array_equal(got, mech._closed_loop_position(q, dp, compiled=True)[0])


def _hex_compare(mech, q, dp):
    a, oka = mech.perturbed_position("closed-loop", q, dp, compiled=True)
    sa = dict(mech.last_status)
    b, okb = mech.perturbed_position("closed-loop", q, dp, compiled=False)
    sb = dict(mech.last_status)
    assert sa == sb
    np.testing.assert_array_equal(oka, okb)
    assert np.isnan(a[:, ~oka]).all() and np.isfinite(a[:, oka]).all()
    np.testing.assert_allclose(a[:3, oka], b[:3, okb], rtol=0, atol=HEX_ATOL)
    np.testing.assert_allclose(a[3:, oka], b[3:, okb], rtol=0, atol=HEX_ATOL_ROT)
    return sa


@pytest.mark.parametrize("seed, scale", [(0, 0.01), (1, 3.0), (2, 15.0)])
def test_hexapod_kernel_equals_numpy(seed, scale):
    mech = GoughStewart()
    rng = np.random.default_rng(seed)
    pts = np.tile(mech.home_pose, (6, 1))
    pts[:, :3] += rng.uniform(-25, 25, (6, 3))
    pts[:, 3:] += np.radians(rng.uniform(-5, 5, (6, 3)))
    st = _hex_compare(mech, mech.inverse(pts), rng.uniform(-scale, scale, (200, 42)))
    if scale == 15.0:  # errors of 15 mm: many machines jump beyond the credible displacement
        assert 0 < st.get("jumped to another assembly mode", 0) < 1200


def test_hexapod_kernel_flags_every_failure_as_numpy():
    mech = GoughStewart(leg_limits=(1.0, 1000.0))
    # near the singularity (rz = 89.5°: machines past it or not closing), home, a generic pose
    q = mech.inverse([[0, 0, 250.0, 0, 0, np.radians(89.5)], mech.home_pose, [10.0, -5.0, 260.0, 0.02, -0.03, 0.5]])
    rng = np.random.default_rng(3)
    dp = rng.normal(0, 0.1, (200, 42))
    dp[1] = 0.0
    dp[1, 6] = 2000.0  # does not close
    dp[2, 6] = -250.0  # leg 1 nearly zero
    dp[3, 6] = 60.0  # closes far away: a jump
    st = _hex_compare(mech, q, dp)
    assert {"no convergence (the perturbed machine does not close)", "jumped to another assembly mode",
            "crossed or reached a singularity"} <= set(st)


def test_hexapod_default_follows_the_switch(monkeypatch):
    mech = GoughStewart()
    q = mech.inverse(mech.home_pose[None])
    dp = np.random.default_rng(8).normal(0, 0.01, (64, 42))
    monkeypatch.setenv("KINSENS_NO_NUMBA", "1")
    np.testing.assert_array_equal(mech.perturbed_position("closed-loop", q, dp)[0],
                                  mech.perturbed_position("closed-loop", q, dp, compiled=False)[0])


def test_an_unwritable_cache_falls_back_to_an_uncached_kernel(monkeypatch):
    """No writable cache location (read-only package, no user cache): numba refuses ``cache=True``; jit compiles
    uncached instead."""
    import numba
    from numba.core import caching

    def f(x):
        return 2.0 * x + 1.0

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])
    with pytest.raises(RuntimeError, match="no locator"):
        numba.njit(cache=True)(f)
    g = compiled.jit(f)
    assert g(1.5) == 4.0
    assert type(g._cache) is caching.NullCache


def test_hexapod_monte_carlo_is_identical_for_any_n_jobs_and_chunk():
    """The kernel is per element: the same numbers whatever the split over workers and chunks (threads here, the
    kernel runs without the GIL; test_montecarlo checks the loky processes on PAR2's kernel)."""
    import pandas as pd

    from kinsens.montecarlo import MCConfig, run_monte_carlo
    from kinsens.study.tolerances import tolerance_set

    mech = GoughStewart()
    pts = np.tile(mech.home_pose, (3, 1))
    pts[:, 0] += [-20.0, 0.0, 15.0]
    q = mech.inverse(pts)
    tol = tolerance_set(mech.sources, linear=0.01, angular=0.01)
    base = dict(samples=32, bootstrap=10, convergence=False)
    out = []
    for cfg in (MCConfig(**base, n_jobs=1, chunk_poses=3), MCConfig(**base, n_jobs=2, chunk_poses=1, backend="threading")):
        r = run_monte_carlo(mech, "closed-loop", q, tol, ["sobol"], cfg, 7, labels=["a", "b", "c"], points=pts)
        out.append((r.to_frame(), r.poses_frame()))
    for a, b in zip(*out):
        pd.testing.assert_frame_equal(a, b, check_exact=True)
