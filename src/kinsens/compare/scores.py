"""Ranking comparison, verdict on the claimed vital set, and design review (docs/theory.md §5).

Every ranking method gives one score per source and model:

=================  =============================================================
``G_<dir>``        ``|G|`` in one direction (paper eq. 23), tolerance-free
``G_norm``         ``||G[:, j]||`` over the directions
``VG_<dir>``       VG in one direction (eq. 24); ``VG_norm`` summed over them
``linear``         linearised variance contribution ``J²σ² / ΣJ²σ²``, jointly
                   over the error components and the workspace (Gamboa)
``sobol_S1``       Sobol first order of the exact error, joint components
``sobol_ST``       Sobol total order of the exact error, joint components
``sobol_ST_norm``  Sobol total order of the error norm
``morris``         Morris μ* of the error norm (mm), mean over the workspace
``efast_ST``       eFAST total order, joint components (representative points)
``delta``          delta moment-independent index of the norm (points)
=================  =============================================================

G and VG mix units across groups (mm/mm against mm/rad): their overall ranks
compare incomparable numbers, so the verdict compares them *within each unit
group*, as the paper does (the top ``k_g`` sources of every group ``g``,
``k_g`` = the number of claimed sources in ``g``). Every other method scores
all sources on one scale — Sobol, eFAST and delta indices are shares of the
error's variance (or distribution), the linear contribution is a variance
share, Morris μ* is in the output's unit per full tolerance range — so its
vital set is chosen *across all sources*: the smallest set of sources, by
decreasing score, that holds at least ``VITAL_SHARE`` (90 %) of the total
score (see :func:`kinsens.compare.ranking.vital_members`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kinsens.compare import ranking
from kinsens.compare.capability import clopper_pearson
from kinsens.compare.worst import worst_index

__all__ = ["VITAL_SHARE", "unit_group_method", "scores_frame", "rankings", "vital_sets", "vital_verdict",
           "design_statements", "design_review"]

#: default share of the total score a cross-source vital set must hold
VITAL_SHARE = 0.9


def unit_group_method(method: str) -> bool:
    """True for the paper's deterministic indices (G_*, VG_*), compared within unit groups."""
    return str(method).startswith(("G_", "VG_"))


def _gsa_scores(gsa, model, method, index, output, aggregation, label):
    sub = gsa[(gsa["model"] == model) & (gsa["method"] == method) & (gsa["index"] == index)
              & (gsa["output"] == output) & (gsa["aggregation"] == aggregation)]
    if "poses" in sub and sub["poses"].nunique() > 1:  # e.g. "linear" of both runs: the workspace one
        sub = sub[sub["poses"] == "workspace"]
    return [(model, label, r.source, r.value, r.conf) for r in sub.itertuples()]


def scores_frame(indices: pd.DataFrame, gsa: pd.DataFrame | None, joint: str) -> pd.DataFrame:
    """Scores of every (model, method, source): the input of :func:`rankings`.

    Parameters
    ----------
    indices : indices.csv frame
    gsa : gsa.csv frame or None
    joint : str
        Name of the joint-components output (e.g. ``"xz"``).
    """
    rows = []
    for (model, direction), sub in indices.groupby(["model", "direction"], sort=False):
        for r in sub.itertuples():
            rows.append((model, f"G_{direction}", r.source, abs(r.G), np.nan))
            rows.append((model, f"VG_{direction}", r.source, r.VG, np.nan))
    if gsa is not None:
        for model in dict.fromkeys(gsa["model"]):
            spec = [("linear", "S1", joint, "gamboa", "linear"), ("sobol", "S1", joint, "gamboa", "sobol_S1"),
                    ("sobol", "ST", joint, "gamboa", "sobol_ST"), ("sobol", "ST", "norm", "gamboa", "sobol_ST_norm"),
                    ("morris", "mu_star", "norm", "mean", "morris"), ("efast", "ST", joint, "gamboa", "efast_ST"),
                    ("delta", "delta", "norm", "mean", "delta")]
            for args in spec:
                rows += _gsa_scores(gsa, model, *args)
    df = pd.DataFrame(rows, columns=["model", "method", "source", "score", "conf"])
    # NaN scores of a fixed source are 0 by definition; keep genuine NaNs (failed poses)
    return df


def rankings(scores: pd.DataFrame, groups: dict) -> pd.DataFrame:
    """ranking.csv: model, method, source, group, score, conf, rank, rank_in_group, tied, resolved,
    rank_best, rank_worst.

    ``rank`` is over all sources (1 = most important; tied sources share the
    smaller rank, rows of a tie ordered by source name); ``rank_in_group`` is
    the rank among the sources of the same unit group, derived from the *same*
    tie groups (1 + the number of sources of the group in a higher tie group),
    so ``tied`` and ``resolved`` mean the same for both ranks. ``resolved``:
    the source's interval overlaps no source outside its tie group (exact
    zeros are resolved as zero). ``rank_best`` / ``rank_worst``: the rank
    interval the bootstrap half-widths allow.
    """
    ranked = ranking.rank_scores(scores)
    ranked["group"] = ranked["source"].map(groups)
    in_group = np.empty(len(ranked), dtype=np.int64)
    for _, sub in ranked.groupby(["model", "method", "group"], sort=False, dropna=False):
        rk = sub["rank"].to_numpy()
        fin = ~np.isnan(sub["score"].to_numpy(dtype=float))
        in_group[sub.index.to_numpy()] = [1 + int(np.sum(fin & (rk < x))) for x in rk]
    ranked["rank_in_group"] = in_group
    cols = ["model", "method", "source", "group", "score", "conf", "rank", "rank_in_group", "tied", "resolved",
            "rank_best", "rank_worst"]
    return ranked[cols]


