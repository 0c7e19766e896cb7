"""Rank error sources by importance and compare the rankings.

Every sensitivity method (|G|, VG, linear variance contribution, Sobol S1/ST,
Morris mu*, eFAST, delta, ...) gives one score per error source and model.
This module turns a tidy frame of such scores into ranks, compares rankings
across methods and models, and checks a claimed set of "vital" sources against
each ranking.

The input of every function is a tidy frame with one row per
``(model, method, source)`` and the columns

``model``, ``method``, ``source``
    Labels. ``(model, method, source)`` must be unique.
``score``
    Importance, higher = more important. NaN means "not available".
``conf`` (optional)
    Half-width of a confidence interval of ``score``. NaN or absent means the
    score is exact (half-width 0).

Conventions shared by all functions
-----------------------------------
Ties
    Two scores of one ``(model, method)`` are tied when they differ by at most
    ``tol = RTOL * max|score| + ATOL`` (``max`` over the finite scores of that
    ``(model, method)``). Tie groups are formed by single linkage along the
    sorted scores: a chain of scores, each within ``tol`` of the next, is one
    tie group. ``RTOL`` is one part per million of the largest score: far below
    any bootstrap resolution, so mirrored sources of a symmetric machine whose
    Monte-Carlo estimates differ in the 8th digit are tied. The tie groups are
    formed once per ``(model, method)``, over all its sources; ranks within a
    unit group are derived from the same tie groups (never re-formed with
    another tolerance). Within a tie group, rows are ordered by source name.
Resolved
    A source is resolved when its interval ``[score - conf, score + conf]``
    overlaps the interval of no source outside its own tie group: its place in
    the ranking is then statistically determined (tied sources share one
    place). Deterministic scores (no ``conf``) are therefore always resolved;
    sources that are exactly zero (with a zero or absent ``conf``) are resolved
    as zero (they share the last place).
NaN scores
    Ranked after every finite score (they share the last rank), never
    ``resolved`` and never part of a top-k set. They are left out of the rank
    correlations.
Ordering
    ``(model, method)`` combinations appear in the order of their first row in
    the input.
Recomputation
    :func:`top_k`, :func:`agreement` and :func:`verdict` only use the columns
    ``model``, ``method``, ``source``, ``score`` and ``conf``; ranks are
    recomputed. They therefore accept either the output of
    :func:`rank_scores` or the raw scores frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import combinations

import numpy as np
import pandas as pd

from kinsens._validation import check_int
from kinsens._validation import where as _where

__all__ = [
    "RTOL",
    "ATOL",
    "rank_correlation",
    "rank_scores",
    "top_k",
    "jaccard",
    "topk_jaccard",
    "agreement",
    "verdict",
    "vital_members",
    "share_set",
    "overlapping",
    "verdict_from_members",
    "auto_vital",
    "VERDICT_WORDS",
]

#: Relative tie tolerance (times the largest ``|score|`` of the ranking): one part per million.
RTOL = 1e-6
#: Absolute tie tolerance.
ATOL = 1e-15

_KEYS = ["model", "method"]
_REQUIRED = ["model", "method", "source", "score"]
_RANKED = ["model", "method", "source", "score", "conf", "rank", "rank_avg", "tied", "resolved",
           "rank_best", "rank_worst"]
_AGREEMENT = [
    "model_a", "method_a", "model_b", "method_b",
    "kendall_tau", "spearman_rho", "k", "topk_jaccard", "n_top_a", "n_top_b",
]
_VERDICT = [
    "model", "method", "rule", "confirmed", "refuted", "unresolved", "added",
    "n_confirmed", "n_refuted", "n_unresolved", "n_added", "k", "n_vital", "status",
]
_MEMBERS = ["model", "method", "rule", "source", "group", "score", "conf", "share", "cum_share", "in_set",
            "membership", "claimed", "verdict"]
#: the one vocabulary of the verdict (per source): claimed sources are confirmed, refuted or unresolved;
#: sources the method puts in its vital set without being claimed are added (or unresolved).
VERDICT_WORDS = ("confirmed", "refuted", "unresolved", "added")
#: rule names of verdict.csv / vital_sets.csv
RULE_SHARE = "share"
RULE_TOP_K = "top_k"
RULE_GROUP = "unit_group_top_k"


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
def _check_frame(frame, name: str, owner: str) -> pd.DataFrame:
    """Validate a tidy scores frame; return a clean copy (float score/conf)."""
    if not isinstance(frame, pd.DataFrame):
        raise TypeError(
            f"{_where(name, owner)} must be a pandas DataFrame. "
            f"Got {type(frame).__name__} instead."
        )
    missing = [c for c in _REQUIRED if c not in frame.columns]
    if missing:
        raise ValueError(
            f"{_where(name, owner)} is missing the column(s) {missing}. "
            f"Columns present: {list(frame.columns)}."
        )
    if len(frame) == 0:
        raise ValueError(f"{_where(name, owner)} must have at least one row. Got an empty frame instead.")
    out = frame.reset_index(drop=True).copy()
    for col in ("model", "method", "source"):
        if out[col].isna().any():
            rows = list(np.flatnonzero(out[col].isna().to_numpy())[:5])
            raise ValueError(
                f"{_where(name, owner)} has missing values in column '{col}' (rows {rows})."
            )
    for col in ("score", "conf"):
        if col not in out.columns:
            continue
        if out[col].dtype == bool:
            raise ValueError(f"{_where(name, owner)} column '{col}' must be numeric. Got bool instead.")
        try:
            out[col] = pd.to_numeric(out[col], errors="raise").astype(float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"{_where(name, owner)} column '{col}' must be numeric. "
                f"Got dtype {frame[col].dtype} instead ({exc})."
            ) from None
    if np.isinf(out["score"].to_numpy()).any():
        bad = out.loc[np.isinf(out["score"].to_numpy()), "source"].tolist()
        raise ValueError(
            f"{_where(name, owner)} column 'score' must be finite or NaN. "
            f"Got infinite scores for {bad} instead."
        )
    if "conf" not in out.columns:
        out["conf"] = np.nan
    neg = out["conf"].to_numpy() < 0
    if neg.any():
        bad = out.loc[neg, "source"].tolist()
        raise ValueError(
            f"{_where(name, owner)} column 'conf' must be >= 0 or NaN. "
            f"Got negative half-widths for {bad} instead."
        )
    dup = out.duplicated(subset=["model", "method", "source"], keep=False)
    if dup.any():
        shown = sorted({tuple(r) for r in out.loc[dup, ["model", "method", "source"]].itertuples(index=False)}, key=str)
        raise ValueError(
            f"{_where(name, owner)} must have one row per (model, method, source). "
            f"Got duplicates {shown[:5]} instead."
        )
    return out


def _check_k(k, n: int, owner: str, minimum: int = 1) -> int:
    k = check_int(k, "k", owner, minimum=minimum)
    if k > n:
        raise ValueError(
            f"{_where('k', owner)} must be an int in [{minimum}, {n}] "
            f"(the number of sources). Got {k!r} instead."
        )
    return k


def _combos(frame: pd.DataFrame) -> list[tuple]:
    """(model, method) combinations in order of first appearance."""
    seen: dict[tuple, None] = {}
    for key in zip(frame["model"], frame["method"]):
        seen.setdefault(key, None)
    return list(seen)


def _split(frame: pd.DataFrame) -> list[tuple[tuple, pd.DataFrame]]:
    keys = list(zip(frame["model"], frame["method"]))
    pos: dict[tuple, list[int]] = {}
    for i, key in enumerate(keys):
        pos.setdefault(key, []).append(i)
    return [(key, frame.iloc[idx].reset_index(drop=True)) for key, idx in pos.items()]


def _sorted_names(names) -> list:
    return sorted(names, key=str)


# --------------------------------------------------------------------------
# core array helpers
# --------------------------------------------------------------------------
def _tolerance(score: np.ndarray) -> float:
    finite = score[np.isfinite(score)]
    scale = float(np.max(np.abs(finite))) if finite.size else 0.0
    return RTOL * scale + ATOL


def _overlaps(score: np.ndarray, conf: np.ndarray, tol: float) -> np.ndarray:
    """Boolean matrix: interval i overlaps interval j (i != j, NaN -> False)."""
    half = np.where(np.isnan(conf), 0.0, conf)
    lo = score - half
    hi = score + half
    ov = (lo[:, None] <= hi[None, :] + tol) & (lo[None, :] <= hi[:, None] + tol)
    np.fill_diagonal(ov, False)
    return ov


def _name_keys(names, n: int) -> np.ndarray:
    if names is None:
        return np.array([f"{i:09d}" for i in range(n)], dtype=object)
    return np.asarray([str(x) for x in names], dtype=object)


def _rank_arrays(score: np.ndarray, conf: np.ndarray, names=None) -> dict[str, np.ndarray]:
    """Ranks of one ranking (1 = highest score). See module docstring.

    ``names`` (optional) orders tied scores deterministically by name.
    """
    n = score.size
    finite = ~np.isnan(score)
    tol = _tolerance(score)
    keys = _name_keys(names, n)
    idx = np.flatnonzero(finite)
    order = idx[np.lexsort((keys[idx], -score[idx]))]
    m = order.size
    rank = np.empty(n, dtype=np.int64)
    rank_avg = np.empty(n, dtype=float)
    tied = np.zeros(n, dtype=bool)
    tie_id = np.full(n, -1, dtype=np.int64)
    pos = 0
    while pos < m:
        end = pos + 1
        while end < m and score[order[end - 1]] - score[order[end]] <= tol:
            end += 1
        members = order[pos:end]
        rank[members] = pos + 1
        rank_avg[members] = (pos + 1 + end) / 2.0
        tied[members] = end - pos > 1
        tie_id[members] = pos
        pos = end
    nan_idx = np.flatnonzero(~finite)
    if nan_idx.size:
        rank[nan_idx] = m + 1
        rank_avg[nan_idx] = (m + 1 + n) / 2.0
        tied[nan_idx] = nan_idx.size > 1
    ov = _overlaps(score, conf, tol)
    same_tie = (tie_id[:, None] == tie_id[None, :]) & finite[:, None] & finite[None, :]
    outside = ov & ~same_tie
    resolved = finite & ~outside.any(axis=1)
    # rank interval: best and worst rank the source can take given the intervals
    half = np.where(np.isnan(conf), 0.0, conf)
    lo, hi = score - half, score + half
    fin_j = finite[None, :] & ~np.eye(n, dtype=bool)
    surely_above = fin_j & (lo[None, :] > hi[:, None] + tol) & ~same_tie
    maybe_above = fin_j & ((hi[None, :] + tol >= lo[:, None]) | same_tie)
    rank_best = np.where(finite, 1 + surely_above.sum(axis=1), rank)
    rank_worst = np.where(finite, 1 + maybe_above.sum(axis=1), rank)
    # rows by rank, tie mates by name: scores tied within tol but not bit-equal (e.g. computed on another
    # CPU's SIMD path) must not reorder the rows
    order = order[np.lexsort((keys[order], rank[order]))]
    order_all = np.concatenate([order, nan_idx[np.argsort(keys[nan_idx], kind="stable")]])
    return {"rank": rank, "rank_avg": rank_avg, "tied": tied, "resolved": resolved,
            "overlap": ov, "tol": tol, "tie_id": tie_id, "order": order_all,
            "rank_best": rank_best.astype(np.int64), "rank_worst": rank_worst.astype(np.int64),
            "lo": lo, "hi": hi}


def _top_mask(score: np.ndarray, rank: np.ndarray, k: int) -> np.ndarray:
    return ~np.isnan(score) & (rank <= k)


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------
def rank_scores(scores: pd.DataFrame) -> pd.DataFrame:
    """Rank the sources of every ``(model, method)`` by decreasing score.

    Parameters
    ----------
    scores : pandas.DataFrame
        Tidy frame with columns ``model``, ``method``, ``source``, ``score``
        and optionally ``conf`` (half-width of a confidence interval; NaN or
        absent = exact score). ``(model, method, source)`` must be unique;
        scores must be finite or NaN; ``conf`` must be >= 0 or NaN.

    Returns
    -------
    pandas.DataFrame
        Columns ``model, method, source, score, conf, rank, rank_avg, tied,
        resolved, rank_best, rank_worst``, followed by any extra input columns. Rows are grouped by
        ``(model, method)`` in order of first appearance and sorted by rank
        (tied rows by source name).

        ``rank`` (int)
            1 = most important. Tied sources share the smallest rank of their
            tie group (``method='min'``), so ranks ``1, 2, 2, 4`` are possible.
        ``rank_avg`` (float)
            Average rank of the tie group (``method='average'``), for rank
            statistics. Without tolerance ties it equals
            ``scipy.stats.rankdata(-score)``.
        ``tied`` (bool)
            The source's score equals another source's score within
            ``tol = RTOL * max|score| + ATOL`` (see module docstring).
        ``resolved`` (bool)
            The source's interval ``[score - conf, score + conf]`` (``conf``
            NaN -> 0) overlaps the interval of no source outside its tie
            group: its place (shared with its tie mates) is statistically
            determined. Deterministic methods (no ``conf``) are always
            resolved; exactly-zero sources are resolved as zero.
        ``rank_best``, ``rank_worst`` (int)
            The rank interval the half-widths allow: 1 + the number of sources
            surely above (their lower end above this upper end, tie mates
            excluded), and 1 + the number of sources possibly above (their
            upper end reaching this lower end, tie mates included).

    Notes
    -----
    NaN scores are ranked after all finite scores and share the rank
    ``n_finite + 1`` (``rank_avg`` is the average of the last positions); they
    are ``tied`` when there are several of them and never ``resolved``.

    Examples
    --------
    >>> import pandas as pd
    >>> df = pd.DataFrame({"model": "m", "method": "G", "source": ["a", "b", "c"],
    ...                    "score": [1.0, 3.0, 3.0]})
    >>> rank_scores(df)[["source", "rank", "rank_avg", "tied"]].values.tolist()
    [['b', 1, 1.5, True], ['c', 1, 1.5, True], ['a', 3, 3.0, False]]
    """
    frame = _check_frame(scores, "scores", "rank_scores")
    extras = [c for c in frame.columns if c not in _RANKED]
    parts = []
    for _, sub in _split(frame):
        score = sub["score"].to_numpy(dtype=float)
        conf = sub["conf"].to_numpy(dtype=float)
        r = _rank_arrays(score, conf, sub["source"].to_numpy())
        sub = sub.copy()
        for col in ("rank", "rank_avg", "tied", "resolved", "rank_best", "rank_worst"):
            sub[col] = r[col]
        parts.append(sub.iloc[r["order"]])
    out = pd.concat(parts, ignore_index=True)
    return out[_RANKED + extras]


def _one_ranking(frame: pd.DataFrame, name: str, owner: str) -> pd.DataFrame:
    frame = _check_frame(frame, name, owner)
    combos = _combos(frame)
    if len(combos) != 1:
        raise ValueError(
            f"{_where(name, owner)} must hold a single (model, method) ranking. "
            f"Got {len(combos)} instead: {combos}."
        )
    return frame


def _top_set(frame: pd.DataFrame, k: int) -> set:
    score = frame["score"].to_numpy(dtype=float)
    r = _rank_arrays(score, frame["conf"].to_numpy(dtype=float))
    return set(frame["source"].to_numpy()[_top_mask(score, r["rank"], k)].tolist())


def top_k(ranked_one_method: pd.DataFrame, k: int) -> set[str]:
    """Top-``k`` sources of one ``(model, method)`` ranking.

    Parameters
    ----------
    ranked_one_method : pandas.DataFrame
        Scores (or :func:`rank_scores` output) of exactly one
        ``(model, method)``.
    k : int
        ``1 <= k <=`` number of sources.

    Returns
    -------
    set of str
        Sources with ``rank <= k`` (``method='min'`` ranks). Sources tied at
        the k-th place are all included, so the set **can be larger than k**.
        NaN scores are never included, so the set can be smaller than ``k``
        when fewer than ``k`` scores are finite.
    """
    frame = _one_ranking(ranked_one_method, "ranked_one_method", "top_k")
    k = _check_k(k, len(frame), "top_k")
    return _top_set(frame, k)


def jaccard(a, b) -> float:
    """Jaccard index ``|a & b| / |a | b|`` of two sets (NaN if both are empty)."""
    a, b = set(a), set(b)
    union = a | b
    if not union:
        return float("nan")
    return len(a & b) / len(union)


def topk_jaccard(ranked_a: pd.DataFrame, ranked_b: pd.DataFrame, k: int) -> float:
    """Jaccard index of the top-``k`` sets of two single rankings.

    Parameters
    ----------
    ranked_a, ranked_b : pandas.DataFrame
        Scores of one ``(model, method)`` each.
    k : int
        ``1 <= k <= min`` of the two numbers of sources.

    Returns
    -------
    float
        ``|top_a & top_b| / |top_a | top_b|`` with the tie-inclusive sets of
        :func:`top_k`.
    """
    a = _one_ranking(ranked_a, "ranked_a", "topk_jaccard")
    b = _one_ranking(ranked_b, "ranked_b", "topk_jaccard")
    k = _check_k(k, min(len(a), len(b)), "topk_jaccard")
    return jaccard(_top_set(a, k), _top_set(b, k))


def _average_ranks(a: np.ndarray) -> np.ndarray:
    """``scipy.stats.rankdata(a, method="average")``, the same operations."""
    order = np.argsort(a, kind="mergesort")
    inv = np.empty(a.size, dtype=np.intp)
    inv[order] = np.arange(a.size, dtype=np.intp)
    s = a[order]
    obs = np.r_[True, s[1:] != s[:-1]]
    dense = obs.cumsum()[inv]
    count = np.r_[np.nonzero(obs)[0], len(obs)]
    return 0.5 * (count[dense] + count[dense - 1] + 1)


def rank_correlation(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Kendall tau-b and Spearman rho, NaN (silently) if undefined.

    Equal to ``scipy.stats.kendalltau(x, y)`` and ``scipy.stats.spearmanr(x,
    y)`` (tested): tau-b from the same integer pair counts and the same final
    division, rho as the correlation of the average ranks; counted over all
    pairs directly (the rankings have a few dozen sources), ~100× faster than
    the scipy calls, which the agreement table makes hundreds of times.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = ~np.isnan(x) & ~np.isnan(y)
    x, y = x[ok], y[ok]
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan"), float("nan")
    i, j = np.triu_indices(x.size, 1)
    sx, sy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
    tot = int(i.size)
    xtie, ytie = int((sx == 0).sum()), int((sy == 0).sum())
    con_minus_dis = int((sx * sy).sum())
    tau = float(np.minimum(1.0, max(-1.0, con_minus_dis / np.sqrt(tot - xtie) / np.sqrt(tot - ytie))))
    rho = float(np.corrcoef(np.column_stack([_average_ranks(x), _average_ranks(y)]), rowvar=False)[1, 0])
    return tau, rho


def agreement(ranked: pd.DataFrame, k: int) -> pd.DataFrame:
    """Pairwise agreement of all ``(model, method)`` rankings.

    Parameters
    ----------
    ranked : pandas.DataFrame
        Scores or :func:`rank_scores` output with several ``(model, method)``
        combinations. Every combination must rank the same set of sources.
    k : int
        Size of the top sets for the Jaccard index, ``1 <= k <=`` number of
        sources.

    Returns
    -------
    pandas.DataFrame
        One row per unordered pair ``(a, b)`` of combinations, ``a`` before
        ``b`` in order of first appearance (this covers same model/different
        method, different model/same method and different both). Columns:

        ``model_a, method_a, model_b, method_b``
            The pair.
        ``kendall_tau``
            ``scipy.stats.kendalltau`` (tau-b, tie-corrected) of the two
            rankings aligned by source.
        ``spearman_rho``
            ``scipy.stats.spearmanr`` of the same.
        ``k``, ``topk_jaccard``
            ``|top_a & top_b| / |top_a | top_b|`` of the top-``k`` sets of
            :func:`top_k`. Ties at the k-th place put all tied sources in the
            set, so a set can be larger than ``k``.
        ``n_top_a``, ``n_top_b``
            Sizes of the two top sets.

    Notes
    -----
    The correlations are computed on the tie-aware average ranks
    (``rank_avg``), so scores equal within the tie tolerance count as ties;
    for exactly tied or distinct scores this equals the correlation of the
    raw scores. Sources with a NaN score in either ranking are left out. If
    either ranking is constant (or fewer than two sources remain), tau and rho
    are NaN; no warning is emitted.
    """
    frame = _check_frame(ranked, "ranked", "agreement")
    groups = _split(frame)
    ref_key, ref = groups[0]
    ref_sources = list(ref["source"])
    ref_set = set(ref_sources)
    for key, sub in groups[1:]:
        s = set(sub["source"])
        if s != ref_set:
            raise ValueError(
                f"{_where('ranked', 'agreement')} must rank the same sources in every "
                f"(model, method). {key} lacks {_sorted_names(ref_set - s)} and has "
                f"extra {_sorted_names(s - ref_set)} compared with {ref_key}."
            )
    k = _check_k(k, len(ref_sources), "agreement")

    info = {}
    for key, sub in groups:
        sub = sub.set_index("source").loc[ref_sources]
        score = sub["score"].to_numpy(dtype=float)
        r = _rank_arrays(score, sub["conf"].to_numpy(dtype=float))
        avg = np.where(np.isnan(score), np.nan, r["rank_avg"])
        top = set(np.asarray(ref_sources, dtype=object)[_top_mask(score, r["rank"], k)].tolist())
        info[key] = (avg, top)

    rows = []
    for (ka, _), (kb, _) in combinations(groups, 2):
        (xa, ta), (xb, tb) = info[ka], info[kb]
        tau, rho = rank_correlation(xa, xb)
        rows.append({
            "model_a": ka[0], "method_a": ka[1], "model_b": kb[0], "method_b": kb[1],
            "kendall_tau": tau, "spearman_rho": rho, "k": k,
            "topk_jaccard": jaccard(ta, tb), "n_top_a": len(ta), "n_top_b": len(tb),
        })
    out = pd.DataFrame(rows, columns=_AGREEMENT)
    return out.astype({"kendall_tau": float, "spearman_rho": float, "topk_jaccard": float,
                       "k": int, "n_top_a": int, "n_top_b": int})


def _check_claimed(claimed, known: list, owner: str) -> list:
    if isinstance(claimed, (str, bytes)) or not isinstance(claimed, (Sequence, set, frozenset, pd.Index, np.ndarray, pd.Series)):
        raise TypeError(
            f"{_where('claimed', owner)} must be a sequence of source names. "
            f"Got {claimed!r} ({type(claimed).__name__}) instead."
        )
    claimed = list(claimed)
    if not claimed:
        raise ValueError(f"{_where('claimed', owner)} must name at least one source. Got [] instead.")
    dup = _sorted_names({c for c in claimed if claimed.count(c) > 1})
    if dup:
        raise ValueError(f"{_where('claimed', owner)} must not repeat sources. Got {dup} more than once.")
    known_set = set(known)
    unknown = [c for c in claimed if c not in known_set]
    if unknown:
        raise ValueError(
            f"{_where('claimed', owner)} names unknown source(s) {unknown}. "
            f"Known sources: {known}."
        )
    return claimed


def _check_groups(groups, sources: list, owner: str) -> dict:
    if not isinstance(groups, (Mapping, pd.Series)):
        raise TypeError(
            f"{_where('groups', owner)} must be a mapping source -> group. "
            f"Got {type(groups).__name__} instead."
        )
    groups = dict(groups.items())
    missing = [s for s in sources if s not in groups]
    if missing:
        raise ValueError(
            f"{_where('groups', owner)} must assign a group to every source. "
            f"Missing: {missing}. Sources: {sources}."
        )
    return groups


def _join(names) -> str:
    return ",".join(str(s) for s in _sorted_names(names))


def _check_share(share, owner: str) -> float:
    if isinstance(share, bool) or not isinstance(share, (int, float, np.integer, np.floating)):
        raise TypeError(f"{_where('share', owner)} must be a number in (0, 1]. Got {share!r} instead.")
    share = float(share)
    if not (0.0 < share <= 1.0):
        raise ValueError(f"{_where('share', owner)} must be in (0, 1]. Got {share!r} instead.")
    return share


def _members_top_k(r: dict, score: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(in_set, sure_in, possible_in) of the top-``k`` rule (tie-inclusive nominal set).

    A source is surely in when even its worst rank (every overlapping source
    above it, tie mates included) is within ``k``; possibly in when its best
    rank is.
    """
    finite = ~np.isnan(score)
    in_set = finite & (r["rank"] <= k)
    sure = finite & (r["rank_worst"] <= k)
    possible = finite & (r["rank_best"] <= k)
    return in_set, sure, possible


