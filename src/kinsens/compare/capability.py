"""Yield and capability of a Monte-Carlo sample of machines (docs/allocation.md, "Yield and capability").

``clopper_pearson``
    The exact (Clopper–Pearson) two-sided interval of a yield ``k / n`` from
    ``n`` independent machines: ``[B(α/2; k, n-k+1), B(1-α/2; k+1, n-k)]``
    with ``B`` the beta quantile.
``resolvable_defect_rate``
    The smallest defect rate ``n`` machines can tell from zero: with 0
    failures the one-sided upper bound at confidence ``c`` is
    ``1 - (1-c)^(1/n)`` (≈ 3/n at 95 %, the rule of three). A defect rate
    below it (e.g. a few ppm with 4096 machines) cannot be resolved.
``cpk``
    Process capability of one signed error direction against a symmetric
    spec ``±s``: ``min(s - μ, s + μ) / (3σ)``.
``percentile_cpk``
    The percentile-based capability (ISO 22514-2, non-normal data):
    ``min(s - P50, P50 + s) / ((P99.865 - P0.135) / 2)`` — the same number
    as ``cpk`` for a normal distribution, without assuming one.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kinsens.montecarlo.kernel import CAPABILITY_PERCENTILES

__all__ = ["clopper_pearson", "resolvable_defect_rate", "cpk", "percentile_cpk",
           "capability_frame"]


def clopper_pearson(k, n, conf: float = 0.95):
    """Two-sided Clopper–Pearson interval ``(lo, hi)`` of a proportion ``k / n``.

    ``k`` and ``n`` may be arrays (broadcast); ``n = 0`` gives NaN. The ends
    are exact: ``lo = 0`` at ``k = 0`` and ``hi = 1`` at ``k = n``.
    """
    from scipy.stats import beta

    if not 0.0 < conf < 1.0:
        raise ValueError(f"The 'conf' parameter of clopper_pearson must be in (0, 1). Got {conf!r} instead.")
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    if np.any(k < 0) or np.any(k > n):
        raise ValueError("The 'k' parameter of clopper_pearson must be in [0, n].")
    a = 1.0 - conf
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, beta.ppf(a / 2, np.maximum(k, 1e-300), n - k + 1), 0.0)
        hi = np.where(k < n, beta.ppf(1 - a / 2, k + 1, np.maximum(n - k, 1e-300)), 1.0)
    bad = n <= 0
    lo, hi = np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)
    return (float(lo), float(hi)) if lo.ndim == 0 else (lo, hi)


def resolvable_defect_rate(n: int, conf: float = 0.95) -> float:
    """One-sided upper bound of the defect rate when none of ``n`` machines fails: ``1 - (1-conf)^(1/n)``."""
    if n < 1:
        raise ValueError(f"The 'n' parameter of resolvable_defect_rate must be >= 1. Got {n!r} instead.")
    return float(-np.expm1(np.log1p(-conf) / n))


def _cpk_from(mu, sd, spec):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.minimum(spec - mu, spec + mu) / (3.0 * sd)


def _percentile_cpk_from(lo, med, hi, spec):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.minimum(spec - med, med + spec) / ((hi - lo) / 2.0)


def cpk(e, spec: float, axis: int = -1):
    """Cpk of signed errors ``e`` against ``±spec`` along ``axis`` (NaN samples ignored)."""
    return _cpk_from(np.nanmean(e, axis=axis), np.nanstd(e, axis=axis, ddof=1), spec)


def percentile_cpk(e, spec: float, axis: int = -1):
    """Percentile-based Cpk (ISO 22514-2): ``min(spec - P50, P50 + spec) / ((P99.865 - P0.135) / 2)``."""
    lo, med, hi = np.nanpercentile(e, CAPABILITY_PERCENTILES, axis=axis)
    return _percentile_cpk_from(lo, med, hi, spec)


def capability_frame(mc_results: dict, spec_mm: float, direction_spec=None) -> pd.DataFrame:
    """capability.csv: per model, workspace pose and position direction, Cpk of the signed error.

    Parameters
    ----------
    mc_results : {model: MCResult} of the workspace Monte-Carlo runs
    spec_mm : float
        The norm requirement; a direction without its own spec is read against ``±spec_mm``
        (``spec_kind = "norm"``: necessary for the norm spec, since a norm within it has every component
        within it).
    direction_spec : {output: mm}, optional
        ``[design] direction_spec_mm``: ``±spec`` on that direction (``spec_kind = "direction"``).
    """
    direction_spec = dict(direction_spec or {})
    rows = []
    for model, res in mc_results.items():
        pp = res.per_pose
        outs = [res.outputs[k] for k in res.position_rows]
        for p, lab in enumerate(res.labels):
            for k, o in enumerate(outs):
                s = float(direction_spec.get(o, spec_mm))
                mu, sd = float(pp["dir_mean"][p, k]), float(pp["dir_std"][p, k])
                lo, med, hi = (float(x) for x in pp["dir_pct"][p, k])
                rows.append({"model": model, "pose": lab, "direction": o, "spec_mm": s,
                             "spec_kind": "direction" if o in direction_spec else "norm", "mean_mm": mu,
                             "std_mm": sd, "p0135_mm": lo, "p50_mm": med, "p99865_mm": hi,
                             "cpk": float(_cpk_from(mu, sd, s)),
                             "cpk_percentile": float(_percentile_cpk_from(lo, med, hi, s))})
    return pd.DataFrame(rows)
