"""Tolerance allocation (kinsens.compare.allocation): the linearised problem, the exact verification, the keys."""

import numpy as np
import pandas as pd
import pytest
from scipy import optimize, stats

import kinsens
from kinsens._validation import StudyError
from kinsens.compare.allocation import (AllocationSettings, allocate, linear_allocation, norm_quantile_factor,
                                        verify)
from kinsens.indices.design import exact_position_norm
from kinsens.seeds import as_generator, study_seeds
from kinsens.study.tolerances import tolerance_set
from kinsens.study.workspace import task_box

ALLOC = {"a": 1.0, "b": 1.0, "target": "yield", "yield": 0.95, "mc_samples": 512, "max_iterations": 6,
         "sources": {"phi11": {"b": 2.0}}}


def _study(spec_mm=0.6, allocation=None, **keys):
    """A small PAR2 study (6 poses, the closed-loop model) with ALLOC (or ``allocation``) updated by ``keys``."""
    return kinsens.Study(
        mechanism={"type": "par2", "La": 400.0, "Lb": 600.0, "D": 150.0, "d": 25.0},
        workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0], "grid": [3, 2]},
        tolerances={"linear": 0.1, "angular": 0.1}, analysis={"models": ["closed-loop"], "methods": []},
        design={"vital": ["Lb1"], "spec_mm": spec_mm}, allocation={**(allocation or ALLOC), **keys},
        run={"n_jobs": 1}, seed=3)


@pytest.fixture(scope="module")
def small():
    return _study().run()


# --------------------------------------------------------------------------- #
# the linearised problem
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_form_of_reciprocal_cost_under_an_rss_limit(seed):
    """min Σ b_j/t_j s.t. Σ J_j² σ_j² <= L² (σ = t/√3): t_j ∝ (b_j / J_j²)^(1/3) (the Lagrange condition)."""
    rng = np.random.default_rng(seed)
    n = 7
    J, b, L = rng.uniform(0.1, 3.0, n), rng.uniform(0.2, 5.0, n), 0.4
    A = (J ** 2 / 3.0)[None, :]
    t, status = linear_allocation(A, np.array([L * L]), b, np.full(n, 1e-6), np.full(n, 1e3))
    ref = (b / J ** 2) ** (1.0 / 3.0)
    ref *= L / np.sqrt(A[0] @ ref ** 2)  # on the limit
    assert status == "optimal"
    np.testing.assert_allclose(t, ref, rtol=1e-6)


def test_many_poses_satisfy_the_kkt_conditions():
    """Several constraint rows and bounds: stationarity with non-negative multipliers (NNLS) on the active set."""
    rng = np.random.default_rng(7)
    n, P = 6, 9
    A = rng.uniform(0.0, 1.0, (P, n)) ** 2
    R = rng.uniform(0.5, 1.0, P)
    b = rng.uniform(0.5, 2.0, n)
    lo, hi = np.full(n, 0.05), np.full(n, 0.9)
    t, status = linear_allocation(A, R, b, lo, hi)
    g = A @ t ** 2 - R
    assert status == "optimal" and g.max() <= 1e-9
    active = g > -1e-7
    free = (t > lo * (1 + 1e-6)) & (t < hi * (1 - 1e-6))
    # d/dt_j Σ b/t = -b/t²; d/dt_j g_p = 2 A_pj t_j: on free sources -b/t² + Σ λ_p 2 A_pj t_j = 0, λ >= 0
    G = (2 * A[active] * t).T[free]
    lam, resid = optimize.nnls(G, (b / t ** 2)[free])
    assert resid <= 1e-6 * np.linalg.norm((b / t ** 2)[free])
    # and no cheaper point of a random sample of feasible points
    cost = (b / t).sum()
    X = rng.uniform(lo, hi, (20000, n))
    ok = (X ** 2 @ A.T <= R).all(axis=1)
    assert ok.sum() > 10 and (b / X[ok]).sum(axis=1).min() >= cost * (1 - 1e-9)


