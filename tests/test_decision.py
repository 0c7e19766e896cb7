"""The answer-first decision paragraph (kinsens.compare.decision): built from the frames only."""

import numpy as np
import pytest
import pandas as pd

from kinsens.compare.decision import decision_sentences, exact_model, reference_method
from kinsens.compare.scores import rankings, vital_sets, vital_verdict

SOURCES = ["La1", "Lb1", "phi11", "phi21", "La2", "Lb2", "phi12", "phi22"]
GROUPS = {s: ("angular" if s.startswith("phi") else "linear") for s in SOURCES}
CLAIMED = ["Lb1", "Lb2", "phi21", "phi22"]


def _frames(st_closed, g_chain):
    rows = []
    for s, v in zip(SOURCES, st_closed):
        rows.append(("closed-loop", "sobol_ST", s, v, 0.002))
    for s, v in zip(SOURCES, g_chain):
        rows.append(("chain-sum", "G_z", s, v, np.nan))
    sc = pd.DataFrame(rows, columns=["model", "method", "source", "score", "conf"])
    r = rankings(sc, GROUPS)
    m = vital_sets(r, CLAIMED, GROUPS)
    design = pd.DataFrame([
        (mod, ev, sc_, base, imp) for mod in ("chain-sum", "closed-loop") for ev, base in
        (("deterministic", 0.924), ("monte-carlo", 0.528)) for sc_, imp in
        (("baseline", 0.0), ("vital_reduced", -15.6 if ev == "deterministic" else 1.8), ("nonvital_reduced", 82.1))],
        columns=["model", "evaluation", "scenario", "mean_error_mm", "improvement_pct"])
    ind = pd.DataFrame([("closed-loop", s, GROUPS[s], d, 0.0 if s in ("phi21", "phi22") else 1.0,
                         0.0 if s in ("phi21", "phi22") else 1.0) for s in SOURCES for d in ("x", "z")],
                       columns=["model", "source", "group", "direction", "G", "VG"])
    return {"verdict": vital_verdict(r, CLAIMED, GROUPS, members=m), "vital_sets": m, "precision_design": design,
            "indices": ind}


ST = [0.002, 0.012, 0.47, 0.0, 0.002, 0.012, 0.47, 0.0]
G = [0.4, 0.9, 47.0, 136.0, 0.4, 0.9, 47.0, 136.0]


def test_decision_answers_from_the_frames():
    f = _frames(ST, G)
    text = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10))
    assert text.startswith("On the exact machine (closed-loop model) the error is dominated by phi11 and phi12,")
    held = 100 * f["vital_sets"].query("model == 'closed-loop' and in_set")["share"].sum()
    assert f"which hold {held:.0f} %" in text
    assert "tighten the tolerances of phi11 and phi12 first" in text
    assert "phi21 and phi22 cannot move the end-effector" in text
    assert "Monte-Carlo precision design" in text and "lowers the mean error of 0.528 mm by 1.8 %" in text
    assert "(among them phi11 and phi12)" in text and "lowers it by 82.1 %" in text
    assert "does not survive on the exact machine" in text and "refuted: Lb1, Lb2, phi21 and phi22" in text
    assert "the paper's index G_z confirms" in text
    assert "depends on the signs" in text and "raises the mean error by 15.6 %" in text
    assert "resolved by the bootstrap intervals" in text


def test_decision_explains_why_g_confirms_what_sobol_refutes():
    """G_z (chain-sum) confirms Lb1, Lb2 as the leaders of the linear group; Sobol ST (closed loop) refutes them:
    the answer names the two rules and the refuted sources' share (phi21, phi22 are explained by their zero
    columns instead)."""
    f = _frames(ST, G)
    text = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10))
    share = f["vital_sets"].query("model == 'closed-loop' and source == 'Lb1'")["share"].iloc[0]
    assert "The two verdicts use different rules: the paper's G ranks the sources within each unit group" in text
    assert f"so Lb1 and Lb2 can lead their group" in text and f"hold {100 * share:.2g} % each" in text
    # when the Monte-Carlo verdict confirms what G confirms, nothing needs explaining
    st = [0.002, 0.40, 0.01, 0.09, 0.002, 0.40, 0.01, 0.09]
    assert "different rules" not in " ".join(decision_sentences(_frames(st, G), ["chain-sum", "closed-loop"],
                                                                 CLAIMED, reduce_factor=10))


