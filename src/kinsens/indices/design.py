"""Precision-design verification (paper §3.3, Fig. 10-14).

Three scenarios at the representative points:

``baseline``          every source at its tolerance;
``vital_reduced``     the claimed vital sources divided by ``reduce_factor``;
``nonvital_reduced``  the other sources divided by ``reduce_factor``.

*Deterministic* (the paper's): the error norm ``||J δP||`` (eq. 29) with every
source at ``+t``, at each point, averaged over the points. *Monte-Carlo*: the
mean of the exact error norm over machines sampled from the tolerance
distributions (same samples in every scenario, scaled), at each point,
averaged over the points. Improvement: ``100 (1 - mean / mean_baseline)`` %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from kinsens.seeds import as_generator

__all__ = ["SCENARIOS", "scenario_factors", "DesignResult", "deterministic_design", "exact_position_norm",
           "monte_carlo_design"]

SCENARIOS = ("baseline", "vital_reduced", "nonvital_reduced")


def scenario_factors(vital_mask, reduce_factor: float) -> dict[str, np.ndarray]:
    """Per-source multipliers of the tolerances in each scenario."""
    v = np.asarray(vital_mask, dtype=bool)
    r = 1.0 / float(reduce_factor)
    return {"baseline": np.ones(v.size), "vital_reduced": np.where(v, r, 1.0),
            "nonvital_reduced": np.where(v, 1.0, r)}


@dataclass(frozen=True)
class DesignResult:
    """Error at every representative point and scenario, one model.

    ``errors[scenario]`` has shape (n_points,), mm. For the Monte-Carlo
    evaluation it is the mean exact error norm over the sampled machines, and
    ``p95[scenario]`` its 95th percentile.
    """

    model: str
    evaluation: str
    labels: tuple
    points: np.ndarray = field(repr=False)
    errors: dict = field(repr=False)
    p95: dict | None = field(default=None, repr=False)
    n_samples: int = 0
    n_failed: int = 0
    #: baseline samples at every point: exact error norm and the linear
    #: prediction ||J δP|| of the same machines, each (n_points, n_samples), mm
    baseline_samples: dict | None = field(default=None, repr=False)

    def mean_error(self, scenario: str) -> float:
        return float(np.mean(self.errors[scenario]))

    def improvement_pct(self, scenario: str) -> float:
        return 100.0 * (1.0 - self.mean_error(scenario) / self.mean_error("baseline"))

    def to_frame(self) -> pd.DataFrame:
        """precision_design.csv rows: model, evaluation, scenario, mean_error_mm, improvement_pct."""
        return pd.DataFrame(
            [(self.model, self.evaluation, s, self.mean_error(s), self.improvement_pct(s)) for s in SCENARIOS],
            columns=["model", "evaluation", "scenario", "mean_error_mm", "improvement_pct"],
        )

    def points_frame(self, columns=(("x_mm", 1.0), ("z_mm", 1.0))) -> pd.DataFrame:
        """points.csv rows: one per point and scenario; ``columns`` from :meth:`Mechanism.task_columns`."""
        rows = []
        for s in SCENARIOS:
            for i, lab in enumerate(self.labels):
                row = {"model": self.model, "evaluation": self.evaluation, "scenario": s, "point": lab}
                for k, (col, factor) in enumerate(columns):
                    row[col] = self.points[i, k] * factor
                row["error_mm"] = self.errors[s][i]
                row["p95_error_mm"] = self.p95[s][i] if self.p95 is not None else np.nan
                rows.append(row)
        return pd.DataFrame(rows)


def deterministic_design(mech, model, q, t, vital_mask, reduce_factor, labels, points) -> DesignResult:
    """The paper's Fig. 14 computation: ``||J(w) δP||`` with ``δP = +t``.

    Parameters
    ----------
    t : ndarray, shape (n_sources,)
        Tolerances in internal units (mm, rad).
    """
    J = mech.jacobian(model, q)[:, mech.group_rows()[0][1]]  # the position error, mm
    errs = {s: np.linalg.norm(J @ (t * f), axis=-1) for s, f in scenario_factors(vital_mask, reduce_factor).items()}
    return DesignResult(model, "deterministic", tuple(labels), np.asarray(points), errs)


def exact_position_norm(mech, model, q, X):
    """Exact position error norm of the machines ``X`` at the poses ``q``: ``(norm, ok)``, each (n_poses, n).

    ``X`` (n, n_sources) holds the source errors in internal units (mm, rad);
    ``norm`` is NaN where the machine cannot assemble (``ok`` False). The one
    Monte-Carlo evaluation of a set of tolerances on the exact machine: the
    precision design and the tolerance allocation both call it.
    """
    e, ok = mech.error(model, q, X)
    e = e[mech.group_rows()[0][1]]  # the position error, mm
    norm = np.sqrt((e * e).sum(axis=0))
    return np.where(ok, norm, np.nan), ok


def monte_carlo_design(mech, model, q, tolerances, vital_mask, reduce_factor, labels, points, *,
                       n_samples: int, seed) -> DesignResult:
    """Statistics of the exact error norm over sampled machines, per scenario.

    The same ``n_samples`` error vectors (drawn once from ``seed``) are scaled
    in every scenario, so scenario differences are not sampling noise.
    Machines that cannot assemble are counted and excluded from the means.
    """
    X = tolerances.sample(n_samples, as_generator(seed))
    errs, p95, failed, kept = {}, {}, 0, None
    pos = mech.group_rows()[0][1]  # the position error, mm
    for s, f in scenario_factors(vital_mask, reduce_factor).items():
        norm, ok = exact_position_norm(mech, model, q, X * f)
        failed = max(failed, int((~ok).sum()))
        errs[s] = np.nanmean(norm, axis=1)
        p95[s] = np.nanpercentile(norm, 95, axis=1)
        if s == "baseline":
            lin = np.linalg.norm(np.einsum("pks,ns->pnk", mech.jacobian(model, q)[:, pos], X * f), axis=-1)
            kept = {"norm": norm, "linear_norm": lin}
    return DesignResult(model, "monte-carlo", tuple(labels), np.asarray(points), errs, p95, n_samples, failed, kept)
