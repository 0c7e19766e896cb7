"""Calibration by simulation: measure simulated machines, identify the base
parameters by linear least squares, correct the model, and evaluate what is
left. The maths is written out in ``docs/calibration.md``.

One calibration of one machine (error vector ``dp``):

1. measure: ``y = f(q_meas, dp) + sigma * z`` — the exact error of the
   perturbed machine at the measurement poses (``exact=True``; or the
   linearisation ``J dp`` with ``exact=False``) plus Gaussian noise, ``z``
   standard normal (drawn from ``seed``, or given, so that it can be part of a
   sampled design);
2. identify: ``x = argmin || W (y - J_B x) ||`` over the base set ``B``
   (:class:`~kinsens.calibration.identifiability.Identifiability`), ``W =
   diag(1 / sigma)``: one pseudo-inverse for all machines (the measurement
   poses are the same), so the solve is one matrix product;
3. correct: the calibrated model is the nominal one with the base sources set
   to ``x`` (every other source 0);
4. evaluate at the workspace poses: the residual is the difference between
   the machine and its calibrated model — tool point difference (mm) and the
   rotation vector of ``R_machine R_model^T`` (rad) for a
   :class:`~kinsens.mechanisms.urdf.URDFArm`, the difference of the errors
   otherwise (``exact=False``: ``J_eval (dp - dp_model)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinsens.mechanisms.base import rotation_error
from kinsens.seeds import as_generator

from .identifiability import (
    DEFAULT_NOISE_MM,
    DEFAULT_NOISE_RAD,
    Identifiability,
    analyse,
    identification_jacobian,
    measured_rows,
    row_noise,
    single_blas_thread,
)

__all__ = ["CalibrationResult", "calibration_shares", "calibration_sweep", "calibration_verdict", "group_norms",
           "simulate_calibration"]


def group_norms(mech, e) -> dict:
    """Per output group, the Euclidean norm of the error over the group's outputs.

    ``e`` of shape (n_outputs, ...) -> ``{group name: array (...)}``.
    """
    out, start = {}, 0
    for g in mech.output_groups:
        n = len(g.outputs)
        out[g.name] = np.sqrt((e[start:start + n] ** 2).sum(axis=0))
        start += n
    return out


def _stats(x):
    x = np.asarray(x).ravel()
    x = x[np.isfinite(x)]          # machines that cannot assemble carry NaN
    if x.size == 0:
        return {"mean": np.nan, "rms": np.nan, "p95": np.nan, "max": np.nan}
    return {"mean": float(x.mean()), "rms": float(np.sqrt((x**2).mean())), "p95": float(np.percentile(x, 95)),
            "max": float(x.max())}


@dataclass
class CalibrationResult:
    """Outcome of :func:`simulate_calibration`.

    Attributes
    ----------
    identifiability : Identifiability
        The measurement's analysis (base set, spectrum).
    dp : ndarray (n_machines, n_sources)
        The simulated machines (internal units).
    dp_model : ndarray (n_machines, n_sources)
        The calibrated models: identified base sources, zeros elsewhere.
    before, after : ndarray (n_outputs, n_eval_poses, n_machines)
        Error of the uncalibrated machine (vs nominal) and residual after
        calibration (vs the calibrated model), internal units.
    measurement_residual : ndarray (n_machines,)
        RMS of the weighted least-squares residual (in noise sigmas).
    assembled : ndarray of bool (n_machines,)
        False for a machine that cannot assemble at some measurement pose
        (closed-loop mechanisms only); its results are NaN and left out of
        :meth:`summary`.
    """

    identifiability: Identifiability
    dp: np.ndarray
    dp_model: np.ndarray
    before: np.ndarray
    after: np.ndarray
    measurement_residual: np.ndarray
    output_groups: tuple
    assembled: np.ndarray = None

    def norms(self, stage="after") -> dict:
        e = self.after if stage == "after" else self.before
        out, start = {}, 0
        for g in self.output_groups:
            n = len(g.outputs)
            out[g.name] = np.sqrt((e[start:start + n] ** 2).sum(axis=0))
            start += n
        return out

    def summary(self) -> pd.DataFrame:
        """Per output group and stage: mean, RMS, P95 and max of the error norm over poses x machines."""
        rows = []
        for stage in ("before", "after"):
            for g, x in self.norms(stage).items():
                unit = next(o.unit for o in self.output_groups if o.name == g)
                rows.append({"group": g, "stage": stage, "unit": unit, **_stats(x)})
        return pd.DataFrame(rows)


def _before_after(mech, model, q, dp, dp_model):
    """Error of the machines (vs nominal) and residual vs their calibrated models, exact."""
    if hasattr(mech, "perturbed_transform"):
        # the machine's chain is evaluated once and compared with both
        R1, p1 = mech.perturbed_transform(q, dp)
        R0, p0 = mech.perturbed_transform(q, np.zeros((1, mech.n_sources)))
        R2, p2 = mech.perturbed_transform(q, dp_model)
        has_rot = any(g.name == "orientation" for g in mech.output_groups)

        def stack(Ra, pa):
            parts = [np.moveaxis(p1 - pa, -1, 0)]
            if has_rot:
                parts.append(np.moveaxis(rotation_error(R1, Ra), -1, 0))
            return np.concatenate(parts, axis=0)

        return stack(R0, p0), stack(R2, p2)
    e1, _ = mech.error(model, q, dp)
    e2, _ = mech.error(model, q, dp_model)
    return e1, e1 - e2


def _measured_error(mech, model, q, dp, rows):
    """The exact error of the measured output rows, ``(e[rows], ok)``; a position measurement of an arm with
    :meth:`perturbed_transform` skips the orientation (the same numbers as ``mech.error``, less work)."""
    position_rows = [k for g, r in mech.group_rows() if g.name == "position" for k in r]
    if hasattr(mech, "perturbed_transform") and list(rows) == position_rows:
        _, p1 = mech.perturbed_transform(q, dp)
        _, p0 = mech.perturbed_transform(q, np.zeros((1, mech.n_sources)))
        return np.moveaxis(p1 - p0, -1, 0), np.ones(p1.shape[:2], dtype=bool)
    e, ok = mech.error(model, q, dp)
    return e[rows], ok


@single_blas_thread
def simulate_calibration(mech, measure_poses, eval_poses, dp, *, measure="pose", noise_mm=DEFAULT_NOISE_MM,
                         noise_rad=DEFAULT_NOISE_RAD, seed=None, noise=None, identifiability=None,
                         scale=None, exact=True, model="chain-sum", rtol=1e-8) -> CalibrationResult:
    """Simulated calibration of ``n_machines`` machines (batched); see the module doc.

    Parameters
    ----------
    mech : Mechanism
    measure_poses, eval_poses : array_like (n, n_joints)
        Measurement poses and the workspace poses where the residual is evaluated.
    dp : array_like (n_machines, n_sources)
        The machines' error vectors, internal units (e.g. ``ToleranceSet.sample``).
    measure : {"pose", "position", "point"}
    noise_mm, noise_rad : float
        Measurement noise standard deviations (mm, rad).
    seed : seed-like, optional
        Draws the standard-normal noise when ``noise`` is not given.
    noise : array_like (n_machines, n_rows), optional
        Standard-normal draws (scaled by the row sigmas here), for designs that
        sample the noise with the geometry.
    identifiability : Identifiability, optional
        A ready analysis of the same measurement (else computed with ``scale``).
    scale : optional
        Column scale for :func:`~kinsens.calibration.identifiability.analyse`
        (e.g. the ToleranceSet the machines were drawn from).
    exact : bool
        Exact nonlinear measurement and residual (True) or the linearisation.
    """
    qm = np.atleast_2d(np.asarray(measure_poses, dtype=float))
    qe = np.atleast_2d(np.asarray(eval_poses, dtype=float))
    dp = np.atleast_2d(np.asarray(dp, dtype=float))
    if dp.shape[1] != mech.n_sources:
        raise ValueError(f"The 'dp' parameter of simulate_calibration must have shape (n_machines, "
                         f"{mech.n_sources}). Got {dp.shape} instead.")
    ident = identifiability or analyse(mech, qm, measure, scale=scale, noise_mm=noise_mm, noise_rad=noise_rad,
                                       rtol=rtol, model=model)
    rows = measured_rows(mech, ident.measure)
    sigma = row_noise(mech, ident.measure, qm.shape[0], noise_mm, noise_rad)
    m, S = sigma.size, dp.shape[0]
    B = ident.base_index
    if ident.row_limited or m <= B.size:
        raise ValueError(f"The 'measure_poses' parameter of simulate_calibration is too small: {qm.shape[0]} poses x "
                         f"{rows.size} measured outputs = {m} rows, and the rank is {B.size} of "
                         f"{int(ident.active.sum())} sources (the measurements are fitted exactly and "
                         f"cannot tell what is identifiable). Add measurement poses.")
    J = identification_jacobian(mech, qm, ident.measure, model)
    if exact:
        e, ok = _measured_error(mech, model, qm, dp, rows)
        y = e.transpose(2, 1, 0).reshape(S, m)                   # row i k + o
        assembled = ok.all(axis=0)
    else:
        y = dp @ J.T
        assembled = np.ones(S, dtype=bool)
    if noise is None:
        z = as_generator(seed).standard_normal((S, m))
    else:
        z = np.asarray(noise, dtype=float)
        if z.shape != (S, m):
            raise ValueError(f"The 'noise' parameter of simulate_calibration must have shape ({S}, {m}). "
                             f"Got {z.shape} instead.")
    y = y + sigma * z
    w = 1.0 / np.where(sigma > 0, sigma, 1.0)
    sB = np.where(ident.scale[B] > 0, ident.scale[B], 1.0)
    A = (w[:, None] * J[:, B]) * sB
    pinv = np.linalg.pinv(A)                                     # (r, m)
    xs = (y * w) @ pinv.T                                        # (S, r), scaled
    dp_model = np.zeros_like(dp)
    dp_model[:, B] = xs * sB
    res = (y * w) - xs @ A.T
    mres = np.sqrt((res**2).mean(axis=1))
    if exact:
        before, after = _before_after(mech, model, qe, dp, dp_model)
    else:
        Je = mech.jacobian(model, qe)                            # (P, k, n)
        before = np.einsum("pkn,sn->kps", Je, dp)
        after = np.einsum("pkn,sn->kps", Je, dp - dp_model)
    return CalibrationResult(ident, dp, dp_model, np.ascontiguousarray(before), np.ascontiguousarray(after),
                             mres, tuple(mech.output_groups), assembled)


@single_blas_thread
def calibration_shares(mech, measure_poses, eval_poses, *, measure="pose", identifiability=None, scale=None,
                       noise_mm=DEFAULT_NOISE_MM, noise_rad=DEFAULT_NOISE_RAD, model="chain-sum",
                       rtol=1e-8) -> pd.DataFrame:
    """Share of every source's effect on the evaluated outputs that a noise-free calibration removes (linear).

    For a unit error of source ``j`` the measurement sees ``J_meas e_j``; the
    calibration identifies ``x = A^+ W J_meas e_j`` on the base set and the
    residual at the workspace is ``J_eval (e_j - x_B)``. Per output group the
    table gives the RMS over the workspace poses of the effect before
    (``before_<group>``, output unit per source unit) and after, and
    ``removed_<group> = 1 - after / before`` (NaN where the source does not
    move that group: ``before`` at rounding level).
    """
    qm = np.atleast_2d(np.asarray(measure_poses, dtype=float))
    qe = np.atleast_2d(np.asarray(eval_poses, dtype=float))
    ident = identifiability or analyse(mech, qm, measure, scale=scale, noise_mm=noise_mm, noise_rad=noise_rad,
                                       rtol=rtol, model=model)
    sigma = row_noise(mech, ident.measure, qm.shape[0], noise_mm, noise_rad)
    w = 1.0 / np.where(sigma > 0, sigma, 1.0)
    if ident.row_limited:
        raise ValueError(f"The 'measure_poses' parameter of calibration_shares is too small: {ident.n_rows} rows "
                         f"fix the rank at {ident.rank}. Add measurement poses.")
    B = ident.base_index
    J = identification_jacobian(mech, qm, ident.measure, model)
    A = w[:, None] * J[:, B]
    X = np.linalg.pinv(A) @ (w[:, None] * J)                     # (r, n): identified per unit source
    Je = mech.jacobian(model, qe)                                # (P, k, n)
    after = Je - np.einsum("pkr,rn->pkn", Je[:, :, B], X)
    out = {"source": list(mech.source_names), "group": list(mech.groups)}
    start = 0
    for g in mech.output_groups:
        n = len(g.outputs)
        b = np.sqrt((Je[:, start:start + n] ** 2).sum(axis=1).mean(axis=0))
        a = np.sqrt((after[:, start:start + n] ** 2).sum(axis=1).mean(axis=0))
        floor = 1e-9 * max(b.max(), 1e-300)
        with np.errstate(invalid="ignore", divide="ignore"):
            removed = np.where(b > floor, 1.0 - a / np.where(b > floor, b, 1.0), np.nan)
        out[f"before_{g.name}"] = b
        out[f"after_{g.name}"] = a
        out[f"removed_{g.name}"] = removed
        start += n
    out["status"] = [ident.status[s] for s in mech.source_names]
    return pd.DataFrame(out)


def calibration_verdict(shares: pd.DataFrame, group: str = "position", *, removed_min: float = 0.99) -> pd.DataFrame:
    """Label every source from :func:`calibration_shares` for one output group.

    ``negligible``
        it does not move the group's outputs at the workspace (``before`` at
        rounding level: ``removed`` is NaN);
    ``calibrate``
        at least ``removed_min`` of its effect is removed by calibrating the
        base set (its effect lies in the span of what the measurement
        identifies, even when the source itself is not identifiable);
    ``tolerance``
        otherwise: the measurement cannot see that part of its effect, only
        manufacturing controls it.

    Returns columns ``source, verdict, removed, reason``.
    """
    col = f"removed_{group}"
    if col not in shares:
        groups = [c[len("removed_"):] for c in shares.columns if c.startswith("removed_")]
        raise ValueError(f"The 'group' parameter of calibration_verdict must be one of {groups}. Got {group!r}.")
    if not (0.0 < removed_min <= 1.0):
        raise ValueError(f"The 'removed_min' parameter of calibration_verdict must be in (0, 1]. Got {removed_min!r}.")
    rows = []
    for src, rem in zip(shares["source"], shares[col]):
        if not np.isfinite(rem):
            rows.append((src, "negligible", rem, f"does not move the {group} outputs at the workspace poses"))
        elif rem >= removed_min:
            rows.append((src, "calibrate", rem, f"calibration removes {100 * rem:.1f}% of its {group} effect"))
        else:
            pct = 100 * max(rem, 0.0)
            rows.append((src, "tolerance", rem, f"calibration removes only {pct:.1f}% of its {group} effect"))
    return pd.DataFrame(rows, columns=["source", "verdict", "removed", "reason"])


def calibration_sweep(mech, eval_poses, dp, *, n_poses=(10, 20, 50), noise_factors=(0.5, 1.0, 2.0),
                      measure="pose", noise_mm=DEFAULT_NOISE_MM, noise_rad=DEFAULT_NOISE_RAD, seed=None,
                      scale=None, exact=True, model="chain-sum", sample_poses=None) -> pd.DataFrame:
    """Residual after calibration vs the number of measurement poses and the noise.

    For every ``N`` in ``n_poses`` the measurement poses are ``sample_poses(N,
    child seed)`` (a child of ``seed``; default :meth:`sample_poses` of a
    joint-space arm: uniform within the limits; a task-space machine needs a
    sampler, e.g. scrambled Sobol' points of its workspace box solved by
    inverse kinematics, as the pipeline does); for every factor
    ``f`` in ``noise_factors`` the noise is ``(f noise_mm, f noise_rad)``. The
    same machines ``dp`` are calibrated each time. Returns one row per
    ``(n_poses, noise, group)``: the statistics of the residual norm
    (mean, rms, p95, max) and, for reference, of the error before.
    """
    from kinsens.seeds import spawn

    if sample_poses is None:
        if mech.task_space:
            raise ValueError(f"calibration_sweep needs a 'sample_poses' function for the task-space mechanism "
                             f"{mech.name!r} (measurement poses in its workspace).")
        sample_poses = mech.sample_poses
    ns = list(n_poses)
    seeds = spawn(seed, 2 * len(ns))
    rows = []
    for i, N in enumerate(ns):
        qm = np.atleast_2d(np.asarray(sample_poses(int(N), seeds[2 * i]), dtype=float))
        ident = None
        for j, f in enumerate(noise_factors):
            nm, nr = f * noise_mm, f * noise_rad
            if ident is None:
                ident = analyse(mech, qm, measure, scale=scale, noise_mm=nm, noise_rad=nr, model=model)
            r = simulate_calibration(mech, qm, eval_poses, dp, measure=measure, noise_mm=nm, noise_rad=nr,
                                     seed=spawn(seeds[2 * i + 1], len(noise_factors))[j], identifiability=ident,
                                     exact=exact, model=model)
            s = r.summary()
            for g in s["group"].unique():
                b = s[(s.group == g) & (s.stage == "before")].iloc[0]
                a = s[(s.group == g) & (s.stage == "after")].iloc[0]
                rows.append({"n_poses": int(N), "noise_mm": nm, "noise_rad": nr, "group": g, "unit": a["unit"],
                             "rank": ident.rank, "mean": a["mean"], "rms": a["rms"], "p95": a["p95"],
                             "max": a["max"], "rms_before": b["rms"]})
    return pd.DataFrame(rows)