def test_decision_follows_the_numbers():
    # another machine: the claimed sources dominate -> the claim survives, numbers change with the frames
    st = [0.002, 0.40, 0.01, 0.09, 0.002, 0.40, 0.01, 0.09]
    f = _frames(st, G)
    f["precision_design"].loc[f["precision_design"]["scenario"] == "vital_reduced", "improvement_pct"] = 70.25
    text = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=4,
                                       reduced_run=True, samples=256))
    assert "dominated by Lb1, Lb2, phi21 and phi22" in text
    assert "survives on the exact machine" in text and "does not survive" not in text
    assert "by 4 lowers the mean error of 0.528 mm by 70.2 %" in text or "by 70.3 %" in text
    assert "reduced run, N = 256" in text
    assert "(among them" not in text


def test_decision_helpers_and_empty():
    assert exact_model(["chain-sum", "closed-loop"]) == "closed-loop"
    assert exact_model(["chain-sum"]) == "chain-sum"
    f = _frames(ST, G)
    assert reference_method(f["verdict"], "closed-loop") == "sobol_ST"
    assert reference_method(f["verdict"], "chain-sum") == "G_z" or reference_method(f["verdict"], "chain-sum") is None
    assert decision_sentences({}, ["closed-loop"], CLAIMED, reduce_factor=10) == []


def test_decision_deterministic_only_study():
    f = _frames(ST, G)
    f["verdict"] = f["verdict"][f["verdict"]["method"] == "G_z"].assign(model="closed-loop")
    f["vital_sets"] = f["vital_sets"][f["vital_sets"]["method"] == "G_z"].assign(model="closed-loop")
    f["verdict"].loc[:, "method"] = "G_norm"
    f["vital_sets"].loc[:, "method"] = "G_norm"
    text = " ".join(decision_sentences(f, ["closed-loop"], CLAIMED, reduce_factor=10))
    assert "ranks" in text and "no Monte-Carlo method" in text
    assert "bootstrap" not in text


def test_decision_when_no_small_set_dominates():
    st = [0.13, 0.12, 0.14, 0.11, 0.13, 0.12, 0.14, 0.11]
    f = _frames(st, G)
    text = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10))
    assert "no small set of sources dominates the error" in text
    assert "dominated by" not in text
    # a study without the exact model answers for the model it has
    text = " ".join(decision_sentences(f, ["closed-loop"], CLAIMED, reduce_factor=10))
    assert "whereas on the paper's" not in text


def _group_frames(st_pos, st_rot, g_pos, g_rot, conf=0.001):
    """gsa and ranking frames of a two-group machine with six linear sources."""
    src = [f"l{i}" for i in range(1, 7)]
    gsa = pd.DataFrame([("closed-loop", "sobol", target, s, "ST", v, conf, "gamboa", "workspace")
                        for target, vals in (("xyz", st_pos), ("rot", st_rot)) for s, v in zip(src, vals)],
                       columns=["model", "method", "output", "source", "index", "value", "conf", "aggregation",
                                "poses"])
    ranking = pd.DataFrame([("closed-loop", m, s, "linear", v) for m, vals in (("G_norm", g_pos), ("G_rot_norm", g_rot))
                            for s, v in zip(src, vals)], columns=["model", "method", "source", "group", "score"])
    return {"gsa": gsa, "ranking": ranking}


GROUPS2 = [("position", "xyz", "norm"), ("orientation", "rot", "rot_norm")]


