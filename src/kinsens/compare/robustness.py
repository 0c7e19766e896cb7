"""Is the conclusion robust? The report's headline conclusions over a set of plausible geometries.

The flagship geometry is inferred (docs/theory.md §3), so a conclusion drawn at
it is worth as much as its survival at the geometries that are just as
plausible. The ``robustness`` stage of the pipeline (docs/robustness.md) reruns
the deterministic and the Monte-Carlo stages on rebuilt mechanisms; this module
holds what is not a stage:

* :func:`sample_geometries` — the neighbourhood of the nominal geometry;
* :data:`CONCLUSIONS` — the headline conclusions, each with an ID, a statement
  and a check on a study's frames (:func:`outcomes`);
* :func:`fig14_numbers`, :func:`reproduces_fig14` — the paper's Fig. 14 filter;
* :func:`clopper_pearson`, :func:`summary` — how often each conclusion holds.

An outcome is ``yes``, ``no`` or ``n/a`` (the study lacks what the conclusion
is about, e.g. no chain-sum model, or the geometry failed).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from kinsens.compare.findings import PAPER_FIG14, zero_columns

__all__ = ["CONCLUSIONS", "Conclusion", "clopper_pearson", "fig14_numbers", "outcomes", "reference",
           "reproduces_fig14", "sample_geometries", "summary"]

PAPER_MODEL = "chain-sum"
EXACT = "closed-loop"
#: the paper's own index, best first (as in compare.decision)
PAPER_METHODS = ("G_z", "G_norm")
#: the Monte-Carlo verdict of the robustness stage: total Sobol index of the exact error (joint target)
MC_METHOD = "sobol_ST"


def sample_geometries(nominal: dict, ranges: dict, n: int, rng: np.random.Generator) -> list[dict]:
    """``n`` geometries, each parameter drawn uniformly and independently in its range.

    ``ranges``: {key: (lo, hi)}, one per varied parameter (keys in the order of
    ``nominal``); the others keep their nominal value. Draws are made one
    geometry at a time, parameters in a fixed order, so that the first ``n``
    geometries do not depend on how many are drawn after them.
    """
    keys = [k for k in nominal if k in ranges]
    out = []
    for _ in range(n):
        u = rng.random(len(keys))
        geo = dict(nominal)
        for k, x in zip(keys, u):
            lo, hi = ranges[k]
            geo[k] = float(lo + (hi - lo) * x)
        out.append(geo)
    return out


def fig14_numbers(frames: dict) -> tuple[float, float, float] | None:
    """(baseline mm, vital reduced %, others reduced %) of the chain-sum deterministic design, or None."""
    d = frames.get("precision_design")
    if d is None:
        return None
    sub = d[(d["model"] == PAPER_MODEL) & (d["evaluation"] == "deterministic")].set_index("scenario")
    if not {"baseline", "vital_reduced", "nonvital_reduced"} <= set(sub.index):
        return None
    return (float(sub.loc["baseline", "mean_error_mm"]), float(sub.loc["vital_reduced", "improvement_pct"]),
            float(sub.loc["nonvital_reduced", "improvement_pct"]))


def reproduces_fig14(numbers, tolerance: float) -> bool:
    """Each of the three numbers within ``tolerance`` (relative) of the paper's published one."""
    paper = (PAPER_FIG14["baseline_mm"], PAPER_FIG14["vital_reduced_pct"], PAPER_FIG14["nonvital_reduced_pct"])
    return all(abs(a / p - 1.0) <= tolerance for a, p in zip(numbers, paper))


def _design(frames, model, evaluation):
    d = frames.get("precision_design")
    if d is None:
        return None
    sub = d[(d["model"] == model) & (d["evaluation"] == evaluation)].set_index("scenario")
    if not {"vital_reduced", "nonvital_reduced"} <= set(sub.index):
        return None
    return float(sub.loc["vital_reduced", "improvement_pct"]), float(sub.loc["nonvital_reduced", "improvement_pct"])