def vital_sets(ranked: pd.DataFrame, claimed, groups: dict, share: float = VITAL_SHARE) -> pd.DataFrame:
    """vital_sets.csv: every method's own vital set, one row per (model, method, source).

    G/VG: top ``k_g`` per unit group; every other method: the smallest set
    holding ``share`` of its total score, across all sources. Columns of
    :func:`kinsens.compare.ranking.vital_members`.
    """
    base = ranked[["model", "method", "source", "score", "conf"]]
    return ranking.vital_members(base, list(claimed), groups, share=share, grouped=unit_group_method)


def vital_verdict(ranked: pd.DataFrame, claimed, groups: dict, share: float = VITAL_SHARE,
                  members: pd.DataFrame | None = None) -> pd.DataFrame:
    """verdict.csv: for each (model, method), which claimed vital sources it confirms.

    One vocabulary: every claimed source is ``confirmed``, ``refuted`` or
    ``unresolved``; every other source in the method's vital set is ``added``
    (or ``unresolved``). ``rule`` says how the vital set was chosen
    (``unit_group_top_k`` for G/VG, ``share`` otherwise) and ``vital_share``
    the share it must hold (NaN for the unit-group rule).
    """
    if members is None:
        members = vital_sets(ranked, claimed, groups, share)
    out = ranking.verdict_from_members(members, list(claimed))
    out.insert(3, "vital_share", np.where(out["rule"] == ranking.RULE_SHARE, float(share), np.nan))
    return out


def design_statements(design: pd.DataFrame) -> list[str]:
    """Plain sentences on what the precision-design scenarios say, per model and evaluation."""
    out = []
    for (model, ev), sub in design.groupby(["model", "evaluation"], sort=False):
        s = sub.set_index("scenario")
        v, nv = s.loc["vital_reduced", "improvement_pct"], s.loc["nonvital_reduced", "improvement_pct"]
        base = s.loc["baseline", "mean_error_mm"]
        if v > nv:
            what = "reducing the claimed vital set helps more than reducing all the others"
        else:
            what = "reducing the *other* sources helps more than reducing the claimed vital set"
        out.append(f"{model}, {ev}: baseline {base:.3f} mm; vital reduced {v:+.1f} %, others reduced {nv:+.1f} % "
                   f"(improvement) — {what}.")
    return out


def design_review(mc_results: dict, spec_mm: float, conf: float = 0.95) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Design review against an accuracy requirement on the error norm.

    Parameters
    ----------
    mc_results : {model: MCResult} of the workspace Monte-Carlo runs
    spec_mm : float
        Requirement on the error norm, mm.
    conf : float
        Confidence of the Clopper-Pearson interval ``[yield_lo, yield_hi]`` of
        the yield at each pose, from the ``n_machines`` independent machines.

    Returns
    -------
    review : DataFrame
        One row per model and pose: p_meet (probability that a sampled
        machine meets the spec at that pose), p95_mm, and ``worst`` (True at
        the worst pose: :data:`kinsens.compare.worst.WORST_POSE_RULE`, the one
        definition used by every figure and text).
    contributors : DataFrame
        At the worst pose of each model: every source's Sobol S1/ST of the
        error norm (with half-widths) and its linearised contribution
        (joint components).
    """
    rows, contrib = [], []
    for model, res in mc_results.items():
        e = res.errors_frame()
        worst = worst_index(e["p95_mm"].to_numpy(dtype=float), e["p_meet_spec"].to_numpy(dtype=float),
                            e["pose"].to_numpy())
        coords = [c for c, _ in res.task_columns]
        n_base = res.per_pose["n_base"]
        lo, hi = clopper_pearson(res.per_pose["n_meet_base"], n_base, conf)
        for i, r in e.iterrows():
            rows.append({"model": model, "pose": r["pose"], **{c: r[c] for c in coords}, "spec_mm": spec_mm,
                         "p_meet": r["p_meet_spec"], "yield_lo": lo[i], "yield_hi": hi[i],
                         "n_machines": int(n_base[i]), "p95_mm": r["p95_mm"], "mean_mm": r["mean_mm"],
                         "worst": i == worst})
        pp = res.per_pose
        k_norm = list(res.outputs).index("norm")
        comps = res.position_rows  # the position error: the spec is in mm
        part = pp["linear_S1"][worst][comps] * pp["linear_variance"][worst][comps][:, None]
        lin = part.sum(axis=0) / part.sum()
        for j, src in enumerate(res.sources):
            row = {"model": model, "pose": res.labels[worst], "source": src, "group": res.groups[j],
                   "linear": lin[j], "p_meet_all_poses": res.all_meet_fraction}
            if "sobol_S1" in pp:
                for idx in ("S1", "ST"):
                    row[f"sobol_{idx}_norm"] = pp[f"sobol_{idx}"][worst, k_norm, j]
                    row[f"sobol_{idx}_norm_conf"] = pp[f"sobol_{idx}_conf"][worst, k_norm, j]
            contrib.append(row)
    return pd.DataFrame(rows), pd.DataFrame(contrib)