def test_group_sentences_name_each_groups_dominant_sources_and_the_agreement():
    from scipy import stats

    from kinsens.compare.decision import group_sentences

    st_pos = [0.50, 0.40, 0.05, 0.03, 0.01, 0.01]
    st_rot = [0.01, 0.01, 0.03, 0.05, 0.40, 0.50]
    g_pos = [-9.0, 8.0, 3.0, 2.0, 1.5, 1.0]   # signed: |G| ranks as Sobol does
    g_rot = [6.0, 5.0, 4.0, 3.0, 2.0, 1.0]    # the reverse of Sobol's orientation ranking
    pos, rot = group_sentences(_group_frames(st_pos, st_rot, g_pos, g_rot), GROUPS2, "closed-loop", share=0.9)
    assert pos.startswith("The position error on the closed-loop model is dominated by l1 and l2, holding 90 %")
    assert rot.startswith("The orientation error on the closed-loop model is dominated by l6 and l5, holding 90 %")
    tau_pos = stats.kendalltau(np.abs(g_pos), st_pos).statistic
    tau_rot = stats.kendalltau(g_rot, st_rot).statistic
    assert f"G_norm agrees over the linear sources (Kendall τ-b {tau_pos:.2f}; both put l1 first)" in pos
    assert f"G_rot_norm does not agree over the linear sources (Kendall τ-b {tau_rot:.2f}; G puts l1 first, " \
           "Sobol l6)" in rot
    # one output group: the agreement only (the answer names the dominant sources already)
    (only,) = group_sentences(_group_frames(st_pos, st_rot, g_pos, g_rot), GROUPS2[:1], "closed-loop",
                              dominant=False)
    assert only.startswith("Against the Sobol ST of the exact position error on the closed-loop model, the paper's")


def test_group_sentences_ties_and_spread():
    from kinsens.compare.decision import group_sentences

    flat = [1 / 6] * 6
    (pos,) = group_sentences(_group_frames(flat, flat, [1.0] * 6, [1.0] * 6), GROUPS2[:1], "closed-loop")
    assert "no small set dominates the position error: 6 of 6 sources hold 100 %" in pos
    # a constant G has no rank correlation: no agreement claimed, no NaN printed
    assert "nan" not in pos and "Kendall" not in pos
    # tied within the intervals: G's first is named as within the Sobol intervals of Sobol's largest, not as
    # the first of both (new-user review: "both put l2 first" where Sobol's largest was another source)
    st = [0.30, 0.299, 0.2, 0.1, 0.05, 0.05]
    (pos,) = group_sentences(_group_frames(st, st, [2.0, 3.0, 1.0, 0.5, 0.2, 0.1], [1.0] * 6, conf=0.01),
                             GROUPS2[:1], "closed-loop")
    assert "G puts l2 first, within the Sobol intervals of the largest, l1" in pos and "both put" not in pos
    (pos,) = group_sentences(_group_frames(st, st, [3.0, 2.0, 1.0, 0.5, 0.2, 0.1], [1.0] * 6, conf=0.01),
                             GROUPS2[:1], "closed-loop")
    assert "both put l1 first" in pos
    assert group_sentences({"gsa": None, "ranking": None}, GROUPS2, "closed-loop") == []


def test_tie_levels_read_no_order_into_noise():
    from kinsens.compare.decision import _kendall, tie_levels

    st, conf = np.array([0.473, 0.471, 0.0, 0.0]), np.array([0.018, 0.015, 0.0, 0.0])
    assert list(tie_levels(st, conf)) == [1, 1, 0, 0]
    g = np.array([47.0, 47.0 + 1e-9, 0.0, 0.0])
    g_levels = tie_levels(g, 1e-6 * g.max())
    # phi11/phi12 tied in both: full agreement, whichever way the noise falls
    assert _kendall(g_levels, tie_levels(st, conf)) == pytest.approx(1.0)
    assert _kendall(g_levels, tie_levels(st[[1, 0, 2, 3]], conf[[1, 0, 2, 3]])) == pytest.approx(1.0)
    # a gap larger than both half-widths is an order
    assert list(tie_levels([0.1, 0.2, 0.35], [0.01, 0.01, 0.01])) == [0, 1, 2]


def test_group_sentences_skip_undefined_g():
    """Where Se is undefined G is NaN: those sources are left out of the agreement, without a warning."""
    import warnings

    from kinsens.compare.decision import group_sentences

    st = [0.5, 0.4, 0.05, 0.03, 0.01, 0.01]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (pos,) = group_sentences(_group_frames(st, st, [np.nan] * 6, [np.nan] * 6), GROUPS2[:1], "closed-loop")
    assert "Kendall" not in pos and "nan" not in pos