def _verdict(frames, model, method):
    v = frames.get("verdict")
    if v is None:
        return None
    sub = v[(v["model"] == model) & (v["method"] == method)]
    return sub.iloc[0] if len(sub) else None


def vital_set(frames, model: str, method: str) -> list[str] | None:
    """The sources in ``method``'s vital set on ``model`` (vital_sets.csv), in its order; None if absent."""
    vs = frames.get("vital_sets")
    if vs is None:
        return None
    sub = vs[(vs["model"] == model) & (vs["method"] == method)]
    if not len(sub):
        return None
    return list(sub.loc[sub["in_set"].astype(bool), "source"])


def reference(frames: dict) -> dict:
    """What the "as at the nominal geometry" conclusions compare with: read from the study's own frames."""
    verdict = frames.get("verdict")
    have = set() if verdict is None else set(verdict.loc[verdict["model"] == PAPER_MODEL, "method"])
    ind = frames.get("indices")
    return {"exact_set": vital_set(frames, EXACT, MC_METHOD),
            "paper_method": next((m for m in PAPER_METHODS if m in have), None),
            "zero": None if ind is None else zero_columns(ind).get(EXACT, [])}


def _yn(b) -> str:
    return "n/a" if b is None else "yes" if b else "no"


def _names(names) -> str:
    names = list(names or [])
    return "none" if not names else names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


@dataclass(frozen=True)
class Conclusion:
    """A headline conclusion: ``statement(ref, claimed)`` words it, ``check(frames, ref, ctx)`` -> True/False/None."""

    id: str
    statement: Callable
    check: Callable


def _c_fig14(frames, ref, ctx):
    tol, nums = ctx.get("fig14_tolerance"), fig14_numbers(frames)
    return None if tol is None or nums is None else reproduces_fig14(nums, tol)


def _c_paper_confirms(frames, ref, ctx):
    row = _verdict(frames, PAPER_MODEL, ref["paper_method"]) if ref["paper_method"] else None
    return None if row is None else row["status"] == "confirmed"


def _c_det_vital_wins(frames, ref, ctx):
    d = _design(frames, PAPER_MODEL, "deterministic")
    return None if d is None else d[0] > d[1]


def _c_exact_set(frames, ref, ctx):
    got = vital_set(frames, EXACT, MC_METHOD)
    return None if got is None or ref["exact_set"] is None else set(got) == set(ref["exact_set"])


def _c_refuted(frames, ref, ctx):
    row = _verdict(frames, EXACT, MC_METHOD)
    return None if row is None else row["status"] == "refuted"


def _c_mc_others_win(frames, ref, ctx):
    d = _design(frames, EXACT, "monte-carlo")
    return None if d is None else d[1] > d[0]


def _c_zero(frames, ref, ctx):
    ind = frames.get("indices")
    if ind is None or EXACT not in set(ind["model"]):
        return None
    return set(zero_columns(ind).get(EXACT, [])) == set(ref["zero"] or [])