def test_infeasible_bounds_are_said():
    t, status = linear_allocation(np.ones((1, 2)), np.array([0.01]), np.ones(2), np.full(2, 1.0), np.full(2, 2.0))
    assert status == "infeasible" and t.tolist() == [1.0, 1.0]


def test_norm_quantile_factor_is_exact_for_one_direction_and_an_isotropic_error():
    y = 0.99
    z1 = norm_quantile_factor(np.array([[[4.0]]]), y)
    assert z1[0] == pytest.approx(stats.norm.ppf((1 + y) / 2), rel=1e-12)
    z2 = norm_quantile_factor(np.eye(2)[None] * 0.3, y)
    assert z2[0] == pytest.approx(np.sqrt(-np.log(1 - y)), rel=1e-12)  # ‖e‖²/σ² ~ χ²₂, tr = 2σ²
    # an anisotropic error: within 2 % of a large normal sample (the approximation; MC corrects it)
    C = np.diag([1.0, 0.2])
    e = as_generator(1).multivariate_normal([0, 0], C, size=400_000)
    q = np.quantile(np.linalg.norm(e, axis=1), y)
    assert norm_quantile_factor(C[None], y)[0] * np.sqrt(1.2) == pytest.approx(q, rel=0.02)


# --------------------------------------------------------------------------- #
# the study: verified on the exact model, cheaper than every uniform scaling
# --------------------------------------------------------------------------- #
def test_allocation_meets_its_target_on_the_exact_model(small):
    res = small.results[("allocation", "closed-loop")]
    assert res.status.startswith("met")
    alloc = small.frames["allocation"]
    # independent check: the study's machines through the exact kinematics at the allocated tolerances
    tol, mech, ws = small.tolerances, small.mechanism, small.workspace
    X = tol.sample(512, as_generator(study_seeds(3)["allocation"]))
    f = alloc["tolerance_after"].to_numpy() / alloc["tolerance_before"].to_numpy()
    norm, ok = exact_position_norm(mech, "closed-loop", ws.q, X * f)
    assert ok.all()
    p_meet = (norm <= 0.6).mean(axis=1)
    assert p_meet.min() >= 0.95
    w = small.frames["allocation_whatif"].set_index("scenario")
    assert w.loc["allocated", "yield"] == p_meet.min() and bool(w.loc["allocated", "met"])
    assert w.loc["allocated", "yield_lo"] < p_meet.min() < w.loc["allocated", "yield_hi"]
    # the sources that cannot move the platform (phi21, phi22: zero columns) are loosened to the bound
    a = alloc.set_index("source")
    assert a.loc["phi21", "bound"] == "upper" and a.loc["phi21", "factor"] == pytest.approx(10.0)
    assert a.loc["phi11", "factor"] < 1.0  # the dominant source is tightened
    assert a["cost_share_after"].sum() == pytest.approx(1.0)
    assert a["contribution_after"].sum() == pytest.approx(1.0)


def test_allocation_is_no_dearer_than_any_uniform_scaling_that_meets_the_target(small):
    alloc = small.frames["allocation"]
    t0 = alloc["tolerance_before"].to_numpy()
    a, b = alloc["a"].to_numpy(), alloc["b"].to_numpy()
    cost = float((a + b / alloc["tolerance_after"].to_numpy()).sum())
    settings = AllocationSettings(spec_mm=0.6, target="yield", level=0.95, mc_samples=512)
    X = small.tolerances.sample(512, as_generator(study_seeds(3)["allocation"]))
    meeting = 0
    for s in np.geomspace(0.1, 1.0, 24):
        v = verify(small.mechanism, "closed-loop", small.workspace.q, small.workspace.labels, X, t0, t0 * s,
                   settings)
        if v.met:
            meeting += 1
            assert cost <= float((a + b / (t0 * s)).sum())
    assert meeting >= 3  # the grid reaches scalings that meet the target
    w = small.frames["allocation_whatif"].set_index("scenario")
    assert bool(w.loc["uniform", "met"]) and w.loc["allocated", "cost"] <= w.loc["uniform", "cost"]


