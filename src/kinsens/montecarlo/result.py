"""The Monte-Carlo result container and the workspace aggregation of its per-pose indices (Gamboa et al. 2013)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from kinsens._validation import z_quantile
from kinsens.mechanisms.base import ARCSEC_PER_RAD
import pandas as pd

from kinsens.gsa.sobol import (
    aggregate_gamboa,
    aggregate_gamboa_bootstrap,
)

__all__ = ['INDEX_KEYS', 'MCResult', 'expand_sources', 'aggregation_targets', 'aggregate', 'convergence_table']

# (method, index) -> per_pose key
INDEX_KEYS = {
    ("linear", "S1"): "linear_S1",
    ("sobol", "S1"): "sobol_S1", ("sobol", "ST"): "sobol_ST",
    ("morris", "mu_star"): "morris_mu_star", ("morris", "sigma"): "morris_sigma",
    ("efast", "S1"): "efast_S1", ("efast", "ST"): "efast_ST",
    ("delta", "delta"): "delta_delta", ("delta", "S1"): "delta_S1",
}


@dataclass(frozen=True)
class MCResult:
    """Monte-Carlo results of one model over a set of poses.

    Attributes
    ----------
    model : str
    methods : tuple of str
    sources, groups : tuple of str
    outputs : tuple of str
        Error components, then one norm per output group (``"norm"``, ``"rot_norm"``).
    norms : tuple of str
        The norm labels among ``outputs``.
    labels : tuple of str
    points : ndarray (n_poses, n_out)
        Nominal positions, mm.
    per_pose : dict of ndarray
        Per-pose statistics and indices (leading axis = pose; index arrays
        ``(n_poses, n_outputs, n_sources)`` over *all* sources, 0 for fixed
        ones).
    aggregated : DataFrame
        Workspace-aggregated indices (gsa.csv rows).
    convergence : DataFrame or None
        Aggregated Sobol indices versus N (sub-samples of the same design).
    all_meet_fraction : float or None
        Fraction of sampled machines meeting ``spec_mm`` at every pose.
    n_rows : dict
        Model evaluations per pose, per method.
    wall_time_s : float
    """

    model: str
    methods: tuple
    sources: tuple
    groups: tuple
    outputs: tuple
    labels: tuple
    points: np.ndarray = field(repr=False)
    per_pose: dict = field(repr=False)
    aggregated: pd.DataFrame = field(repr=False)
    convergence: pd.DataFrame | None = field(repr=False, default=None)
    all_meet_fraction: float | None = None
    n_rows: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    norms: tuple = ("norm",)
    #: (file column, factor) of the task coordinates of ``points`` (Mechanism.task_columns)
    task_columns: tuple = (("x_mm", 1.0), ("z_mm", 1.0))
    #: (norm label, output rows) of every output group, position first
    group_rows: tuple = ()

    @property
    def position_rows(self) -> list:
        """Rows of the position components among ``outputs``."""
        if self.group_rows:
            return list(self.group_rows[0][1])
        return [k for k, o in enumerate(self.outputs) if o not in self.norms]

    def to_frame(self) -> pd.DataFrame:
        """gsa.csv rows: model, method, output, source, index, value, conf, aggregation."""
        return self.aggregated

    def poses_frame(self) -> pd.DataFrame:
        """gsa_poses.csv rows: pose, <coords>_mm, model, method, output, source, index, value, conf.

        Row order: per (method, index), per pose, per output, per source (built by array indexing).
        """
        pp = self.per_pose
        pts = np.asarray(self.points) * np.array([f for _, f in self.task_columns])
        labels = np.asarray(self.labels, dtype=object)
        outputs = np.asarray(self.outputs, dtype=object)
        sources = np.asarray(self.sources, dtype=object)
        P, S = len(labels), len(sources)
        blocks = []
        for (method, index), key in INDEX_KEYS.items():
            if key not in pp:
                continue
            val = pp[key]
            conf = pp.get(f"{key}_conf")
            ks = [k for k, out in enumerate(self.outputs) if k < val.shape[1]
                  and not (index in ("S1", "ST") and method == "linear" and out in self.norms)]
            if not ks or not P:
                continue
            n = P * len(ks) * S
            p_i = np.repeat(np.arange(P), len(ks) * S)
            blocks.append({
                "p": p_i, "k": np.tile(np.repeat(ks, S), P), "j": np.tile(np.arange(S), P * len(ks)),
                "method": np.full(n, method, dtype=object), "index": np.full(n, index, dtype=object),
                "value": val[:, ks, :].reshape(-1).astype(float),
                "conf": np.full(n, np.nan) if conf is None else conf[:, ks, :].reshape(-1).astype(float)})
        cat = {c: np.concatenate([b[c] for b in blocks]) if blocks else np.empty(0, dtype=object if c in
               ("method", "index") else (float if c in ("value", "conf") else np.intp))
               for c in ("p", "k", "j", "method", "index", "value", "conf")}
        data = {"pose": labels[cat["p"]] if P else np.empty(0, dtype=object)}
        for c, (name, _) in enumerate(self.task_columns):
            data[name] = pts[cat["p"], c] if P else np.empty(0)
        data.update({"model": np.full(cat["p"].size, self.model, dtype=object), "method": cat["method"],
                     "output": outputs[cat["k"]], "source": sources[cat["j"]], "index": cat["index"],
                     "value": cat["value"], "conf": cat["conf"]})
        return pd.DataFrame(data)

    def errors_frame(self) -> pd.DataFrame:
        """errors.csv rows: one per pose."""
        pp = self.per_pose
        df = pd.DataFrame({"pose": self.labels})
        for (c, factor), col in zip(self.task_columns, np.asarray(self.points).T):
            df[c] = col * factor
        df["model"] = self.model
        df["n_samples"] = pp["n_rows"]
        df["n_failed"] = pp["n_failed"]
        for key, name in (("mean", "mean_mm"), ("std", "std_mm"), ("rms", "rms_mm"), ("p95", "p95_mm"),
                          ("max", "max_mm"), ("lin_rms", "linearisation_rms_mm"),
                          ("lin_max", "linearisation_max_mm")):
            df[name] = pp[key]
        with np.errstate(invalid="ignore", divide="ignore"):
            df["linearisation_rel"] = pp["lin_rms"] / pp["rms"]
        for key in ("rot_mean", "rot_p95", "rot_max"):  # mechanisms with orientation outputs
            if key in pp:
                df[f"{key}_arcsec"] = pp[key] * ARCSEC_PER_RAD
        if "p_meet" in pp:
            df["p_meet_spec"] = pp["p_meet"]
        return df


def expand_sources(a, active, fill=0.0):
    """(..., D_active) -> (..., n_sources) with ``fill`` for fixed sources."""
    out = np.full(a.shape[:-1] + (active.size,), fill, dtype=float)
    out[..., active] = a
    # an entry that is undefined for every active source (a pose with failed
    # machines) is undefined for the fixed ones too
    undefined = np.isnan(a).all(axis=-1) if a.shape[-1] else np.zeros(a.shape[:-1], bool)
    out[undefined] = np.nan
    return out


def aggregation_targets(mech):
    """Aggregation targets: every output alone, and each output group's components jointly.

    A joint target (named by the group: e.g. ``"xz"``, ``"rot"``) is the
    multivariate index of Gamboa et al. (2013) over the group's components
    *and* the poses: ``Σ_{p,k} V_pk S_pk / Σ_{p,k} V_pk``. Components of
    different groups (mm and rad) are never pooled.
    """
    singles = [(o, [k]) for k, o in enumerate(mech.output_labels)]
    return singles + [(g.joint, rows) for g, rows in mech.group_rows() if len(rows) > 1]


def _stack(a, ks):
    """(P, n_out, ...) -> (P * len(ks), ...) for the outputs ``ks``."""
    a = a[:, ks]
    return a.reshape((-1,) + a.shape[2:])


def aggregate(pp, mech, model, outputs, active, cfg) -> pd.DataFrame:
    """Workspace aggregation: variance-weighted (Gamboa et al. 2013) and plain mean.

    ``conf`` is the bootstrap half-width of the aggregate for Sobol (the same
    resamples at every pose), the mean of the per-pose half-widths for the
    other methods, and 0 for the linearised contributions (no sampling).
    """
    Z = z_quantile(cfg.conf_level)
    rows = []
    names = mech.source_names
    n = len(names)

    def emit(method, index, agg_name, val, conf, target):
        for j, src in enumerate(names):
            rows.append((model, method, target, src, index, float(val[j]), float(conf[j]), agg_name))

    targets = aggregation_targets(mech)
    norms = set(outputs) - set(mech.outputs)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Mean of empty slice", category=RuntimeWarning)
        # linearised contributions: components only (the norm is not a linear output)
        lc, lv = pp["linear_S1"], pp["linear_variance"]
        for name, ks in targets:
            if outputs[ks[0]] in norms:
                continue
            S, V = _stack(lc, ks), _stack(lv, ks)
            emit("linear", "S1", "gamboa", aggregate_gamboa(S, V), np.zeros(n), name)
            emit("linear", "S1", "mean", np.nanmean(S, axis=0), np.zeros(n), name)
        if "sobol_S1" in pp:
            good = ~np.isnan(pp["sobol_variance"][:, 0])
            for name, ks in targets:
                for index in ("S1", "ST"):
                    if not good.any():
                        nan = np.full(n, np.nan)
                        emit("sobol", index, "gamboa", nan, nan, name)
                        emit("sobol", index, "mean", nan, nan, name)
                        continue
                    S = _stack(pp[f"sobol_{index}"][good], ks)
                    Sb = _stack(pp[f"sobol_{index}_boot"][good], ks)
                    V = _stack(pp["sobol_variance"][good], ks)
                    Vb = _stack(pp["sobol_variance_boot"][good], ks)
                    gc, _ = aggregate_gamboa_bootstrap(Sb, Vb, conf_level=cfg.conf_level)
                    emit("sobol", index, "gamboa", aggregate_gamboa(S, V), expand_sources(gc, active), name)
                    mc = Z * Sb.mean(axis=0).std(axis=0, ddof=1)
                    emit("sobol", index, "mean", S.mean(axis=0), expand_sources(mc, active), name)
        if "sobol_S2" in pp and good.any():
            _aggregate_s2(pp, good, active, names, targets, cfg, rows, model)
        for method, indices in (("morris", ("mu_star", "sigma")), ("efast", ("S1", "ST")),
                                ("delta", ("delta", "S1"))):
            if f"{method}_{indices[0]}" not in pp:
                continue
            for name, ks in targets:
                for index in indices:
                    S = _stack(pp[f"{method}_{index}"], ks)
                    C = pp.get(f"{method}_{index}_conf")
                    C = _stack(C, ks) if C is not None else np.full_like(S, np.nan)
                    emit(method, index, "mean", np.nanmean(S, axis=0), np.nanmean(C, axis=0), name)
                    if method == "efast":
                        V = _stack(pp["efast_variance"], ks)
                        ok = ~np.isnan(V)
                        emit(method, index, "gamboa", aggregate_gamboa(S[ok], V[ok]), np.nanmean(C, axis=0), name)
    return pd.DataFrame(rows, columns=["model", "method", "output", "source", "index", "value", "conf",
                                       "aggregation"])


def _aggregate_s2(pp, good, active, names, targets, cfg, rows, model):
    """Second-order Sobol indices (Saltelli 2002), Gamboa-aggregated, one row per pair ``a:b``."""
    idx = np.flatnonzero(active)
    for name, ks in targets:
        S = _stack(pp["sobol_S2"][good], ks)  # (n, D, D), upper triangle
        Sb = _stack(pp["sobol_S2_boot"][good], ks)  # (n, B, D, D)
        V = _stack(pp["sobol_variance"][good], ks)
        Vb = _stack(pp["sobol_variance_boot"][good], ks)
        val = aggregate_gamboa(S, V)
        conf, _ = aggregate_gamboa_bootstrap(Sb, Vb, conf_level=cfg.conf_level)
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                rows.append((model, "sobol", name, f"{names[idx[a]]}:{names[idx[b]]}", "S2", float(val[a, b]),
                             float(conf[a, b]), "gamboa"))


def convergence_table(pp, mech, model, outputs, active, cfg) -> pd.DataFrame:
    """Aggregated Sobol indices at N/16 ... N, from sub-samples of the same design."""
    rows = []
    good = ~np.isnan(pp["sobol_variance"][:, 0])
    sizes = sorted(pp["sobol_conv"]) + [cfg.samples]
    for n in sizes:
        if n == cfg.samples:
            S1, ST, V = pp["sobol_S1"], pp["sobol_ST"], pp["sobol_variance"]
        else:
            S1, ST, V = pp["sobol_conv"][n]
            S1, ST = expand_sources(S1, active), expand_sources(ST, active)
        for name, ks in aggregation_targets(mech):
            for index, S in (("S1", S1), ("ST", ST)):
                g = aggregate_gamboa(_stack(S[good], ks), _stack(V[good], ks))
                for j, src in enumerate(mech.source_names):
                    rows.append((model, n, name, src, index, float(g[j])))
    return pd.DataFrame(rows, columns=["model", "N", "output", "source", "index", "value"])