def overlapping(values, conf, anchor) -> list:
    """The labels of the Series ``values`` whose interval (± ``conf``, a Series on the same labels; NaN as 0)
    reaches the lower end of ``anchor``'s, ``anchor`` included, in the Series' order: the sources a bootstrap
    cannot tell from ``anchor`` from above."""
    v, c = values.astype(float), conf.astype(float).fillna(0.0)
    return list(v.index[v + c >= v[anchor] - c[anchor]])


def share_set(score, share: float, names=None) -> np.ndarray:
    """The nominal vital set of the share rule (:func:`vital_members`, ``in_set``) of the scores ``score``, as a
    boolean mask: whole groups of tied scores (within the ranking tolerance), by decreasing score, a source in
    while the sources ranked above it hold less than ``share`` of the total (NaN and negative scores count 0)."""
    score = np.asarray(score, dtype=float)
    finite = ~np.isnan(score)
    rank = _rank_arrays(score, np.zeros_like(score), names)["rank"]
    return _share_in(np.where(finite, np.clip(score, 0.0, None), 0.0), rank, finite, share)


def _share_in(s: np.ndarray, rank: np.ndarray, finite: np.ndarray, share: float) -> np.ndarray:
    """The share rule's nominal set: a finite source is in when the scores ``s`` (NaN and negative as 0) of the
    sources ranked above it hold less than ``share`` of the total."""
    total = s.sum()
    eps = 1e-12 * max(total, 1e-300)
    return np.array([bool(finite[i] and total > 0 and s[finite & (rank < rank[i])].sum() < share * total - eps)
                     for i in range(s.size)], dtype=bool)