def test_orientation_spec_is_named_when_it_is_what_fails():
    """A position P95 inside spec_mm while the orientation P95 exceeds spec_arcsec: the answer says which fails."""
    f = _frames(ST, G)
    f["design_review"] = pd.DataFrame({"model": ["closed-loop"] * 2, "pose": ["a", "b"], "p95_mm": [0.03, 0.035],
                                       "worst": [False, True]})
    f["contributors"] = pd.DataFrame({"model": ["closed-loop"], "p_meet_all_poses": [0.56]})
    f["errors"] = pd.DataFrame({"model": ["closed-loop"] * 2, "pose": ["a", "b"], "rot_p95_arcsec": [46.5, 20.0]})
    out = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10, spec_mm=0.05,
                                      spec_arcsec=30.0))
    assert "the orientation error's P95 reaches 46.5 arcsec at a against the 30 arcsec spec (errors.csv), so " \
           "orientation, not position, is what fails the spec there" in out
    f["errors"]["rot_p95_arcsec"] = [25.0, 20.0]
    out = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10, spec_mm=0.05,
                                      spec_arcsec=30.0))
    assert "reaches 25 arcsec" in out and "not position" not in out


def test_group_sentences_count_the_vital_set_as_vital_sets_csv_does():
    """Tied Sobol ST scores enter the dominant set together, as in vital_sets.csv's share rule: with ST 0.5, 0.2,
    0.2, 0.1 and share 0.6 the set is a, b and c (b and c tied), not a and b by a plain running sum."""
    import pandas as pd

    from kinsens.compare.decision import group_sentences
    from kinsens.compare.ranking import vital_members

    src = ["a", "b", "c", "d"]
    st = [0.5, 0.2, 0.2, 0.1]
    gsa = pd.DataFrame({"model": "closed-loop", "method": "sobol", "index": "ST", "aggregation": "gamboa",
                        "poses": "workspace", "output": "xz", "source": src, "value": st, "conf": 0.0})
    ranking = pd.DataFrame({"model": "closed-loop", "method": "G_norm", "group": "linear", "source": src,
                            "score": [4.0, 3.0, 2.0, 1.0], "conf": 0.0})
    s = group_sentences({"gsa": gsa, "ranking": ranking}, [("position", "xz", "norm")], "closed-loop", share=0.6)
    assert "3 of 4 sources hold 90 % of its summed Sobol ST" in s[0], s
    ranked = pd.DataFrame({"model": "closed-loop", "method": "sobol_ST", "source": src, "score": st, "conf": 0.0,
                           "group": "linear"})
    members = vital_members(ranked, ["a"], share=0.6)
    assert sorted(members.loc[members["in_set"].astype(bool), "source"]) == ["a", "b", "c"]


def test_the_answer_says_first_where_the_first_order_model_breaks_down_and_which_machines_fail():
    """errors.csv's linearisation_rel at 1 % or more (the committed studies stay below 0.1 %) and machines that
    cannot assemble open the answer, naming the pose and counting the poses."""
    f = _frames(ST, G)
    base = decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10)
    errors = pd.DataFrame({"model": "closed-loop", "pose": ["p1", "p2", "p3"], "n_samples": 100,
                           "n_failed": [0, 0, 0], "linearisation_rel": [0.002, 0.009, 0.0099]})
    assert decision_sentences({**f, "errors": errors}, ["chain-sum", "closed-loop"], CLAIMED,
                              reduce_factor=10) == base  # below 1 %: nothing added
    errors["linearisation_rel"] = [0.002, 0.043, 0.011]
    errors["n_failed"] = [0, 3, 0]
    out = decision_sentences({**f, "errors": errors}, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10)
    assert out[2:] == base
    assert out[0].startswith("On the closed-loop model 1 % of the sampled machine evaluations cannot assemble, at "
                             "1 of its 3 workspace poses (errors.csv n_failed)"), out[0]
    assert out[1].startswith("On the closed-loop model the exact error departs from the first-order prediction "
                             "J δP by up to 4.3 % of its RMS (at pose p2; 2 of 3 poses at 1 % or more;"), out[1]


