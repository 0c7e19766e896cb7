"""Yield with Clopper-Pearson bounds, the resolvable defect rate, and Cpk per direction (design review)."""

import numpy as np
import pytest
from scipy import stats

import kinsens
from kinsens.compare.capability import clopper_pearson, cpk, percentile_cpk, resolvable_defect_rate
from kinsens.indices.design import exact_position_norm
from kinsens.montecarlo import sample_methods
from kinsens.seeds import as_generator, study_seeds

# --------------------------------------------------------------------------- #
def test_clopper_pearson_against_the_binomial_tails():
    n, a = 400, 0.05
    for k in (1, 37, 399):
        lo, hi = clopper_pearson(k, n, 1 - a)
        assert stats.binom.sf(k - 1, n, lo) == pytest.approx(a / 2, rel=1e-8)  # P(X >= k | lo) = α/2
        assert stats.binom.cdf(k, n, hi) == pytest.approx(a / 2, rel=1e-8)     # P(X <= k | hi) = α/2
    assert clopper_pearson(0, n)[0] == 0.0 and clopper_pearson(0, n)[1] == pytest.approx(1 - (a / 2) ** (1 / n))
    assert clopper_pearson(n, n)[1] == 1.0 and clopper_pearson(n, n)[0] == pytest.approx((a / 2) ** (1 / n))


def test_rule_of_three():
    r = resolvable_defect_rate(4096)
    assert r == pytest.approx(-np.log(0.05) / 4096, rel=1e-3) and 2.9 / 4096 < r < 3.0 / 4096
    assert stats.binom.pmf(0, 4096, r) == pytest.approx(0.05, rel=1e-10)


def test_cpk_and_percentile_cpk_agree_on_normal_data():
    e = as_generator(2).normal(0.1, 0.2, 200_000)
    assert cpk(e, 1.0) == pytest.approx((1.0 - 0.1) / 0.6, rel=0.01)
    assert percentile_cpk(e, 1.0) == pytest.approx((1.0 - 0.1) / 0.6, rel=0.02)


@pytest.fixture(scope="module")
def reviewed():
    st = kinsens.Study(mechanism={"type": "par2"}, workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0],
                                                              "grid": [3, 2]},
                       tolerances={"linear": 0.1, "angular": 0.1},
                       analysis={"models": ["closed-loop"], "methods": ["sobol"], "samples": 256,
                                 "convergence": False},
                       design={"vital": ["Lb1"], "spec_mm": 0.6, "direction_spec_mm": {"x": 0.4}},
                       run={"n_jobs": 1}, seed=1)
    return st.run()


def test_design_review_yield_bounds_count_the_independent_machines(reviewed):
    """yield_lo / yield_hi: Clopper-Pearson on the N base machines (the Saltelli matrix A), recounted here through
    the exact kinematics, with the direction spec |e_x| <= 0.4 mm on top of the norm spec."""
    r = reviewed
    X = sample_methods(["sobol"], r.tolerances, r.mc_config, study_seeds(1))["sobol"]
    D = int(r.tolerances.active.sum())
    A = X[:: D + 2]
    assert len(A) == 256
    e, ok = r.mechanism.error("closed-loop", r.workspace.q, A)
    norm, _ = exact_position_norm(r.mechanism, "closed-loop", r.workspace.q, A)
    k = ((norm <= 0.6) & (np.abs(e[0]) <= 0.4) & ok).sum(axis=1)
    rev = r.frames["design_review"]
    lo, hi = clopper_pearson(k, 256, 0.95)
    np.testing.assert_allclose(rev["yield_lo"], lo, rtol=1e-12)
    np.testing.assert_allclose(rev["yield_hi"], hi, rtol=1e-12)
    assert (rev["n_machines"] == 256).all()
    # p_meet (every row of the design) falls inside the interval of the base machines here
    assert ((rev["yield_lo"] <= rev["p_meet"]) & (rev["p_meet"] <= rev["yield_hi"])).all()


def test_capability_per_direction(reviewed):
    r = reviewed
    X = sample_methods(["sobol"], r.tolerances, r.mc_config, study_seeds(1))["sobol"]
    e, _ = r.mechanism.error("closed-loop", r.workspace.q, X)
    cap = r.frames["capability"]
    x = cap[cap["direction"] == "x"]
    z = cap[cap["direction"] == "z"]
    assert (x["spec_kind"] == "direction").all() and (x["spec_mm"] == 0.4).all()
    assert (z["spec_kind"] == "norm").all() and (z["spec_mm"] == 0.6).all()
    np.testing.assert_allclose(x["cpk"], cpk(e[0], 0.4), rtol=1e-9)
    np.testing.assert_allclose(z["cpk_percentile"], percentile_cpk(e[1], 0.6), rtol=1e-9)


@pytest.mark.parametrize("design, match", [
    ({"spec_mm": 0.6, "direction_spec_mm": {"y": 0.3}}, r"direction_spec_mm'\]\['y'\].* is not a position output "
                                                        r"of 'par2'. Allowed: x, z"),
    ({"spec_mm": 0.6, "direction_spec_mm": {"x": -0.3}}, r"\['x'\].* must be a number in \(0, 1e\+06\] \(mm\)"),
    ({"spec_mm": 0.6, "direction_spec_mm": 0.3}, r"direction_spec_mm'\].* must be a table \{direction = mm\}"),
    ({"direction_spec_mm": {"x": 0.3}}, r"direction_spec_mm'\].* applies together with spec_mm"),
])
def test_bad_direction_specs(design, match):
    from kinsens._validation import StudyError

    with pytest.raises(StudyError, match=match):
        kinsens.Study(mechanism={"type": "par2"}, workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0],
                                                             "grid": [3, 2]},
                      tolerances={"linear": 0.1, "angular": 0.1}, design={"vital": ["Lb1"], **design})