def _members_share(r: dict, score: np.ndarray, share: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(in_set, sure_in, possible_in) of the share rule.

    The nominal vital set is the smallest run of whole tie groups, by
    decreasing score, whose scores sum to at least ``share`` of the total
    (negative estimates count as 0): a source is in when the sources ranked
    above it hold less than ``share`` of the total. Surely in: still so with
    its score at the lower end of its interval and every source that can be
    above it at the upper end (the others at their lower end); possibly in:
    with its score at the upper end, only the sources that must be above it
    above it (at their lower end), the others below it at their upper end
    (at most its own). A source whose interval reaches no higher than zero is
    never needed.
    """
    n = score.size
    finite = ~np.isnan(score)
    tol = r["tol"]
    s, lo, hi = (np.where(finite, np.clip(x, 0.0, None), 0.0) for x in (score, r["lo"], r["hi"]))
    rank, tie = r["rank"], r["tie_id"]
    in_set = _share_in(s, rank, finite, share)
    sure = np.zeros(n, bool)
    possible = np.zeros(n, bool)
    for i in np.flatnonzero(finite):
        other = finite.copy()
        other[i] = False
        mate = other & (tie == tie[i])
        up = other & ((rank < rank[i]) | (~mate & (r["hi"] + tol >= r["lo"][i])) | (mate & (r["hi"] > r["lo"][i] + tol)))
        a_p = hi[up].sum()
        t_p = a_p + lo[other & ~up].sum() + lo[i]
        sure[i] = t_p > 0 and a_p < share * t_p - 1e-12 * t_p
        must = other & (r["lo"] > r["hi"][i] + tol)
        a_o = lo[must].sum()
        t_o = a_o + np.minimum(hi[other & ~must], hi[i]).sum() + hi[i]  # those below i are at most hi[i]
        possible[i] = t_o > 0 and a_o < share * t_o - 1e-12 * t_o
    sure &= in_set  # surely in implies in the nominal set
    possible |= in_set
    sure &= possible
    return in_set, sure, possible


def vital_members(
    ranked: pd.DataFrame,
    claimed: Sequence[str],
    groups: Mapping[str, str] | None = None,
    *,
    share: float | None = None,
    grouped=None,
) -> pd.DataFrame:
    """Every method's own vital set and the verdict of each source on the claimed set.

    Parameters
    ----------
    ranked : pandas.DataFrame
        Scores or :func:`rank_scores` output.
    claimed : sequence of str
        The claimed vital sources; ``k = len(claimed)``.
    groups : mapping source -> group, optional
        Unit group of every source. Needed by the methods that are compared
        within unit groups (see ``grouped``).
    share : float in (0, 1], optional
        Vital-set rule of the methods compared across all sources: ``None``
        takes the top ``k`` of all sources (tie-inclusive); a float takes the
        smallest set of whole tie groups, by decreasing score, holding at
        least ``share`` of the total score (:func:`_members_share`).
    grouped : callable method -> bool, optional
        Which methods are compared within unit groups: their vital set is the
        union over the groups ``g`` of the top ``k_g`` sources of ``g``, with
        ``k_g`` the number of claimed sources in ``g`` (ranked with the tie
        groups of the whole ranking). Default: every method when ``groups`` is
        given, none otherwise.

    Returns
    -------
    pandas.DataFrame
        One row per ``(model, method, source)``: ``rule`` (``share``,
        ``top_k`` or ``unit_group_top_k``), ``group``, ``score``, ``conf``,
        ``share`` (score / total score, negative estimates as 0), ``cum_share``
        (running sum of ``share`` by decreasing score, ties by name),
        ``in_set`` (in the nominal vital set), ``membership`` (``in``,
        ``out`` or ``unresolved``: the intervals allow both), ``claimed`` and
        ``verdict``: ``confirmed`` / ``refuted`` / ``unresolved`` for a claimed
        source, ``added`` / ``unresolved`` / ``''`` for the others.
    """
    owner = "vital_members"
    frame = _check_frame(ranked, "ranked", owner)
    known = list(dict.fromkeys(frame["source"]))
    claimed = _check_claimed(claimed, known, owner)
    if groups is not None:
        groups = _check_groups(groups, known, owner)
    if share is not None:
        share = _check_share(share, owner)
    if grouped is None:
        grouped = (lambda m: True) if groups is not None else (lambda m: False)
    claimed_set = set(claimed)
    rows = []
    for key, sub in _split(frame):
        absent = [c for c in claimed if c not in set(sub["source"])]
        if absent:
            raise ValueError(
                f"{_where('claimed', owner)} names source(s) {absent} that {key} "
                f"does not rank. Sources of {key}: {list(sub['source'])}."
            )
        names = sub["source"].to_numpy()
        score = sub["score"].to_numpy(dtype=float)
        conf = sub["conf"].to_numpy(dtype=float)
        r = _rank_arrays(score, conf, names)
        finite = ~np.isnan(score)
        n = score.size
        in_set = np.zeros(n, bool)
        sure = np.zeros(n, bool)
        possible = np.zeros(n, bool)
        if grouped(key[1]):
            if groups is None:
                raise ValueError(f"{_where('groups', owner)} is needed for {key}, which is compared within "
                                 "unit groups. Got None instead.")
            rule = RULE_GROUP
            labels = np.array([groups[x] for x in names], dtype=object)
            for g in dict.fromkeys(labels):
                k_g = sum(groups[c] == g for c in claimed)
                if not k_g:
                    continue
                m = labels == g
                rg = {"rank": _rank_within(r["rank"], m, finite),
                      "rank_best": _rank_within(r["rank_best"], m, finite, r),
                      "rank_worst": _rank_within(r["rank_worst"], m, finite, r, worst=True)}
                a, b, c = _members_top_k(rg, score, k_g)
                in_set |= a & m
                sure |= b & m
                possible |= c & m
        elif share is None:
            rule = RULE_TOP_K
            in_set, sure, possible = _members_top_k(r, score, len(claimed))
        else:
            rule = RULE_SHARE
            in_set, sure, possible = _members_share(r, score, share)
        pos = np.where(finite, np.clip(score, 0.0, None), 0.0)
        total = pos.sum()
        frac = pos / total if total > 0 else np.where(finite, 0.0, np.nan)
        frac = np.where(finite, frac, np.nan)
        cum = np.full(n, np.nan)
        order = r["order"]
        run = 0.0
        for i in order:
            if finite[i]:
                run += frac[i]
                cum[i] = run
        for i in order:
            src = names[i]
            membership = "in" if sure[i] else ("out" if not possible[i] else "unresolved")
            if not finite[i]:
                membership = "unresolved" if src in claimed_set else "out"
            if src in claimed_set:
                word = {"in": "confirmed", "out": "refuted", "unresolved": "unresolved"}[membership]
            else:
                word = {"in": "added", "out": "", "unresolved": "unresolved"}[membership]
            rows.append({"model": key[0], "method": key[1], "rule": rule, "source": src,
                         "group": groups.get(src) if groups is not None else None,
                         "score": score[i], "conf": conf[i], "share": frac[i], "cum_share": cum[i],
                         "in_set": bool(in_set[i]), "membership": membership, "claimed": src in claimed_set,
                         "verdict": word})
    return pd.DataFrame(rows, columns=_MEMBERS)


def _rank_within(values: np.ndarray, mask: np.ndarray, finite: np.ndarray, r: dict | None = None,
                 worst: bool = False) -> np.ndarray:
    """Ranks restricted to the sources of ``mask``, from the tie groups of the whole ranking.

    Without ``r``: 1 + the number of masked finite sources of a smaller
    ``values`` (the min-ranks of the whole ranking). With ``r``: the best
    (or worst) rank among the masked sources, counting only masked sources
    surely (or possibly) above.
    """
    n = values.size
    out = np.full(n, np.iinfo(np.int64).max // 2, dtype=np.int64)
    idx = np.flatnonzero(mask & finite)
    if r is None:
        for i in idx:
            out[i] = 1 + int(np.sum(values[idx] < values[i]))
        return out
    tol = r["tol"]
    lo, hi, tie = r["lo"], r["hi"], r["tie_id"]
    for i in idx:
        js = idx[idx != i]
        same = tie[js] == tie[i]
        if worst:
            out[i] = 1 + int(np.sum((hi[js] + tol >= lo[i]) | same))
        else:
            out[i] = 1 + int(np.sum((lo[js] > hi[i] + tol) & ~same))
    return out


def verdict_from_members(members: pd.DataFrame, claimed: Sequence[str]) -> pd.DataFrame:
    """verdict.csv rows from :func:`vital_members`: one row per ``(model, method)``.

    Columns ``model, method, rule``; ``confirmed``, ``refuted``,
    ``unresolved``, ``added`` (comma-separated, sorted source names: each
    source in exactly one of them, see :func:`vital_members`), their counts
    ``n_confirmed`` … ``n_added``, ``k = len(claimed)``, ``n_vital`` (size of
    the nominal vital set) and ``status``:

    ``unresolved``
        The membership of a claimed source depends on the sampling noise.
    ``confirmed``
        Every claimed source confirmed, nothing added or unresolved.
    ``refuted``
        No claimed source confirmed (none unresolved).
    ``partial``
        Otherwise.
    """
    rows = []
    for (model, method), sub in members.groupby(["model", "method"], sort=False):
        by = {w: _sorted_names(sub.loc[sub["verdict"] == w, "source"]) for w in VERDICT_WORDS}
        claimed_unres = sub["claimed"].astype(bool) & (sub["verdict"] == "unresolved")
        if claimed_unres.any():
            status = "unresolved"
        elif not by["refuted"] and not by["added"] and not by["unresolved"]:
            status = "confirmed"
        elif not by["confirmed"]:
            status = "refuted"
        else:
            status = "partial"
        rows.append({"model": model, "method": method, "rule": sub["rule"].iloc[0],
                     **{w: ",".join(by[w]) for w in VERDICT_WORDS},
                     **{f"n_{w}": len(by[w]) for w in VERDICT_WORDS},
                     "k": len(claimed), "n_vital": int(sub["in_set"].astype(bool).sum()), "status": status})
    return pd.DataFrame(rows, columns=_VERDICT)


def verdict(
    ranked: pd.DataFrame,
    claimed: Sequence[str],
    groups: Mapping[str, str] | None = None,
    *,
    share: float | None = None,
    grouped=None,
) -> pd.DataFrame:
    """Check a claimed set of vital sources against every ranking.

    Parameters are those of :func:`vital_members` (by default: top ``k`` of
    all sources, or within every unit group when ``groups`` is given).

    Returns
    -------
    pandas.DataFrame
        One row per ``(model, method)``, see :func:`verdict_from_members`.
        Every claimed source is exactly one of ``confirmed`` (surely in the
        method's vital set), ``refuted`` (surely out) or ``unresolved`` (its
        interval, or a tie across the k-th place, allows both; a NaN score);
        every other source the method puts in its set is ``added`` (surely in)
        or ``unresolved``.

    Notes
    -----
    Ties at the k-th place put every tied source in the nominal vital set
    (``n_vital`` larger than ``k``); the tied sources that straddle the k-th
    place are ``unresolved``.
    """
    claimed_list = list(claimed) if not isinstance(claimed, (str, bytes)) else claimed
    members = vital_members(ranked, claimed_list, groups, share=share, grouped=grouped)
    return verdict_from_members(members, claimed_list)


def auto_vital(
    scores: Mapping[str, float],
    groups: Mapping[str, str] | None,
    k: Mapping[str, int] | int,
) -> list[str]:
    """The "auto" vital set: top sources of one index within each unit group.

    Parameters
    ----------
    scores : mapping source -> float
        One index per source, e.g. the paper's ``|G|`` norm (a
        :class:`pandas.Series` indexed by source also works). Higher = more
        important; NaN = not available (never vital).
    groups : mapping source -> group or None
        Unit group of every source (e.g. ``'linear'``/``'angular'``). ``None``
        puts all sources in one group.
    k : int or mapping group -> int
        Number of vital sources per group. An int applies to every group
        (``1 <= k <=`` size of the smallest group). A mapping may omit groups
        (they get 0); its values must satisfy ``0 <= k_g <=`` group size and
        its keys must be groups of ``groups``.

    Returns
    -------
    list of str
        Vital sources, group by group (groups in order of first appearance in
        ``scores``), each group by decreasing score. Sources tied at the
        ``k_g``-th place of a group are all included, so a group can
        contribute more than ``k_g`` sources.
    """
    owner = "auto_vital"
    if not isinstance(scores, (Mapping, pd.Series)):
        raise TypeError(
            f"{_where('scores', owner)} must be a mapping source -> score. "
            f"Got {type(scores).__name__} instead."
        )
    items = list(scores.items())
    if not items:
        raise ValueError(f"{_where('scores', owner)} must hold at least one source. Got an empty mapping instead.")
    sources = [s for s, _ in items]
    if groups is None:
        gmap = {s: None for s in sources}
    else:
        gmap = _check_groups(groups, sources, owner)
    frame = pd.DataFrame({"model": "", "method": "", "source": sources,
                          "score": [v for _, v in items]})
    frame = _check_frame(frame, "scores", owner)
    labels = list(dict.fromkeys(gmap[s] for s in sources))
    sizes = {g: sum(gmap[s] == g for s in sources) for g in labels}
    if isinstance(k, (Mapping, pd.Series)):
        k = dict(k.items())
        unknown = [g for g in k if g not in sizes]
        if unknown:
            raise ValueError(
                f"{_where('k', owner)} names unknown group(s) {unknown}. Groups: {labels}."
            )
        k_per = {g: _check_k(k.get(g, 0), sizes[g], owner, minimum=0) for g in labels}
    else:
        k_int = _check_k(k, min(sizes.values()), owner)
        k_per = {g: k_int for g in labels}
    out: list = []
    label_of = frame["source"].map(gmap).to_numpy()
    names = frame["source"].to_numpy()
    score = frame["score"].to_numpy(dtype=float)
    r = _rank_arrays(score, frame["conf"].to_numpy(dtype=float), names)  # tie groups of the whole ranking
    finite = ~np.isnan(score)
    for g in labels:
        if not k_per[g]:
            continue
        m = np.array([lab == g for lab in label_of])
        rank_g = _rank_within(r["rank"], m, finite)
        out.extend(names[i] for i in r["order"] if m[i] and finite[i] and rank_g[i] <= k_per[g])
    return out
