"""[robustness]: the headline conclusions over a set of geometries (kinsens.compare.robustness, pipeline stage)."""

import html
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

import kinsens
from kinsens import StudyError
from kinsens.compare.robustness import CONCLUSIONS, clopper_pearson, fig14_numbers, reproduces_fig14
from kinsens.study.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]
FLAGSHIP = (ROOT / "studies" / "par2_paper.toml").read_text()
CLAIMED = ["Lb1", "Lb2", "phi21", "phi22"]
NOMINAL = {"type": "par2", "La": 400.0, "Lb": 600.0, "D": 150.0, "d": 25.0}


def _study(mechanism=NOMINAL, robustness=None, methods=("sobol",), **design):
    """The paper's setting on a coarse workspace at tiny N (seconds)."""
    return kinsens.Study(mechanism=dict(mechanism), workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0],
                                                               "grid": [5, 3]},
                         points={"layout": "paper13"}, tolerances={"linear": 0.1, "angular": 0.1},
                         analysis={"methods": list(methods), "samples": 16, "bootstrap": 10, "convergence": False},
                         design={"vital": CLAIMED, "mc_samples": 16, **design}, seed=7, robustness=robustness)


@pytest.mark.parametrize("table, match", [
    ("nope = 1", r"\[robustness\] nope is an unknown key"),
    ("geometries = 0", r"\[robustness\] geometries must be an integer in \[1, 1000\]"),
    ("spread = 0.7", r"\[robustness\] spread must be a number in \[0, 0.5\]"),
    ("spread = 0.0", r"\[robustness\] varies nothing"),
    ("samples = 8", r"\[robustness\] samples must be a power of 2 in \[16"),
    ("fig14_tolerance = 0.0", r"\[robustness\] fig14_tolerance must be a number in \(0, 1\]"),
    ("fig14_geometries = 4", r"\[robustness\] fig14_geometries applies together with fig14_tolerance"),
    ("ranges = {Lx = [1.0, 2.0]}", r"\[robustness\] ranges names 'Lx', which is not a number of the \[mechanism\] "
                                   r"table. Allowed: La, Lb, D, d"),
    ("ranges = {La = [420.0, 380.0]}", r"\[robustness\] ranges gives La = \[420.0, 380.0\]; it must be a list"),
    ("ranges = [1, 2]", r"\[robustness\] ranges must be a table"),
])
def test_robustness_key_errors(table, match):
    with pytest.raises(StudyError, match=match):
        parse_study(FLAGSHIP + f"\n[robustness]\n{table}\n", "x.toml")


def test_a_range_over_a_default_parameter_says_how_to_vary_it():
    text = FLAGSHIP.replace("La = 400.0", "") + "\n[robustness]\nranges = {La = [380.0, 420.0]}\n"
    assert "La = 400.0" not in text
    with pytest.raises(StudyError, match=r"Allowed: Lb, D, d\. La is a parameter of mechanism 'par2' that the table "
                                         r"leaves at its default: add 'La = 400' to \[mechanism\] to vary it\."):
        parse_study(text, "x.toml")


def test_robustness_needs_sobol_and_the_papers_setting_for_fig14():
    with pytest.raises(StudyError, match=r"\[robustness\] needs 'sobol' in \[analysis\] methods"):
        parse_study(FLAGSHIP.replace('methods = ["sobol", "morris"]', 'methods = ["morris"]')
                    + "\n[robustness]\ngeometries = 2\n", "x.toml")
    spec = parse_study(FLAGSHIP + "\n[robustness]\nranges = {La = [380.0, 420.0]}\n", "x.toml")
    assert spec.robustness["ranges"] == {"La": (380.0, 420.0)}  # explicit ranges: spread 0 for the others
    spec = parse_study(FLAGSHIP + "\n[robustness]\n", "x.toml")
    assert spec.robustness["ranges"]["Lb"] == pytest.approx((540.0, 660.0))  # default spread 0.1
    with pytest.raises(StudyError, match=r"'robustness\['fig14_tolerance'\]' argument of kinsens.Study applies to "
                                         r"the paper's setting.*reduce factor 5 instead of 10"):
        _study(robustness={"geometries": 1, "fig14_tolerance": 0.02}, reduce_factor=5).run(n_jobs=1)


@pytest.fixture(scope="module")
def sweep():
    return _study(robustness={"geometries": 2, "samples": 16, "fig14_tolerance": 0.02}).run(n_jobs=1)