#: the headline conclusions, in the order of the report's answer (docs/robustness.md)
CONCLUSIONS = (
    Conclusion("fig14-reproduced", lambda ref, claimed, tol: (
        f"The paper's model (chain-sum, deterministic, every source at +t) reproduces the paper's Fig. 14 "
        f"({PAPER_FIG14['baseline_mm']:g} mm, {PAPER_FIG14['vital_reduced_pct']:g} % and "
        f"{PAPER_FIG14['nonvital_reduced_pct']:g} % lower) to within ±{100 * tol:g} % of each number."
        if tol is not None else "The paper's Fig. 14 is reproduced (not checked: no fig14_tolerance)."), _c_fig14),
    Conclusion("paper-index-confirms-claim", lambda ref, claimed, tol: (
        f"On the paper's chain-sum model the paper's index {ref['paper_method'] or 'G'} confirms every claimed "
        f"vital source ({_names(claimed)})."), _c_paper_confirms),
    Conclusion("deterministic-claim-reduction-wins", lambda ref, claimed, tol: (
        "On the chain-sum model the deterministic precision design (every source at +t) lowers the mean error "
        "more by reducing the claimed vital set than by reducing all the other sources (the paper's Fig. 14 "
        "conclusion)."), _c_det_vital_wins),
    Conclusion("closed-loop-vital-set-unchanged", lambda ref, claimed, tol: (
        f"On the exact machine (closed-loop model) the vital set by the total Sobol index (ST) is the nominal "
        f"geometry's: {_names(ref['exact_set'])}."), _c_exact_set),
    Conclusion("claimed-set-refuted-closed-loop", lambda ref, claimed, tol: (
        f"On the exact machine (closed-loop model) the total Sobol index (ST) refutes every claimed vital source "
        f"({_names(claimed)})."), _c_refuted),
    Conclusion("closed-loop-others-reduction-wins", lambda ref, claimed, tol: (
        "On the closed-loop model the Monte-Carlo precision design lowers the mean error more by reducing all the "
        "sources outside the claimed vital set than by reducing the claimed set."), _c_mc_others_win),
    Conclusion("closed-loop-zero-columns", lambda ref, claimed, tol: (
        f"On the closed-loop model exactly the nominal geometry's sources have zero columns (cannot move the "
        f"end-effector): {_names(ref['zero'])}."), _c_zero),
)


def outcomes(frames: dict, ref: dict, fig14_tolerance: float | None) -> dict[str, str]:
    """{conclusion id: yes | no | n/a} on one study's frames."""
    ctx = {"fig14_tolerance": fig14_tolerance}
    return {c.id: _yn(c.check(frames, ref, ctx)) for c in CONCLUSIONS}


def clopper_pearson(k: int, n: int, conf: float) -> tuple[float, float]:
    """The exact (Clopper–Pearson) two-sided interval of a binomial share k/n at level ``conf``; NaN for n = 0."""
    from scipy.stats import beta

    if n == 0:
        return float("nan"), float("nan")
    a = 1.0 - conf
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


SUMMARY_COLUMNS = ["conclusion", "statement", "nominal", "set", "geometries", "holds", "share", "share_low",
                   "share_high"]


def summary(rows: pd.DataFrame, nominal: dict, ref: dict, claimed, fig14_tolerance, conf: float) -> pd.DataFrame:
    """robustness_summary.csv: per conclusion and set of geometries, how often it holds.

    ``rows``: robustness.csv (one row per geometry, a ``holds_<id>`` column per
    conclusion); ``nominal``: the study's own outcomes at its full settings.
    Sets: ``neighbourhood`` (every sampled geometry that ran) and ``fig14``
    (every geometry that ran and reproduces Fig. 14, from either draw), when
    the study has a fig14_tolerance. ``geometries`` counts the geometries
    where the conclusion applies (outcome yes or no).
    """
    ran = rows[(rows["kind"] != "nominal") & (rows["status"] == "ok")]
    sets = [("neighbourhood", ran[ran["kind"] == "sampled"])]
    if fig14_tolerance is not None:
        sets.append(("fig14", ran[ran["reproduces_fig14"] == "yes"]))
    out = []
    for c in CONCLUSIONS:
        for name, sub in sets:
            col = sub[f"holds_{c.id}"]
            n, k = int(col.isin(["yes", "no"]).sum()), int((col == "yes").sum())
            lo, hi = clopper_pearson(k, n, conf)
            out.append({"conclusion": c.id, "statement": c.statement(ref, claimed, fig14_tolerance),
                        "nominal": nominal[c.id], "set": name, "geometries": n, "holds": k,
                        "share": k / n if n else float("nan"), "share_low": lo, "share_high": hi})
    return pd.DataFrame(out, columns=SUMMARY_COLUMNS)
