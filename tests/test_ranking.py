"""Tests of kinsens.compare.ranking: ranks, ties, resolution, agreement, verdicts."""

from __future__ import annotations

import warnings
from itertools import combinations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kinsens.compare.ranking import (
    agreement,
    auto_vital,
    jaccard,
    rank_scores,
    top_k,
    topk_jaccard,
    verdict,
    verdict_from_members,
    vital_members,
)

SOURCES = ["La1", "Lb1", "D1", "d1", "phi11", "phi21", "La2", "Lb2", "D2", "d2", "phi12", "phi22"]
GROUPS = {s: ("angular" if s.startswith("phi") else "linear") for s in SOURCES}


def frame(scores, model="chain-sum", method="G", sources=None, conf=None):
    sources = SOURCES[: len(scores)] if sources is None else sources
    data = {"model": model, "method": method, "source": sources, "score": scores}
    if conf is not None:
        data["conf"] = conf
    return pd.DataFrame(data)


def by_source(ranked):
    return ranked.set_index("source")


# --------------------------------------------------------------------------
# rank_scores
# --------------------------------------------------------------------------
def test_rank_matches_scipy_rankdata_with_ties():
    s = np.array([0.3, 1.2, 0.3, 5.0, 0.0, 1.2, 1.2, 0.7, 0.3, 2.0, 0.1, 0.05])
    out = by_source(rank_scores(frame(s))).loc[SOURCES]
    np.testing.assert_array_equal(out["rank"].to_numpy(), stats.rankdata(-s, method="min"))  # same code path (or ints/bools): bit-identical
    np.testing.assert_allclose(out["rank_avg"].to_numpy(), stats.rankdata(-s, method="average"))
    counts = pd.Series(s).map(pd.Series(s).value_counts())
    np.testing.assert_array_equal(out["tied"].to_numpy(), (counts > 1).to_numpy())  # same code path (or ints/bools): bit-identical
    assert out["rank"].dtype.kind == "i"


def test_output_columns_order_and_conf_default():
    df = pd.concat([frame([1.0, 3.0, 2.0]), frame([5.0, 4.0, 6.0], method="VG")])
    out = rank_scores(df)
    assert list(out.columns) == ["model", "method", "source", "score", "conf",
                                 "rank", "rank_avg", "tied", "resolved", "rank_best", "rank_worst"]
    assert out["conf"].isna().all()
    assert out["method"].tolist() == ["G"] * 3 + ["VG"] * 3  # order of appearance kept
    assert out["source"].tolist() == ["Lb1", "D1", "La1", "D1", "La1", "Lb1"]
    assert out["rank"].tolist() == [1, 2, 3, 1, 2, 3]
    # deterministic method, no ties -> everything resolved
    assert out["resolved"].all()


def test_ties_within_relative_tolerance():
    out = by_source(rank_scores(frame([1.0, 1.0 + 1e-12, 0.5, 1.0 - 1e-5])))
    assert out.loc["La1", "tied"] and out.loc["Lb1", "tied"]
    assert out.loc["La1", "rank"] == out.loc["Lb1", "rank"] == 1
    assert out.loc["La1", "rank_avg"] == pytest.approx(1.5)
    # 1e-5 relative difference is a real difference
    assert not out.loc["d1", "tied"] and out.loc["d1", "rank"] == 3
    # deterministic ties share one determined place: resolved
    assert out.loc["La1", "resolved"] and out.loc["d1", "resolved"]


def test_issue_examples_near_tie_and_exact_zero():
    # closed-loop sobol_ST of par2_paper: phi11/phi12 differ in the 8th digit; phi21/phi22 are exactly 0
    src = ["phi11", "phi12", "Lb1", "Lb2", "phi21", "phi22"]
    out = by_source(rank_scores(frame([0.4727548475, 0.4727548387, 0.0114952621, 0.01149526191, 0.0, 0.0],
                                      sources=src, method="sobol_ST",
                                      conf=[0.0177, 0.0147, 0.00044, 0.00044, 0.0, 0.0])))
    assert out.loc["phi11", "tied"] and out.loc["phi12", "tied"]
    assert out.loc["phi11", "rank"] == out.loc["phi12", "rank"] == 1
    assert out.loc["phi11", "resolved"] and out.loc["phi12", "resolved"]
    assert out.loc["Lb1", "rank"] == out.loc["Lb2", "rank"] == 3 and out.loc["Lb1", "resolved"]
    # exactly zero: tied at the last place and resolved as zero
    assert out.loc["phi21", "tied"] and out.loc["phi21", "resolved"] and out.loc["phi21", "rank"] == 5
    assert (out.loc["phi21", "rank_best"], out.loc["phi21", "rank_worst"]) == (5, 6)
    assert (out.loc["phi11", "rank_best"], out.loc["phi11", "rank_worst"]) == (1, 2)