def test_p95_target_and_the_iteration_log():
    al = {k: v for k, v in ALLOC.items() if k != "yield"}
    st = _study(target="p95", spec_mm=0.5, allocation=al).run()
    w = st.frames["allocation_whatif"].set_index("scenario")
    assert bool(w.loc["allocated", "met"]) and w.loc["allocated", "p95_max_mm"] <= 0.5
    it = st.frames["allocation_iterations"]
    assert it["iteration"].tolist() == list(range(1, len(it) + 1)) and it["met"].iloc[-1]


def test_determinism_over_n_jobs(par2):
    """Chunks of poses in workers (threads here: the same chunk code as loky, without its start-up)."""
    ws = task_box(par2, {"x": [-175.0, 175.0], "z": [485.0, 635.0]}, grid=[6, 6], fixed={}, quadrature="equal",
                  seed=0)
    tol = tolerance_set(par2.sources, linear=0.1, angular=0.1, distribution="normal")
    n = par2.n_sources
    s = AllocationSettings(spec_mm=0.5, a=np.zeros(n), b=np.ones(n), min_factor=np.full(n, 0.1),
                           max_factor=np.full(n, 10.0), mc_samples=256, max_iterations=2, whatif_k=1)
    J = par2.jacobian("closed-loop", ws.q)
    one = allocate(par2, "closed-loop", ws.q, ws.labels, J, tol, s, seed=11, n_jobs=1)
    two = allocate(par2, "closed-loop", ws.q, ws.labels, J, tol, s, seed=11, n_jobs=2, backend="threading")
    for key in one.frames:
        pd.testing.assert_frame_equal(one.frames[key], two.frames[key], check_exact=True)


# --------------------------------------------------------------------------- #
# the [allocation] keys
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("table, match", [
    ({"cost": "linear"}, r"allocation\['cost'\].* must be one of 'reciprocal'"),
    ({"b": 0.0}, r"\['b'\].* must be a number in \(0, 1e\+12\]"),
    ({"a": -1.0}, r"\['a'\].* must be a number in \[0, 1e\+12\]"),
    ({"target": "mean"}, r"\['target'\].* must be one of 'yield', 'p95'"),
    ({"yield": 1.0}, r"\['yield'\].* must be a number in \[0.5, 0.999999\]"),
    ({"target": "p95", "yield": 0.9}, r"\['yield'\].* applies to target = \"yield\" only"),
    ({"min_factor": 2.0}, r"\['min_factor'\].* must be a number in \[0.001, 1\]"),
    ({"max_factor": 0.5}, r"\['max_factor'\].* must be a number in \[1, 1000\]"),
    ({"mc_samples": 10}, r"\['mc_samples'\].* must be an integer in \[64, 1048576\]"),
    ({"max_iterations": 0}, r"\['max_iterations'\].* must be an integer in \[1, 50\]"),
    ({"whatif_factor": 1.0}, r"\['whatif_factor'\].* must be a number in \(1, 1000\]"),
    ({"whatif_k": 13}, r"\['whatif_k'\].* must be an integer in \[1, 12\]"),
    ({"model": "chain-sum"}, r"\['model'\].* must be one of 'closed-loop'"),
    ({"bogus": 1}, r"allocation\['bogus'\].* is an unknown key"),
    ({"sources": {"nope": {"b": 1.0}}}, r"\['sources'\]\['nope'\].* unknown source"),
    ({"sources": {"Lb1": 2.0}}, r"\['Lb1'\].* must be a table with any of a, b, min_factor, max_factor"),
    ({"sources": {"Lb1": {"c": 2.0}}}, r"\['Lb1'\]\['c'\].* is an unknown key"),
    ({"sources": {"Lb1": {"b": -2.0}}}, r"\['Lb1'\]\['b'\].* must be a number in \(0, 1e\+12\]"),
    ({"a": float("nan")}, r"\['a'\].* must be a finite number"),
])
def test_bad_allocation_keys(table, match):
    base = {k: v for k, v in ALLOC.items() if k != "yield" or "target" not in table}
    with pytest.raises(StudyError, match=match):
        _study(allocation=base, **table)