def test_sweep_counts_equal_each_geometry_run_as_its_own_study(sweep):
    """Independent check: every sampled geometry run as an ordinary study, its conclusions read from its own frames."""
    rows = sweep.frames["robustness"]
    assert list(rows["kind"]) == ["nominal", "sampled", "sampled"] and (rows["status"] == "ok").all()
    main = sweep.frames
    main_set = set(main["vital_sets"].query("model == 'closed-loop' and method == 'sobol_ST' and in_set")["source"])
    paper = np.array([2.61, 51.8, 38.16])
    expected = {c.id: 0 for c in CONCLUSIONS}
    for r in rows[rows["kind"] == "sampled"].itertuples():
        geo = dict(NOMINAL, La=r.param_La, Lb=r.param_Lb, D=r.param_D, d=r.param_d)
        f = _study(mechanism=geo).run(n_jobs=1).frames
        d = f["precision_design"].set_index(["model", "evaluation", "scenario"])["improvement_pct"]
        base = f["precision_design"].set_index(["model", "evaluation", "scenario"])["mean_error_mm"]
        v = f["verdict"].set_index(["model", "method"])["status"]
        ind = f["indices"][f["indices"]["model"] == "closed-loop"]
        zero = set(ind.groupby("source").apply(lambda g: bool((g["G"].abs() < 1e-12).all()
                                                              and (g["VG"].abs() < 1e-20).all()),
                                               include_groups=False).pipe(lambda s: s[s].index))
        nums = np.array([base[("chain-sum", "deterministic", "baseline")],
                         d[("chain-sum", "deterministic", "vital_reduced")],
                         d[("chain-sum", "deterministic", "nonvital_reduced")]])
        own = {"fig14-reproduced": bool(np.all(np.abs(nums / paper - 1) <= 0.02)),
               "paper-index-confirms-claim": v[("chain-sum", "G_z")] == "confirmed",
               "deterministic-claim-reduction-wins": nums[1] > nums[2],
               "closed-loop-vital-set-unchanged": set(f["vital_sets"].query(
                   "model == 'closed-loop' and method == 'sobol_ST' and in_set")["source"]) == main_set,
               "claimed-set-refuted-closed-loop": v[("closed-loop", "sobol_ST")] == "refuted",
               "closed-loop-others-reduction-wins": d[("closed-loop", "monte-carlo", "nonvital_reduced")]
               > d[("closed-loop", "monte-carlo", "vital_reduced")],
               "closed-loop-zero-columns": zero == {"phi21", "phi22"}}
        for k, ok in own.items():
            assert rows.loc[r.Index, f"holds_{k}"] == ("yes" if ok else "no"), (r.geometry, k)
            expected[k] += ok
    summ = sweep.frames["robustness_summary"].query("set == 'neighbourhood'").set_index("conclusion")
    assert summ["geometries"].eq(2).all()
    assert summ["holds"].to_dict() == expected


def test_fig14_filter_keeps_the_nominal_geometry_and_rejects_a_different_one(sweep):
    rows = sweep.frames["robustness"].set_index("geometry")
    assert rows.loc["nominal", "reproduces_fig14"] == "yes"  # the inferred geometry reproduces the paper
    other = _study(mechanism=dict(NOMINAL, La=300.0, Lb=700.0), methods=()).run(n_jobs=1)
    nums = fig14_numbers(other.frames)
    assert not reproduces_fig14(nums, 0.02) and reproduces_fig14(fig14_numbers(sweep.frames), 0.02)
    fig14 = sweep.frames["robustness_summary"].query("set == 'fig14'")
    assert fig14["geometries"].max() == (sweep.frames["robustness"].query("kind == 'sampled'")["reproduces_fig14"]
                                         == "yes").sum()


def test_sweep_is_the_same_for_any_n_jobs(sweep):
    two = _study(robustness={"geometries": 2, "samples": 16, "fig14_tolerance": 0.02}).run(n_jobs=2)
    for key in ("robustness", "robustness_summary"):
        pd.testing.assert_frame_equal(sweep.frames[key], two.frames[key], check_exact=True)


def test_fig14_second_set_only_runs_reproducing_geometries():
    res = _study(robustness={"geometries": 1, "samples": 16, "fig14_tolerance": 0.02, "fig14_geometries": 1},
                 methods=("sobol",)).run(n_jobs=1)
    rows = res.frames["robustness"]
    extra = rows[rows["kind"] == "fig14"]
    assert len(extra) >= 1 and (extra["status"] == "ok").sum() <= 1
    assert (extra.loc[extra["status"] == "ok", "reproduces_fig14"] == "yes").all()
    assert (extra.loc[extra["status"] == "not-run", "reproduces_fig14"] == "no").all()


@pytest.mark.parametrize("k, n", [(0, 3), (3, 3), (2, 3), (7, 32), (31, 32)])
def test_clopper_pearson_equals_scipys_exact_interval(k, n):
    lo, hi = clopper_pearson(k, n, 0.95)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)
    if k == 0:  # closed form: the upper bound solves (1 - p)^n = alpha / 2
        assert hi == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-12)
    assert np.isnan(clopper_pearson(0, 0, 0.95)).all()


def test_sweep_report_follows_the_schema_and_says_it_in_words(sweep, tmp_path):
    from .test_schema import test_report_follows_the_schema

    from kinsens.report.html import CLAIMS_TITLE, ROBUSTNESS_TITLE, SECTIONS, report_sections

    out = sweep.write(tmp_path / "r", figures=False)
    test_report_follows_the_schema(out)  # every new file and column is defined in docs/outputs.md
    assert report_sections(sweep) == SECTIONS + (f"9. {CLAIMS_TITLE}", f"10. {ROBUSTNESS_TITLE}")
    page, summary = (out / "report.html").read_text(), (out / "summary.md").read_text()
    for heading in report_sections(sweep)[-2:]:
        assert f">{html.escape(heading)}</h2>" in page and 'href="#s10"' in page
    for cid in [c.id for c in CONCLUSIONS] + ["fig6-x-cancel", "fig9-x-phi2-largest"]:
        assert cid in summary and cid in page
    n = sweep.frames["robustness_summary"].set_index(["conclusion", "set"]).loc[
        ("closed-loop-zero-columns", "neighbourhood")]
    assert f"holds at {n['holds']} of {n['geometries']} sampled geometries" in summary


def test_sweep_answer_says_how_often_the_conclusions_hold(sweep, tmp_path):
    out = sweep.write(tmp_path / "a", figures=False)
    answer = (out / "summary.md").read_text().split("## The answer\n\n")[1].split("\n\n")[0]
    nb = sweep.frames["robustness_summary"]
    nb = nb[(nb["set"] == "neighbourhood") & (nb["geometries"] > 0)]
    assert f"Over {int(nb['geometries'].max())} geometries drawn around the inferred one" in answer
    for r in nb.itertuples():
        assert r.conclusion in answer