def test_ties_ordered_by_source_name():
    out = rank_scores(frame([2.0, 1.0, 2.0, 2.0], sources=["z", "a", "m", "b"]))
    assert out["source"].tolist() == ["b", "m", "z", "a"]
    shuffled = rank_scores(frame([2.0, 2.0, 1.0, 2.0], sources=["m", "z", "a", "b"]))
    assert shuffled["source"].tolist() == ["b", "m", "z", "a"]
    assert auto_vital({"z": 3.0, "b": 3.0, "a": 1.0}, None, 1) == ["b", "z"]


def test_rank_interval_brackets_rank():
    out = by_source(rank_scores(frame([10.0, 7.0, 6.8, 2.0], conf=[0.5, 0.2, 0.3, 0.1])))
    assert (out.loc["La1", "rank_best"], out.loc["La1", "rank_worst"]) == (1, 1)
    assert (out.loc["Lb1", "rank_best"], out.loc["Lb1", "rank_worst"]) == (2, 3)
    assert (out.loc["D1", "rank_best"], out.loc["D1", "rank_worst"]) == (2, 3)
    assert ((out["rank_best"] <= out["rank"]) & (out["rank"] <= out["rank_worst"])).all()


def test_nan_scores_ranked_last_and_unresolved():
    out = rank_scores(frame([np.nan, 2.0, np.nan, 1.0]))
    assert out["source"].tolist()[:2] == ["Lb1", "d1"]
    last = by_source(out).loc[["La1", "D1"]]
    assert (last["rank"] == 3).all()
    assert (last["rank_avg"] == 3.5).all()
    assert not last["resolved"].any()
    assert by_source(out).loc[["Lb1", "d1"], "resolved"].all()


def test_resolved_on_constructed_intervals():
    # La1 [9.5, 10.5] separated from Lb1 [6.8, 7.2]; Lb1 overlaps D1 [6.5, 7.1];
    # d1 [2, 2] separated from D1; phi11/phi21 tied exactly.
    df = frame([10.0, 7.0, 6.8, 2.0, 1.0, 1.0], conf=[0.5, 0.2, 0.3, np.nan, 0.0, 0.0])
    out = by_source(rank_scores(df))
    assert out.loc["La1", "resolved"]
    assert not out.loc["Lb1", "resolved"] and not out.loc["D1", "resolved"]
    assert out.loc["d1", "resolved"]
    assert out.loc["phi11", "tied"] and out.loc["phi11", "resolved"]  # exact tie, nothing else near
    assert not out.loc["La1", "tied"] and not out.loc["Lb1", "tied"]  # overlap is not a tie
    # touching intervals overlap (closed intervals)
    touch = by_source(rank_scores(frame([1.0, 0.6], conf=[0.2, 0.2])))
    assert not touch["resolved"].any()
    apart = by_source(rank_scores(frame([1.0, 0.59], conf=[0.2, 0.2])))
    assert apart["resolved"].all()


def test_resolved_against_wide_non_neighbour_interval():
    # D1's interval [0, 10] reaches La1 although Lb1 lies between them.
    out = by_source(rank_scores(frame([9.0, 7.0, 5.0], conf=[0.1, 0.1, 5.0])))
    assert not out.loc["La1", "resolved"]
    assert not out.loc["D1", "resolved"]


# --------------------------------------------------------------------------
# top_k and Jaccard
# --------------------------------------------------------------------------
def test_top_k_plain_tie_and_nan():
    assert top_k(frame([4.0, 3.0, 2.0, 1.0]), 2) == {"La1", "Lb1"}
    # tie at the boundary: all tied sources are included (set larger than k)
    assert top_k(frame([4.0, 3.0, 3.0, 1.0]), 2) == {"La1", "Lb1", "D1"}
    assert top_k(frame([4.0, 3.0, 3.0, 1.0]), 3) == {"La1", "Lb1", "D1"}
    assert top_k(frame([np.nan, 3.0, 2.0]), 3) == {"Lb1", "D1"}
    assert top_k(rank_scores(frame([1.0, 2.0, 3.0])), 1) == {"D1"}


def test_jaccard_hand_cases():
    assert jaccard({"a", "b"}, {"c", "d"}) == 0.0
    assert jaccard({"a", "b"}, {"b", "a"}) == 1.0
    assert jaccard({"a", "b", "c", "d"}, {"c", "d", "e", "f"}) == pytest.approx(2 / 6)
    assert np.isnan(jaccard(set(), set()))