def test_a_claim_whose_every_source_is_confirmed_survives_even_if_the_set_holds_more():
    """status 'partial' with every claimed source confirmed: the claim survives and is short of the set (it said
    'survives only in part' above 'confirmed: <every claimed source>')."""
    st = [0.002, 0.30, 0.30, 0.0, 0.002, 0.30, 0.08, 0.0]  # Lb1, Lb2 and phi11 hold 90 %: phi11 is added
    f = _frames(st, G)
    claimed = ["Lb1", "Lb2"]
    f["verdict"] = vital_verdict(rankings(pd.DataFrame(
        [("closed-loop", "sobol_ST", s, v, 0.002) for s, v in zip(SOURCES, st)],
        columns=["model", "method", "source", "score", "conf"]), GROUPS), claimed, GROUPS)
    row = f["verdict"].query("model == 'closed-loop' and method == 'sobol_ST'").iloc[0]
    assert row["status"] == "partial" and row["n_confirmed"] == 2 and row["added"] == "phi11", row.to_dict()
    f.pop("vital_sets")
    text = " ".join(decision_sentences(f, ["closed-loop"], claimed, reduce_factor=10))
    assert ("The claimed vital set (Lb1 and Lb2) survives on the exact machine (closed-loop model): by the total "
            "Sobol index (ST) of the exact error, confirmed: Lb1 and Lb2; but it is not the whole vital set, which "
            "also holds phi11 (added) (verdict.csv)") in text, text


def test_the_answer_says_when_the_error_norm_gives_another_verdict():
    """sobol_ST (the joint components target) and sobol_ST_norm (the error norm, what a spec bounds) can judge the
    claimed sources differently (the flagship: Lb1, Lb2 refuted by one, confirmed by the other): the answer says so;
    nothing is added where they agree."""
    f = _frames(ST, G)
    text = " ".join(decision_sentences(f, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10))
    assert "error norm instead" not in text  # no sobol_ST_norm row
    v = f["verdict"]
    row = v[(v["model"] == "closed-loop") & (v["method"] == "sobol_ST")].copy()
    same = row.assign(method="sobol_ST_norm")
    f2 = {**f, "verdict": pd.concat([v, same], ignore_index=True)}
    assert "error norm instead" not in " ".join(decision_sentences(f2, ["chain-sum", "closed-loop"], CLAIMED,
                                                                reduce_factor=10))
    other = same.assign(confirmed="Lb1,Lb2", refuted="phi21,phi22", status="partial")
    f3 = {**f, "verdict": pd.concat([v, other], ignore_index=True)}
    text = " ".join(decision_sentences(f3, ["chain-sum", "closed-loop"], CLAIMED, reduce_factor=10))
    assert ("By the Sobol ST of the error norm instead (what a spec bounds; sobol_ST_norm): confirmed Lb1 and Lb2; "
            "refuted phi21 and phi22 (verdict.csv).") in text, text


def test_the_design_review_names_the_pose_least_likely_to_meet_the_spec_when_it_is_not_the_worst_one():
    """The worst pose is the largest P95 (one definition throughout); where another pose has a lower p_meet the
    design review names it too, and says whether their Clopper-Pearson intervals overlap."""
    from kinsens.compare.worst import least_likely_clause

    rev = pd.DataFrame({"model": ["closed-loop"] * 3, "pose": ["a", "b", "c"], "p95_mm": [0.03, 0.045, 0.04],
                        "p_meet": [0.99, 0.95, 0.90], "yield_lo": [0.98, 0.94, 0.89], "yield_hi": [0.995, 0.96, 0.91],
                        "worst": [False, True, False]})
    w = rev.iloc[1]
    assert least_likely_clause(rev, w) == ", while the pose least likely to meet the spec is c (p_meet 0.900)"
    rev["yield_hi"] = [0.995, 0.96, 0.945]
    assert least_likely_clause(rev, w).endswith("(p_meet 0.900; the two Clopper–Pearson intervals overlap)")
    rev["p_meet"] = [0.99, 0.90, 0.95]
    assert least_likely_clause(rev, rev.iloc[1]) == ""
    assert least_likely_clause(rev.drop(columns="p_meet"), w) == ""

