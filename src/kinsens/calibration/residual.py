"""Sobol indices of the error left after a simulated calibration: what still matters on a calibrated machine.

The residual of one calibrated machine (``kinsens.calibration.simulation``) is
a deterministic function of its error vector ``dp`` and of the standardised
measurement noise ``z`` (one standard-normal draw per measured coordinate and
measurement pose). Both are inputs of the sampled design, so the indices are
those of the residual as a function of independent inputs. The noise has
``n_poses x n_measured`` coordinates; rather than one index each (hundreds of
design dimensions, each of them meaningless on its own), the noise is one
*group* (Sobol 1993; SALib's ``groups``): the Saltelli cross-matrices swap the
whole noise block together and the design has ``D_sources + 1`` groups, every
source its own. The estimator is the one of :mod:`kinsens.gsa.sobol` with
``D = n_groups``; the indices of the error norm of every output group at every
workspace pose are aggregated over the poses by variance weighting (Gamboa et
al. 2013), with bootstrap half-widths from the same resamples at every pose --
exactly as the pre-calibration indices (``gsa.csv``). ``docs/calibration.md``
section 4 has the details.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinsens.gsa.sobol import aggregate_gamboa, aggregate_gamboa_bootstrap, draw_resample_index, saltelli_indices
from kinsens.montecarlo.designs import grouped_saltelli
from kinsens.seeds import seed_int, spawn

from .identifiability import DEFAULT_NOISE_MM, DEFAULT_NOISE_RAD, analyse, measured_rows
from .simulation import group_norms, simulate_calibration

__all__ = ["NOISE", "ResidualSobol", "residual_sobol"]

#: the source label of the measurement-noise group
NOISE = "noise"
#: machines calibrated per call (bounded memory; the results do not depend on it)
_CHUNK = 2048
#: estimated parent time of the remaining chunks above which they go to joblib workers, s
_PARALLEL_ABOVE_S = 10.0


@dataclass
class ResidualSobol:
    """Outcome of :func:`residual_sobol`.

    Attributes
    ----------
    frame : DataFrame
        Columns ``stage, group, output, source, index, value, conf, variance``
        (``calibration_gsa.csv`` without the model; docs/outputs.md).
    n_rows : int
        Machines of the design, ``N (G + 2)``.
    n_failed : int
        Machines that cannot assemble at some measurement or workspace pose
        (closed-loop mechanisms); any makes the indices NaN.
    n_noise : int
        Coordinates of the noise group (measurement poses x measured outputs).
    """

    frame: pd.DataFrame
    n_rows: int
    n_failed: int
    n_noise: int


def _norms(mech, qm, qe, dp, z, kw):
    """Error norms before and after calibrating one chunk of machines: (P, n_groups, chunk) each, and the
    number of machines that cannot assemble."""
    r = simulate_calibration(mech, qm, qe, dp, noise=z, **kw)
    stack = lambda e: np.stack(list(group_norms(mech, e).values()), axis=1)  # noqa: E731
    return stack(r.before), stack(r.after), int((~r.assembled).sum())


def residual_sobol(mech, measure_poses, eval_poses, tolerances, *, samples=256, measure="pose",
                   noise_mm=DEFAULT_NOISE_MM, noise_rad=DEFAULT_NOISE_RAD, seed=None, bootstrap=100,
                   conf_level=0.95, identifiability=None, model="chain-sum", exact=True, n_jobs=1,
                   backend="loky") -> ResidualSobol:
    """Sobol indices (S1, ST) of the error norms before and after calibration, the noise as one group.

    Parameters
    ----------
    mech : Mechanism
    measure_poses, eval_poses : array_like (n, n_joints)
    tolerances : ToleranceSet
        The error sources' distributions (its active sources are inputs).
    samples : int
        Saltelli base N (power of 2); the design has ``N (D_active + 3)`` machines.
    measure, noise_mm, noise_rad, identifiability, model, exact
        As :func:`~kinsens.calibration.simulate_calibration`.
    seed : seed-like
        Two children: the design (scrambled Sobol' sequence) and the bootstrap resamples.
    bootstrap : int
        Bootstrap resamples of the half-widths.
    conf_level : float
    n_jobs, backend
        joblib workers over fixed chunks of machines (``"sequential"``: none); the results do not depend on them.

    Returns
    -------
    ResidualSobol
        Stage ``before`` is the error of the uncalibrated machine (it does not
        depend on the noise: the noise's indices are 0 up to rounding), stage
        ``after`` the residual against the calibrated model. Fixed sources
        (zero tolerance) have indices 0.
    """
    names = list(mech.source_names)
    if NOISE in names:
        raise ValueError(f"A source of {mech.name!r} is called {NOISE!r}, the label of the measurement noise group.")
    qm = np.atleast_2d(np.asarray(measure_poses, dtype=float))
    qe = np.atleast_2d(np.asarray(eval_poses, dtype=float))
    ident = identifiability or analyse(mech, qm, measure, scale=tolerances, noise_mm=noise_mm,
                                       noise_rad=noise_rad, model=model)
    n_noise = qm.shape[0] * measured_rows(mech, ident.measure).size
    problem = tolerances.salib_problem()
    Da = problem["num_vars"]
    problem = {"num_vars": Da + n_noise, "names": problem["names"] + [f"z{i}" for i in range(n_noise)],
               "bounds": problem["bounds"] + [[0.0, 1.0]] * n_noise,           # SALib "norm": [mean, sd]
               "dists": problem["dists"] + ["norm"] * n_noise,
               "groups": problem["names"] + [NOISE] * n_noise}
    G = Da + 1
    s_design, s_boot = spawn(seed, 2)
    X = grouped_saltelli(problem, samples, seed_int(s_design))
    if not np.isfinite(X).all():  # a Sobol' coordinate at exactly 0 would give -inf; never seen
        raise ValueError("The residual Sobol design holds a non-finite noise draw; choose another seed.")
    dp = tolerances.expand(X[:, :Da])
    z = X[:, Da:]
    n = dp.shape[0]
    chunks = [slice(c0, min(n, c0 + _CHUNK)) for c0 in range(0, n, _CHUNK)]
    kw = {"measure": ident.measure, "noise_mm": noise_mm, "noise_rad": noise_rad, "identifiability": ident,
          "exact": exact, "model": model}
    # the first chunk in the parent; the others in joblib workers only when they would take longer than
    # starting workers does (seconds). Fixed chunks: the same numbers for any n_jobs, backend or timing.
    t0 = time.perf_counter()
    parts = [_norms(mech, qm, qe, dp[chunks[0]], z[chunks[0]], kw)]
    rest = chunks[1:]
    if n_jobs == 1 or backend == "sequential" or (time.perf_counter() - t0) * len(rest) < _PARALLEL_ABOVE_S:
        parts += [_norms(mech, qm, qe, dp[c], z[c], kw) for c in rest]
    else:
        from joblib import Parallel, delayed

        parts += Parallel(n_jobs=n_jobs, backend=backend)(delayed(_norms)(mech, qm, qe, dp[c], z[c], kw)
                                                          for c in rest)
    failed = sum(p[2] for p in parts)
    Y = {"before": [p[0] for p in parts], "after": [p[1] for p in parts]}
    r_index = draw_resample_index(samples, bootstrap, s_boot)
    active = tolerances.active
    rows = []
    for stage in ("before", "after"):
        Ys = np.ascontiguousarray(np.concatenate(Y[stage], axis=-1))
        bad = ~np.isfinite(Ys).all(axis=-1)                                    # (P, n_groups)
        est = saltelli_indices(np.where(bad[..., None], 0.0, Ys), G, conf_level=conf_level, resample_index=r_index,
                               keep_resamples=True)
        for gi, g in enumerate(mech.output_groups):
            good = ~bad[:, gi]
            V, Vb = est.variance[good, gi], est.variance_boot[good, gi]
            for index in ("S1", "ST"):
                if good.all():
                    S, Sb = getattr(est, index)[:, gi], getattr(est, f"{index}_boot")[:, gi]
                    val = aggregate_gamboa(S, V)
                    conf, _ = aggregate_gamboa_bootstrap(Sb, Vb, conf_level=conf_level)
                else:  # a machine that cannot assemble: no estimate (rows are never dropped from a design)
                    val = conf = np.full(G, np.nan)
                full_v = np.zeros(len(names))
                full_c = np.zeros(len(names))
                full_v[active], full_c[active] = val[:Da], conf[:Da]
                for src, v, cf in zip(names + [NOISE], list(full_v) + [val[Da]], list(full_c) + [conf[Da]]):
                    rows.append((stage, g.name, g.norm, src, index, float(v), float(cf),
                                 float(V.mean()) if good.all() else np.nan))
    frame = pd.DataFrame(rows, columns=["stage", "group", "output", "source", "index", "value", "conf", "variance"])
    return ResidualSobol(frame, n, failed, n_noise)