def test_allocation_needs_a_position_spec_and_refuses_fixed_sources(tmp_path):
    text = """
[study]
name = "x"
[mechanism]
type = "par2"
[workspace]
x = [-175.0, 175.0]
z = [485.0, 635.0]
grid = [3, 2]
[tolerances]
linear = 0.1
angular = 0.1
[tolerances.sources]
La1 = 0.0
[allocation]
"""
    p = tmp_path / "x.toml"
    p.write_text(text)
    with pytest.raises(StudyError, match=r"x.toml: \[allocation\] needs an accuracy requirement: set \[design\] "
                                         r"spec_mm"):
        kinsens.load_study(p)
    p.write_text(text.replace("[allocation]", "[design]\nspec_mm = 0.5\n[allocation]\n[allocation.sources]\n"
                                              "La1 = { b = 2.0 }"))
    with pytest.raises(StudyError, match=r"\[allocation.sources\] La1 has a zero tolerance: it is fixed"):
        kinsens.load_study(p)


def test_report_answers_with_the_cheapest_tolerances(small, tmp_path):
    from kinsens.report.html import report_sections

    out = small.write(tmp_path / "r", figures=False)
    summary = (out / "summary.md").read_text()
    page = (out / "report.html").read_text()
    w = small.frames["allocation_whatif"].set_index("scenario")
    heading = next(h for h in report_sections(small) if "Tolerance allocation" in h)  # before claims (a PAR2 study)
    assert heading == "9. Tolerance allocation: the cheapest tolerances that meet the spec"
    assert f'<h2 id="s9">{heading}</h2>' in page and 'href="#s9"' in page
    assert f"## {heading.split('. ', 1)[1]}" in summary
    answer = summary.split("## The answer\n\n")[1].split("\n\n")[0]
    assert "Target: at least 95 %" in answer.split(". ", 1)[1]  # the allocation answers right after what dominates
    line = next(x for x in summary.splitlines() if x.startswith("- Target: at least 95 %"))
    assert f"cost {w.loc['allocated', 'cost']:.4g} against {w.loc['initial', 'cost']:.4g}" in line
    assert f"verified yield {100 * w.loc['allocated', 'yield']:.2f} %" in line
    assert f"{100 * w.loc['allocated', 'yield_lo']:.2f} – {100 * w.loc['allocated', 'yield_hi']:.2f} %" in line
    for name in ("allocation.csv", "allocation_whatif.csv", "allocation_iterations.csv"):
        assert (out / name).is_file() and name in page


def test_study_takes_the_optional_tables_as_keywords():
    with pytest.raises(StudyError, match=r"The 'calibration\['measure'\]' argument of kinsens.Study must be one of"):
        kinsens.Study(mechanism={"type": "par2"}, workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0],
                                                             "grid": [3, 2]},
                      tolerances={"linear": 0.1, "angular": 0.1}, calibration={"measure": "bogus"})
    assert _study().spec.allocation["sources"] == {"phi11": {"b": 2.0}}


def test_allocation_figure_readable(small):
    """The allocation figure keeps the report's figure rules: no text below 9 pt where shown, no legend on data."""
    from kinsens.report import figures as plotting

    from .test_report import _displayed_scale, _layout_problems, _legend_hits, _small_texts

    jobs = plotting.allocation_figure_jobs(small)
    assert set(jobs) == {"fig_allocation"}
    with plotting.style():
        fig = jobs["fig_allocation"]()
        assert not _small_texts(fig, _displayed_scale(fig))
        assert not _legend_hits(fig)
        assert not _layout_problems(fig)