def test_topk_jaccard_disjoint_identical_partial_and_tie():
    a = frame([6.0, 5.0, 4.0, 3.0, 2.0, 1.0])
    assert topk_jaccard(a, frame([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), 3) == 0.0
    assert topk_jaccard(a, frame([60.0, 50.0, 40.0, 3.0, 2.0, 1.0]), 3) == 1.0
    # top4 a = {La1, Lb1, D1, d1}; top4 b = {D1, d1, phi11, phi21} -> 2/6
    b = frame([1.0, 2.0, 5.0, 6.0, 4.0, 3.0])
    assert topk_jaccard(a, b, 4) == pytest.approx(2 / 6)
    # tie at the boundary of b: top2 b = {La1, Lb1, D1} -> 2/3
    c = frame([9.0, 3.0, 3.0, 1.0, 0.5, 0.1])
    assert topk_jaccard(a, c, 2) == pytest.approx(2 / 3)


# --------------------------------------------------------------------------
# agreement
# --------------------------------------------------------------------------
def _four_rankings():
    s = {
        ("chain-sum", "G"): [0.3, 1.2, 0.3, 5.0, 0.0, 1.2, 1.2, 0.7, 0.3, 2.0, 0.1, 0.05],
        ("chain-sum", "ST"): [0.2, 1.0, 0.4, 4.0, 0.1, 1.3, 1.1, 0.6, 0.3, 2.5, 0.1, 0.0],
        ("closed-loop", "G"): [1.0, 1.0, 1.0, 3.0, 3.0, 2.0, 0.5, 0.5, 0.2, 4.0, 0.1, 0.1],
        ("closed-loop", "ST"): [5.0, 4.0, 3.0, 2.0, 1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3],
    }
    df = pd.concat([frame(v, model=m, method=me) for (m, me), v in s.items()], ignore_index=True)
    return s, df


def test_agreement_matches_scipy_with_ties():
    s, df = _four_rankings()
    # shuffled rows must not matter
    out = agreement(df.sample(frac=1.0, random_state=3), k=3)
    assert list(out.columns)[:8] == ["model_a", "method_a", "model_b", "method_b",
                                     "kendall_tau", "spearman_rho", "k", "topk_jaccard"]
    assert len(out) == 6
    pairs = {((r.model_a, r.method_a), (r.model_b, r.method_b)) for r in out.itertuples()}
    assert {frozenset(p) for p in pairs} == {frozenset(p) for p in combinations(s, 2)}
    for r in out.itertuples():
        xa, xb = s[(r.model_a, r.method_a)], s[(r.model_b, r.method_b)]
        assert r.kendall_tau == pytest.approx(stats.kendalltau(xa, xb).statistic, abs=1e-12)
        assert r.spearman_rho == pytest.approx(stats.spearmanr(xa, xb).statistic, abs=1e-12)
        ta = {SOURCES[i] for i in np.flatnonzero(stats.rankdata(-np.array(xa), "min") <= 3)}
        tb = {SOURCES[i] for i in np.flatnonzero(stats.rankdata(-np.array(xb), "min") <= 3)}
        assert r.topk_jaccard == pytest.approx(len(ta & tb) / len(ta | tb))
        assert (r.n_top_a, r.n_top_b) == (len(ta), len(tb))
        assert r.k == 3


def test_agreement_pair_kinds_in_order_of_appearance():
    _, df = _four_rankings()
    out = agreement(df, k=2)
    combos = [(r.model_a, r.method_a, r.model_b, r.method_b) for r in out.itertuples()]
    assert combos[0] == ("chain-sum", "G", "chain-sum", "ST")       # same model
    assert ("chain-sum", "G", "closed-loop", "G") in combos         # same method
    assert ("chain-sum", "ST", "closed-loop", "G") in combos        # different both


def test_agreement_hand_values_and_tolerance_ties():
    a = frame([4.0, 3.0, 2.0, 1.0])
    rev = frame([1.0, 2.0, 3.0, 4.0], method="rev")
    near = frame([4.0, 2.0, 2.0 * (1 + 1e-12), 1.0], method="near")  # near-tie = tie
    out = agreement(pd.concat([a, rev, near]), k=2).set_index(["method_a", "method_b"])
    assert out.loc[("G", "rev"), "kendall_tau"] == pytest.approx(-1.0)
    assert out.loc[("G", "rev"), "spearman_rho"] == pytest.approx(-1.0)
    assert out.loc[("G", "rev"), "topk_jaccard"] == 0.0
    exact_tie = [4.0, 2.0, 2.0, 1.0]
    assert out.loc[("G", "near"), "kendall_tau"] == pytest.approx(
        stats.kendalltau([4, 3, 2, 1], exact_tie).statistic)
    assert out.loc[("G", "near"), "spearman_rho"] == pytest.approx(
        stats.spearmanr([4, 3, 2, 1], exact_tie).statistic)
    assert out.loc[("G", "near"), "kendall_tau"] < 1.0


def test_agreement_constant_ranking_is_nan_without_warning():
    df = pd.concat([frame([4.0, 3.0, 2.0, 1.0]), frame([1.0, 1.0, 1.0, 1.0], method="flat")])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = agreement(df, k=1)
    assert np.isnan(out.loc[0, "kendall_tau"]) and np.isnan(out.loc[0, "spearman_rho"])
    assert out.loc[0, "n_top_b"] == 4
    assert out.loc[0, "topk_jaccard"] == pytest.approx(1 / 4)


def test_agreement_omits_nan_sources():
    xa = [4.0, 3.0, np.nan, 1.0, 0.5]
    xb = [3.0, 4.0, 9.0, 0.5, 1.0]
    out = agreement(pd.concat([frame(xa), frame(xb, method="VG")]), k=2)
    keep = [0, 1, 3, 4]
    assert out.loc[0, "kendall_tau"] == pytest.approx(
        stats.kendalltau(np.take(xa, keep), np.take(xb, keep)).statistic)


# --------------------------------------------------------------------------
# verdict
# --------------------------------------------------------------------------
def _row(out, method="G"):
    return out.set_index("method").loc[method]


def test_verdict_confirmed_refuted_partial():
    df = pd.concat([
        frame([5.0, 4.0, 3.0, 2.0, 1.0, 0.5], method="G"),
        frame([0.5, 1.0, 2.0, 3.0, 4.0, 5.0], method="rev"),
        frame([5.0, 1.0, 4.0, 2.0, 3.0, 0.5], method="mix"),
    ])
    out = verdict(df, ["Lb1", "La1"])
    assert list(out.columns) == ["model", "method", "rule", "confirmed", "refuted", "unresolved", "added",
                                 "n_confirmed", "n_refuted", "n_unresolved", "n_added", "k", "n_vital", "status"]
    g, r, m = _row(out, "G"), _row(out, "rev"), _row(out, "mix")
    assert (g["status"], g["confirmed"], g["refuted"], g["added"]) == ("confirmed", "La1,Lb1", "", "")
    assert (r["status"], r["confirmed"], r["refuted"], r["added"]) == ("refuted", "", "La1,Lb1", "phi11,phi21")
    assert (m["status"], m["confirmed"], m["refuted"], m["added"]) == ("partial", "La1", "Lb1", "D1")
    assert out["k"].tolist() == [2, 2, 2] and out["n_confirmed"].tolist() == [2, 0, 1]
    assert (out["unresolved"] == "").all()  # deterministic, no ties
    assert (out["rule"] == "top_k").all()


def test_verdict_within_unit_groups():
    # linear scores are much larger than angular ones: without groups the
    # angular claim is refuted; within groups both claims are confirmed.
    scores = {"La1": 50.0, "Lb1": 40.0, "D1": 30.0, "d1": 20.0, "phi11": 0.2, "phi21": 0.1}
    df = frame(list(scores.values()), sources=list(scores))
    plain = _row(verdict(df, ["La1", "phi11"]))
    assert plain["status"] == "partial" and plain["refuted"] == "phi11" and plain["added"] == "Lb1"
    grouped = _row(verdict(df, ["La1", "phi11"], groups=GROUPS))
    assert grouped["status"] == "confirmed" and grouped["confirmed"] == "La1,phi11"
    assert grouped["n_vital"] == 2 and grouped["rule"] == "unit_group_top_k"
    wrong = _row(verdict(df, ["Lb1", "phi21"], groups=GROUPS))
    assert wrong["status"] == "refuted" and wrong["added"] == "La1,phi11"
    # a group with no claimed source contributes nothing to the vital set
    lin_only = _row(verdict(df, ["La1", "Lb1"], groups=GROUPS))
    assert lin_only["status"] == "confirmed" and lin_only["added"] == ""


def test_verdict_unresolved_boundary_from_intervals():
    # k = 2; Lb1 (claimed, inside) overlaps D1 (outside): both uncertain.
    # La1 is far above and d1 far below: resolved.
    df = frame([10.0, 5.0, 4.8, 1.0], conf=[0.3, 0.2, 0.2, 0.1])
    out = _row(verdict(df, ["La1", "Lb1"]))
    assert out["status"] == "unresolved"
    assert (out["confirmed"], out["unresolved"], out["refuted"], out["added"]) == ("La1", "D1,Lb1", "", "")
    # Claiming D1 instead: D1 and Lb1 are both unresolved, nothing refuted or added.
    out = _row(verdict(df, ["La1", "D1"]))
    assert out["status"] == "unresolved" and out["added"] == "" and out["refuted"] == ""
    assert out["unresolved"] == "D1,Lb1"
    # Tighter intervals: nothing unresolved.
    tight = frame([10.0, 5.0, 4.8, 1.0], conf=[0.3, 0.05, 0.05, 0.1])
    t = _row(verdict(tight, ["La1", "Lb1"]))
    assert t["unresolved"] == "" and t["status"] == "confirmed"


def test_verdict_tie_straddling_boundary():
    df = frame([10.0, 5.0, 5.0, 1.0])
    out = _row(verdict(df, ["La1", "Lb1"]))
    assert out["n_vital"] == 3 and out["added"] == ""
    assert out["status"] == "unresolved"
    assert out["unresolved"] == "D1,Lb1" and out["confirmed"] == "La1"


def test_verdict_nan_claimed_is_unresolved():
    out = _row(verdict(frame([np.nan, 5.0, 4.0]), ["La1"]))
    assert out["status"] == "unresolved" and out["added"] == "Lb1"
    assert out["unresolved"] == "La1"


def test_every_source_has_one_verdict_word():
    rng = np.random.default_rng(0)
    for _ in range(30):
        s = rng.uniform(0, 1, 8)
        c = rng.uniform(0, 0.2, 8)
        df = frame(s, conf=c)
        for share in (None, 0.5, 0.9):
            m = vital_members(df, ["La1", "D1", "phi11"], share=share)
            assert set(m["verdict"]) <= {"confirmed", "refuted", "unresolved", "added", ""}
            claimed = m[m["claimed"]]
            assert set(claimed["verdict"]) <= {"confirmed", "refuted", "unresolved"}
            v = verdict_from_members(m, ["La1", "D1", "phi11"]).iloc[0]
            n = v["n_confirmed"] + v["n_refuted"] + v["n_unresolved"] + v["n_added"]
            assert n == (m["verdict"] != "").sum()
            # a surely-in source is in the nominal set; a surely-out one is not
            assert m.loc[m["membership"] == "in", "in_set"].all()
            assert not m.loc[m["membership"] == "out", "in_set"].any()


# --------------------------------------------------------------------------
# vital sets across all sources (share rule)
# --------------------------------------------------------------------------
def test_share_rule_chooses_across_all_sources():
    # par2_normal, closed-loop sobol_ST: D1, D2, d1, d2 (0.052) above phi11, phi12 (0.036)
    src = ["La1", "Lb1", "D1", "d1", "phi11", "phi21", "La2", "Lb2", "D2", "d2", "phi12", "phi22"]
    st = [0.01, 0.03, 0.052, 0.052, 0.036, 0.0, 0.01, 0.03, 0.052, 0.052, 0.036, 0.0]
    df = frame(st, sources=src, method="sobol_ST", conf=[0.001] * 12)
    m = vital_members(df, ["Lb1", "Lb2", "phi11", "phi12"], GROUPS, share=0.9,
                      grouped=lambda meth: meth.startswith(("G_", "VG_")))
    m = m.set_index("source")
    order = list(m.index)
    assert order[:4] == ["D1", "D2", "d1", "d2"]
    assert order.index("phi11") > order.index("d2")
    assert m.loc[["D1", "D2", "d1", "d2"], "verdict"].eq("added").all()
    total = sum(st)
    assert m.loc["d2", "cum_share"] == pytest.approx(4 * 0.052 / total)
    assert m["share"].sum() == pytest.approx(1.0)
    # the set is the smallest prefix of whole tie groups holding 90 %: all but La1, La2 and the zeros
    assert set(m.index[m["in_set"]]) == {"D1", "D2", "d1", "d2", "phi11", "phi12", "Lb1", "Lb2"}
    assert not m.loc[["La1", "La2", "phi21", "phi22"], "in_set"].any()
    assert (m["rule"] == "share").all()


def test_share_rule_dominant_pair_and_exact_scores():
    df = frame([0.47, 0.47, 0.012, 0.012, 0.0, 0.0], sources=["phi11", "phi12", "Lb1", "Lb2", "phi21", "phi22"])
    m = vital_members(df, ["Lb1", "Lb2", "phi21", "phi22"], share=0.9).set_index("source")
    assert set(m.index[m["in_set"]]) == {"phi11", "phi12"}
    assert m.loc[["phi11", "phi12"], "verdict"].eq("added").all()
    assert m.loc[["Lb1", "Lb2", "phi21", "phi22"], "verdict"].eq("refuted").all()
    v = verdict(df, ["Lb1", "Lb2", "phi21", "phi22"], share=0.9).iloc[0]
    assert v["status"] == "refuted" and v["added"] == "phi11,phi12" and v["unresolved"] == ""
    # share = 1: every source with a positive score
    m1 = vital_members(df, ["Lb1"], share=1.0).set_index("source")
    assert set(m1.index[m1["in_set"]]) == {"phi11", "phi12", "Lb1", "Lb2"}


def test_share_rule_tie_groups_are_all_in_or_all_out():
    # four exactly equal sources, share 0.5: the tie group of four is taken whole
    df = frame([3.0, 1.0, 1.0, 1.0, 1.0], sources=["a", "b", "c", "d", "e"])
    m = vital_members(df, ["a"], share=0.5).set_index("source")
    assert set(m.index[m["in_set"]]) == {"a", "b", "c", "d", "e"}
    m = vital_members(df, ["a"], share=0.4).set_index("source")
    assert set(m.index[m["in_set"]]) == {"a"}


def test_wide_intervals_make_unresolved_not_flipped():
    """A --quick run (wide intervals) may only turn a resolved verdict into 'unresolved', never flip it."""
    src = ["phi21", "phi22", "phi11", "phi12", "Lb1", "Lb2", "La1", "La2", "D1", "D2", "d1", "d2"]
    full = [0.338, 0.338, 0.150, 0.150] + [0.00308] * 8
    full_conf = [0.013, 0.012, 0.006, 0.006] + [0.00013] * 8
    claimed = ["Lb1", "Lb2", "phi21", "phi22"]
    rng = np.random.default_rng(1)
    ref = vital_members(frame(full, sources=src, conf=full_conf), claimed, share=0.9).set_index("source")
    ref_top = vital_members(frame(full, sources=src, conf=full_conf), claimed).set_index("source")
    for _ in range(40):
        noisy = np.array(full) + rng.normal(0, 0.01, 12) * np.r_[[1] * 4, [0.05] * 8]
        conf = np.array(full_conf) * 4
        for r0, share in ((ref, 0.9), (ref_top, None)):
            q = vital_members(frame(noisy, sources=src, conf=conf), claimed, share=share).set_index("source")
            for s_ in src:
                a, b = r0.loc[s_, "membership"], q.loc[s_, "membership"]
                assert {a, b} != {"in", "out"}, (s_, a, b)
    # the claimed Lb1, Lb2 of the chain-sum: never confirmed across all sources
    assert ref.loc[["Lb1", "Lb2"], "verdict"].eq("refuted").all()
    assert ref_top.loc[["Lb1", "Lb2"], "verdict"].eq("refuted").all()


def test_bad_share():
    df = frame([3.0, 2.0, 1.0])
    with pytest.raises(ValueError, match=r"'share' parameter of vital_members must be in \(0, 1\]"):
        vital_members(df, ["La1"], share=1.5)
    with pytest.raises(TypeError, match="'share' parameter of vital_members must be a number"):
        vital_members(df, ["La1"], share="0.9")
    with pytest.raises(ValueError, match="'groups' parameter of vital_members is needed"):
        vital_members(df, ["La1"], grouped=lambda m: True)


# --------------------------------------------------------------------------
# auto_vital
# --------------------------------------------------------------------------
def test_auto_vital_per_group():
    g = {"La1": 3.0, "Lb1": 9.0, "D1": 5.0, "phi11": 0.01, "phi21": 0.03, "phi12": 0.02}
    assert auto_vital(g, GROUPS, 1) == ["Lb1", "phi21"]
    assert auto_vital(g, GROUPS, {"linear": 2, "angular": 1}) == ["Lb1", "D1", "phi21"]
    assert auto_vital(g, GROUPS, {"angular": 2}) == ["phi21", "phi12"]
    assert auto_vital(pd.Series(g), None, 2) == ["Lb1", "D1"]
    tie = {"La1": 3.0, "Lb1": 3.0, "D1": 1.0}
    assert auto_vital(tie, None, 1) == ["La1", "Lb1"]


# --------------------------------------------------------------------------
# bad inputs
# --------------------------------------------------------------------------
def test_missing_columns_named():
    bad = pd.DataFrame({"model": ["m"], "source": ["a"], "value": [1.0]})
    with pytest.raises(ValueError, match=r"missing the column\(s\) \['method', 'score'\].*"
                                         r"Columns present: \['model', 'source', 'value'\]"):
        rank_scores(bad)
    with pytest.raises(ValueError, match="missing the column"):
        agreement(bad, 1)
    with pytest.raises(ValueError, match="missing the column"):
        verdict(bad, ["a"])
    with pytest.raises(TypeError, match="must be a pandas DataFrame"):
        rank_scores({"model": "m"})


def test_bad_frame_contents():
    with pytest.raises(ValueError, match="one row per .*duplicates"):
        rank_scores(frame([1.0, 2.0], sources=["a", "a"]))
    with pytest.raises(ValueError, match="'conf' must be >= 0 or NaN.*'Lb1'"):
        rank_scores(frame([1.0, 2.0], conf=[0.1, -0.1]))
    with pytest.raises(ValueError, match="'score' must be finite or NaN"):
        rank_scores(frame([1.0, np.inf]))
    with pytest.raises(ValueError, match="'score' must be numeric"):
        rank_scores(frame(["x", "y"]))
    with pytest.raises(ValueError, match="at least one row"):
        rank_scores(frame([]))


def test_bad_k():
    df = pd.concat([frame([1.0, 2.0, 3.0]), frame([3.0, 2.0, 1.0], method="VG")])
    with pytest.raises(ValueError, match=r"The 'k' parameter of agreement must be an int in \[1, 3\].*Got 4 instead"):
        agreement(df, 4)
    with pytest.raises(ValueError, match="The 'k' parameter of agreement must be an int >= 1. Got 0 instead"):
        agreement(df, 0)
    with pytest.raises(TypeError, match="The 'k' parameter of agreement must be an int. Got 1.5"):
        agreement(df, 1.5)
    with pytest.raises(ValueError, match=r"The 'k' parameter of top_k must be an int in \[1, 3\]"):
        top_k(frame([1.0, 2.0, 3.0]), 5)
    with pytest.raises(ValueError, match=r"The 'k' parameter of topk_jaccard must be an int in \[1, 2\]"):
        topk_jaccard(frame([1.0, 2.0, 3.0]), frame([1.0, 2.0]), 3)
    with pytest.raises(ValueError, match="single \\(model, method\\) ranking. Got 2"):
        top_k(df, 1)
    with pytest.raises(ValueError, match=r"The 'k' parameter of auto_vital must be an int in \[0, 1\]"):
        auto_vital({"La1": 1.0, "phi11": 2.0}, GROUPS, {"angular": 2})
    with pytest.raises(ValueError, match=r"'k' parameter of auto_vital names unknown group\(s\) \['Linear'\]"):
        auto_vital({"La1": 1.0, "phi11": 2.0}, GROUPS, {"Linear": 1})


def test_agreement_needs_same_sources():
    df = pd.concat([frame([1.0, 2.0, 3.0]), frame([1.0, 2.0], method="VG")])
    with pytest.raises(ValueError, match=r"same sources.*lacks \['D1'\]"):
        agreement(df, 1)


def test_bad_claimed_and_groups():
    df = frame([3.0, 2.0, 1.0])
    with pytest.raises(ValueError, match=r"unknown source\(s\) \['X9'\]\. Known sources: \['La1', 'Lb1', 'D1'\]"):
        verdict(df, ["La1", "X9"])
    with pytest.raises(ValueError, match="must not repeat sources"):
        verdict(df, ["La1", "La1"])
    with pytest.raises(ValueError, match="at least one source"):
        verdict(df, [])
    with pytest.raises(TypeError, match="sequence of source names"):
        verdict(df, "La1")
    with pytest.raises(ValueError, match=r"assign a group to every source. Missing: \['D1'\]"):
        verdict(df, ["La1"], groups={"La1": "linear", "Lb1": "linear"})
    two = pd.concat([df, frame([3.0, 2.0], method="VG")])
    with pytest.raises(ValueError, match=r"\['D1'\] that \('chain-sum', 'VG'\) does not rank"):
        verdict(two, ["D1"])


# --------------------------------------------------------------------------
# ranking.csv and verdict.csv of a study (kinsens.compare.scores)
# --------------------------------------------------------------------------
def test_rank_in_group_uses_the_tie_groups_of_the_whole_ranking():
    from kinsens.compare.scores import rankings

    # Lb1/Lb2 tied over all sources (1 ppm of the largest score) are tied within their group too
    src = ["phi11", "phi12", "Lb1", "Lb2", "D1", "phi21", "phi22"]
    sc = frame([0.4727548475, 0.4727548387, 0.0114952621, 0.0114952619, 0.00698, 0.0, 0.0], sources=src,
               method="sobol_ST", conf=[0.0177, 0.0147, 0.00044, 0.00044, 0.0003, 0.0, 0.0])
    r = rankings(sc, GROUPS).set_index("source")
    assert list(r.columns) == ["model", "method", "group", "score", "conf", "rank", "rank_in_group", "tied",
                               "resolved", "rank_best", "rank_worst"]
    assert r.loc["Lb1", "tied"] and r.loc["Lb2", "tied"]
    assert r.loc["Lb1", "rank"] == r.loc["Lb2", "rank"] == 3
    assert r.loc["Lb1", "rank_in_group"] == r.loc["Lb2", "rank_in_group"] == 1
    assert r.loc["D1", "rank_in_group"] == 3
    assert r.loc["phi11", "rank_in_group"] == r.loc["phi12", "rank_in_group"] == 1
    assert r.loc["phi21", "rank_in_group"] == r.loc["phi22", "rank_in_group"] == 3
    assert r["resolved"].all()


def test_study_verdict_rules_per_method():
    from kinsens.compare.scores import rankings, vital_sets, vital_verdict

    g = {"La1": 0.4, "Lb1": 0.35, "D1": 0.45, "d1": 0.45, "phi11": 47.0, "phi21": 136.0}
    st = {"La1": 0.003, "Lb1": 0.003, "D1": 0.003, "d1": 0.003, "phi11": 0.15, "phi21": 0.34}
    sc = pd.concat([frame(list(g.values()), sources=list(g), method="G_norm"),
                    frame(list(st.values()), sources=list(st), method="sobol_ST", conf=[0.0001] * 4 + [0.01] * 2)])
    r = rankings(sc, GROUPS)
    claimed = ["Lb1", "phi21"]
    members = vital_sets(r, claimed, GROUPS)
    v = vital_verdict(r, claimed, GROUPS, members=members).set_index("method")
    assert v.loc["G_norm", "rule"] == "unit_group_top_k" and np.isnan(v.loc["G_norm", "vital_share"])
    assert v.loc["sobol_ST", "rule"] == "share" and v.loc["sobol_ST", "vital_share"] == pytest.approx(0.9)
    # per group, G refutes Lb1 (D1, d1 tied above it: unresolved which one)
    assert v.loc["G_norm", "refuted"] == "Lb1" and v.loc["G_norm", "unresolved"] == "D1,d1"
    # across all sources, Sobol keeps the two angular sources (97.4 % of the total) and refutes Lb1
    assert v.loc["sobol_ST", "confirmed"] == "phi21" and v.loc["sobol_ST", "refuted"] == "Lb1"
    assert v.loc["sobol_ST", "added"] == "phi11" and v.loc["sobol_ST", "status"] == "partial"


@pytest.mark.parametrize("seed", range(6))
def test_rank_correlation_equals_scipy(seed):
    """Kendall tau-b and Spearman rho against scipy.stats, with ties (rounded draws), NaNs and a reversal."""
    from kinsens.compare.ranking import rank_correlation

    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 40))
    x = np.round(rng.normal(size=n), 1 if seed % 2 else 6)
    y = np.round(x * rng.choice([-1.0, 1.0]) + rng.normal(scale=0.5, size=n), 1)
    x[rng.integers(0, n)] = np.nan
    ok = ~np.isnan(x) & ~np.isnan(y)
    tau, rho = rank_correlation(x, y)
    assert tau == pytest.approx(stats.kendalltau(x[ok], y[ok]).statistic, rel=1e-14, abs=1e-15)
    assert rho == pytest.approx(stats.spearmanr(x[ok], y[ok]).statistic, rel=1e-14, abs=1e-15)
    assert np.isnan(rank_correlation(np.ones(5), np.arange(5.0))).all()


