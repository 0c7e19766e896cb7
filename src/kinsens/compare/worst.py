"""The one definition of the worst pose, used by the design review, the P95 map and the histograms.

The worst pose of a set of poses is the one with the **largest P95 of the
error norm** (the tolerance engineer's figure: 95 % of the machines are better
there); ties are broken by the lowest probability of meeting the spec, then by
the pose label. Poses whose P95 is undefined (NaN) are never worst unless
every pose is undefined.
"""

from __future__ import annotations

import numpy as np

__all__ = ["WORST_POSE_RULE", "least_likely_clause", "worst_index"]

#: the definition in words (report captions and docs)
WORST_POSE_RULE = "largest P95 of the error norm (ties: lowest p_meet, then pose name)"


def worst_index(p95, p_meet=None, labels=None) -> int:
    """Index of the worst pose: largest ``p95``; ties by lowest ``p_meet``, then ``labels``.

    Parameters
    ----------
    p95 : array-like of float
        P95 of the error norm per pose (NaN = undefined).
    p_meet : array-like of float, optional
        Probability of meeting the spec per pose (NaN counts as 1).
    labels : sequence, optional
        Pose labels (compared as text); default the positions.
    """
    p95 = np.asarray(p95, dtype=float)
    if p95.ndim != 1 or p95.size == 0:
        raise ValueError(f"The 'p95' parameter of worst_index must be a non-empty 1-D array. Got shape "
                         f"{p95.shape} instead.")
    n = p95.size
    pm = np.ones(n) if p_meet is None else np.nan_to_num(np.asarray(p_meet, dtype=float), nan=1.0)
    names = np.array([f"{i:09d}" for i in range(n)] if labels is None else [str(x) for x in labels], dtype=object)
    key = np.where(np.isnan(p95), np.inf, -p95)
    tol = 1e-12 * (np.nanmax(np.abs(p95)) if np.isfinite(p95).any() else 1.0)
    best = np.min(key)
    cand = np.flatnonzero(key <= best + tol)
    order = np.lexsort((names[cand], pm[cand]))
    return int(cand[order[0]])


def least_likely_clause(review, worst) -> str:
    """", while the pose least likely to meet the spec is ..." where a pose of ``review`` (one model's rows of
    design_review.csv) has a lower p_meet than the ``worst`` pose's row, with whether their Clopper-Pearson
    intervals overlap; "" otherwise."""
    if "p_meet" not in review or not np.isfinite(review["p_meet"].to_numpy(dtype=float)).any():
        return ""
    least = review.loc[review["p_meet"].astype(float).idxmin()]
    if not float(least["p_meet"]) < float(worst["p_meet"]):
        return ""
    overlap = "yield_hi" in review and float(least["yield_hi"]) >= float(worst["yield_lo"])
    return (f", while the pose least likely to meet the spec is {least['pose']} (p_meet {float(least['p_meet']):.3f}"
            + ("; the two Clopper–Pearson intervals overlap" if overlap else "") + ")")