def test_rows_of_tolerance_ties_follow_names_not_the_last_bits():
    """Scores tied within the tolerance keep their row order (by name) whichever is larger in the last bits,
    as happens when the same study runs on another CPU's SIMD path."""
    for eps in (1e-15, -1e-15):
        f = frame([0.3, 0.1, 0.3 * (1 + eps), 0.05], sources=["Lb1", "D1", "La1", "d1"])
        out = rank_scores(f)
        assert list(out["source"]) == ["La1", "Lb1", "D1", "d1"]
        assert list(out["rank"]) == [1, 1, 3, 4] and out["tied"].tolist() == [True, True, False, False]


def test_share_set_is_vital_members_in_set():
    """share_set (the answer's dominant sources) is the share rule's nominal set of vital_members, ties and
    NaN included, on random scores with tied groups."""
    import pandas as pd

    from kinsens.compare.ranking import share_set, vital_members

    rng = np.random.default_rng(5)
    for trial in range(40):
        n = int(rng.integers(3, 12))
        score = rng.choice([0.5, 0.2, 0.2, 0.1, 0.05, 0.0], size=n) * rng.choice([1.0, 3.0]) + \
            (rng.random(n) * 1e-3 if trial % 3 == 0 else 0.0)
        if trial % 5 == 0:
            score[0] = np.nan
        names = [f"s{i:02d}" for i in range(n)]
        share = float(rng.choice([0.5, 0.8, 0.9, 1.0]))
        ranked = pd.DataFrame({"model": "m", "method": "sobol_ST", "source": names, "score": score, "conf": 0.0,
                               "group": "linear"})
        members = vital_members(ranked, [names[1]], share=share).set_index("source").loc[names]
        assert np.array_equal(share_set(score, share, names), members["in_set"].astype(bool).to_numpy()), trial
