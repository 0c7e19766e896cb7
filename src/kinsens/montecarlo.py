"""Monte-Carlo tolerance validation through the exact kinematics (DESIGN.md §2, §4).

Each sample row is one perturbed machine. At every workspace pose the actuated
joints are held at their nominal IK values and the end-effector is computed by
the exact map of the model (closed-loop FK of the perturbed machine, or the
exact per-chain map of the chain-sum model). Outputs per pose, in mm: the error
components (``x``, ``z`` or ``x``, ``y``, ``z``) and the error norm ``norm``.

Evaluation streams over chunks of poses: a task evaluates *all* sample rows at
its poses, reduces them to per-pose statistics, and returns only those, so
memory is bounded by the chunk, not by ``n_poses × n_rows``. Sample rows are
never reordered or dropped (Sobol estimators depend on row order): a pose where
some machine cannot assemble gets NaN indices and its failures are counted.

Determinism: every per-pose result depends only on the pose, the samples (drawn
once in the parent from the study seed) and seeds spawned per pose in the
parent; reductions run along the contiguous sample axis. Results are therefore
bit-identical for any ``n_jobs``, chunk size and joblib backend.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._seed import as_seed_sequence, seed_int, spawn
from ._validation import check_choice, check_int, check_power_of_two
from .sobol import aggregate_gamboa, aggregate_gamboa_bootstrap, draw_resample_index, saltelli_indices

__all__ = ["MCConfig", "MCResult", "sample_methods", "run_monte_carlo", "linear_contributions", "WORKSPACE_METHODS",
           "POINT_METHODS"]

#: methods evaluated at every workspace pose
WORKSPACE_METHODS = ("sobol", "morris")
#: spectral / given-data methods, evaluated at the representative points
#: (SALib's eFAST analysis costs ~0.1 s per output)
POINT_METHODS = ("efast", "delta")

# named children of the study seed (fixed order: adding one never shifts the others)
_SEED_SLOTS = {"sobol": 0, "morris": 1, "efast": 2, "delta": 3, "bootstrap": 4, "pose": 5, "design": 6, "stats": 7,
               "workspace": 8, "points": 9}


def study_seeds(seed) -> dict:
    """Named, independent children of the study seed (a fixed slot each)."""
    children = spawn(seed, len(_SEED_SLOTS))
    return {k: children[i] for k, i in _SEED_SLOTS.items()}


@dataclass(frozen=True)
class MCConfig:
    """Settings of a Monte-Carlo study.

    Parameters
    ----------
    samples : int
        Base sample size N of the Saltelli design (power of 2); also the size
        of the Latin-hypercube (delta) and eFAST designs per source.
    trajectories : int
        Morris trajectories.
    morris_levels : int
    bootstrap : int
        Bootstrap resamples for confidence intervals.
    conf_level : float
    second_order : bool
    spec_mm : float or None
        Accuracy requirement on the error norm (design review).
    convergence : bool
        Also compute aggregated Sobol indices at N/16, N/8, N/4, N/2.
    n_jobs : int
    backend : str
        joblib backend name ("loky", "threading", "sequential", "dask").
    chunk_poses : int or None
        Poses per task; None chooses from the sample count (bounded memory).
    progress : bool
    """

    samples: int = 1024
    trajectories: int = 32
    morris_levels: int = 4
    bootstrap: int = 100
    conf_level: float = 0.95
    second_order: bool = False
    spec_mm: float | None = None
    convergence: bool = True
    n_jobs: int = -1
    backend: str = "loky"
    chunk_poses: int | None = None
    progress: bool = False

    def __post_init__(self):
        check_power_of_two(self.samples, "samples", "MCConfig", minimum=4)
        check_int(self.bootstrap, "bootstrap", "MCConfig", minimum=2)
        check_int(self.trajectories, "trajectories", "MCConfig", minimum=2)


def sample_methods(methods, tolerances, config: MCConfig, seeds: dict) -> dict:
    """Draw every method's design once, in the parent.

    Returns ``{method: X}`` with X of shape (n_rows, n_sources) in internal
    units (zero columns for fixed sources). Morris screens over the tolerance
    interval ``[-t, t]`` (its grid levels include the interval ends, where an
    unbounded normal has no quantile).
    """
    from SALib.sample import fast_sampler, latin
    from SALib.sample import morris as morris_sampler
    from SALib.sample import sobol as sobol_sampler

    problem = tolerances.salib_problem()
    out = {}
    for m in methods:
        s = seed_int(seeds[m])
        if m == "sobol":
            X = sobol_sampler.sample(problem, config.samples, calc_second_order=config.second_order,
                                     scramble=True, seed=s)
        elif m == "morris":
            t = tolerances.t[tolerances.active]
            box = {"num_vars": problem["num_vars"], "names": problem["names"], "bounds": [[-a, a] for a in t]}
            X = morris_sampler.sample(box, config.trajectories, num_levels=config.morris_levels, seed=s)
        elif m == "efast":
            X = fast_sampler.sample(problem, max(config.samples, 65), M=4, seed=s)
        elif m == "delta":
            X = latin.sample(problem, config.samples, seed=s)
        else:  # pragma: no cover - validated by the study loader
            raise ValueError(m)
        out[m] = np.ascontiguousarray(tolerances.expand(np.asarray(X, dtype=float)))
    return out


def linear_contributions(J, std):
    """Linearised variance contributions ``J_kj² σ_j² / Σ_j J_kj² σ_j²``.

    For a linear map with independent inputs these equal the first-order (and
    total) Sobol indices: the analytic cross-check of the Monte-Carlo study.

    Parameters
    ----------
    J : ndarray, shape (n_poses, n_outputs, n_sources)
    std : ndarray, shape (n_sources,)
        Standard deviations of the tolerances, internal units.

    Returns
    -------
    contrib : ndarray (n_poses, n_outputs, n_sources)
    variance : ndarray (n_poses, n_outputs)
        The linearised output variance ``Σ_j J_kj² σ_j²`` (mm²).
    """
    part = J**2 * np.asarray(std) ** 2
    var = part.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        contrib = np.where(var[..., None] > 0, part / var[..., None], np.nan)
    return contrib, var


# --------------------------------------------------------------------------- #
# per-chunk work (runs in workers)
# --------------------------------------------------------------------------- #
def _outputs(e):
    """(n_out, P, n) errors -> (P, n_out + 1, n) with the norm appended."""
    norm = np.sqrt(np.einsum("kpn,kpn->pn", e, e))
    return np.ascontiguousarray(np.concatenate([e, norm[None]], axis=0).transpose(1, 0, 2))


def _chunk_task(mech, model, q, J, active, methods_X, r_index, pose_seeds, cfg, conv_sizes):
    """Evaluate all sample rows at the poses ``q``; return per-pose statistics."""
    from SALib.analyze import morris as morris_analyze

    D = int(active.sum())
    res = {}
    stats_X = methods_X.get("sobol", methods_X.get("_stats"))
    e, ok = mech.error(model, q, stats_X)
    Y = _outputs(e)  # (P, n_out+1, n)
    nrm = Y[:, -1, :]
    nf = (~ok).sum(axis=1)
    res["n_failed"] = nf
    res["n_rows"] = np.full(len(q), stats_X.shape[0])
    with np.errstate(invalid="ignore"):
        res["mean"] = nrm.mean(axis=1)
        res["std"] = nrm.std(axis=1)
        res["rms"] = np.sqrt((nrm * nrm).mean(axis=1))
        res["max"] = nrm.max(axis=1)
        res["p95"] = np.percentile(nrm, 95, axis=1)
        lin = np.einsum("pks,ns->kpn", J, stats_X)
        d = e - lin
        dn = np.sqrt(np.einsum("kpn,kpn->pn", d, d))
        res["lin_rms"] = np.sqrt((dn * dn).mean(axis=1))
        res["lin_max"] = dn.max(axis=1)
        res["mean_xyz"] = e.mean(axis=2).T
        res["std_xyz"] = e.std(axis=2).T
    if cfg.spec_mm is not None:
        meets = ok & (nrm <= cfg.spec_mm)
        res["p_meet"] = meets.mean(axis=1)
        res["all_meet"] = meets.all(axis=0)  # (n,) machines meeting the spec at every pose of the chunk
    if "sobol" in methods_X:
        good = nf == 0
        Yg = np.where(good[:, None, None], Y, 0.0)
        est = saltelli_indices(Yg, D, calc_second_order=cfg.second_order, conf_level=cfg.conf_level,
                               resample_index=r_index, keep_resamples=True)
        bad = ~good
        for key in ("S1", "ST", "S1_conf", "ST_conf", "variance", "S1_boot", "ST_boot", "variance_boot"):
            a = np.array(getattr(est, key), dtype=float)
            a[bad] = np.nan
            res[f"sobol_{key}"] = a
        if cfg.second_order:
            for key in ("S2", "S2_conf", "S2_boot"):
                a = np.array(getattr(est, key), dtype=float)
                a[bad] = np.nan
                res[f"sobol_{key}"] = a
        if conv_sizes:
            n_rows_block = D + 2 if not cfg.second_order else 2 * D + 2
            conv = {}
            for n in conv_sizes:
                sub = saltelli_indices(np.ascontiguousarray(Yg[..., : n * n_rows_block]), D,
                                       calc_second_order=cfg.second_order, num_resamples=2, seed=0)
                conv[n] = (sub.S1, sub.ST, sub.variance)
            res["sobol_conv"] = conv
    if "morris" in methods_X:
        Xm = methods_X["morris"]
        em, okm = mech.error(model, q, Xm)
        Ym = _outputs(em)
        n_out = Ym.shape[1]
        mu_star = np.full((len(q), n_out, D), np.nan)
        sigma = np.full_like(mu_star, np.nan)
        conf = np.full_like(mu_star, np.nan)
        prob = {"num_vars": D, "names": [f"s{j}" for j in range(D)], "bounds": [[-1, 1]] * D}
        Xa = Xm[:, active]
        for p in range(len(q)):
            if not okm[p].all():
                continue
            for k in range(n_out):
                r = morris_analyze.analyze(prob, Xa, Ym[p, k], num_levels=cfg.morris_levels,
                                           num_resamples=cfg.bootstrap, conf_level=cfg.conf_level,
                                           seed=seed_int(pose_seeds[p]))
                mu_star[p, k], sigma[p, k], conf[p, k] = r["mu_star"], r["sigma"], r["mu_star_conf"]
        res["morris_mu_star"], res["morris_sigma"], res["morris_mu_star_conf"] = mu_star, sigma, conf
    for m in POINT_METHODS:
        if m not in methods_X:
            continue
        res.update(_point_method(m, mech, model, q, methods_X[m], active, pose_seeds, cfg))
    return res


def _point_method(m, mech, model, q, X, active, pose_seeds, cfg):
    """eFAST (SALib, one output at a time) or delta (kinsens.delta, vectorised) at the poses ``q``."""
    from SALib.analyze import fast as fast_analyze

    from .delta import delta_indices

    D = int(active.sum())
    e, ok = mech.error(model, q, X)
    Y = _outputs(e)
    n_out = Y.shape[1]
    keys = ("S1", "ST") if m == "efast" else ("delta", "S1")
    out = {f"{m}_{k}": np.full((len(q), n_out, D), np.nan) for k in keys}
    out.update({f"{m}_{k}_conf": np.full((len(q), n_out, D), np.nan) for k in keys})
    out[f"{m}_variance"] = np.full((len(q), n_out), np.nan)
    Xa = np.ascontiguousarray(X[:, active])
    prob = {"num_vars": D, "names": [f"s{j}" for j in range(D)], "bounds": [[-1, 1]] * D}
    for p in range(len(q)):
        if not ok[p].all():
            continue
        out[f"{m}_variance"][p] = Y[p].var(axis=-1)
        if m == "delta":
            # Borgonovo's delta, Plischke et al. (2013) estimator; one seed per pose
            est = delta_indices(Xa, Y[p], num_resamples=cfg.bootstrap, conf_level=cfg.conf_level,
                                seed=pose_seeds[p])
            for key in keys:
                out[f"delta_{key}"][p] = getattr(est, key)
                out[f"delta_{key}_conf"][p] = getattr(est, f"{key}_conf")
            continue
        for k in range(n_out):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # SALib warns that eFAST intervals are indicative only
                r = fast_analyze.analyze(prob, Y[p, k], M=4, num_resamples=cfg.bootstrap,
                                         conf_level=cfg.conf_level, seed=seed_int(pose_seeds[p]))
            for key in keys:
                out[f"efast_{key}"][p, k] = r[key]
                out[f"efast_{key}_conf"][p, k] = r[f"{key}_conf"]
    return out


# --------------------------------------------------------------------------- #
# driver
# --------------------------------------------------------------------------- #
class _Progress:
    """A one-line progress bar on a terminal; silent in CI, in pipes, or when quiet."""

    def __init__(self, total, label, enabled):
        self.total, self.label, self.done, self.t0 = total, label, 0, time.perf_counter()
        self.on = enabled and sys.stderr.isatty() and not os.environ.get("CI")

    def step(self, n):
        self.done += n
        if self.on:
            frac = self.done / self.total
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} poses "
                             f"{time.perf_counter() - self.t0:6.1f} s")
            if self.done >= self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()


def _chunks(n, size):
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


@dataclass(frozen=True)
class MCResult:
    """Monte-Carlo results of one model over a set of poses.

    Attributes
    ----------
    model : str
    methods : tuple of str
    sources, groups : tuple of str
    outputs : tuple of str
        Error components then ``"norm"``.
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

    def to_frame(self) -> pd.DataFrame:
        """gsa.csv rows: model, method, output, source, index, value, conf, aggregation."""
        return self.aggregated

    def poses_frame(self) -> pd.DataFrame:
        """gsa_poses.csv rows: pose, <coords>_mm, model, method, output, source, index, value, conf."""
        coords = [o for o in self.outputs if o != "norm"]
        rows = []
        pp = self.per_pose
        for (method, index), key in _INDEX_KEYS.items():
            if f"{key}" not in pp:
                continue
            val = pp[key]
            conf = pp.get(f"{key}_conf")
            for p, lab in enumerate(self.labels):
                for k, out in enumerate(self.outputs):
                    if index in ("S1", "ST") and method == "linear" and out == "norm":
                        continue
                    if k >= val.shape[1]:
                        continue
                    for j, src in enumerate(self.sources):
                        rows.append((lab, *self.points[p], self.model, method, out, src, index, val[p, k, j],
                                     np.nan if conf is None else conf[p, k, j]))
        cols = ["pose", *[f"{c}_mm" for c in coords], "model", "method", "output", "source", "index", "value", "conf"]
        return pd.DataFrame(rows, columns=cols)

    def errors_frame(self) -> pd.DataFrame:
        """errors.csv rows: one per pose."""
        pp = self.per_pose
        coords = [o for o in self.outputs if o != "norm"]
        df = pd.DataFrame({"pose": self.labels})
        for c, col in zip(coords, np.asarray(self.points).T):
            df[f"{c}_mm"] = col
        df["model"] = self.model
        df["n_samples"] = pp["n_rows"]
        df["n_failed"] = pp["n_failed"]
        for key, name in (("mean", "mean_mm"), ("std", "std_mm"), ("rms", "rms_mm"), ("p95", "p95_mm"),
                          ("max", "max_mm"), ("lin_rms", "linearisation_rms_mm"),
                          ("lin_max", "linearisation_max_mm")):
            df[name] = pp[key]
        with np.errstate(invalid="ignore", divide="ignore"):
            df["linearisation_rel"] = pp["lin_rms"] / pp["rms"]
        if "p_meet" in pp:
            df["p_meet_spec"] = pp["p_meet"]
        return df


# (method, index) -> per_pose key
_INDEX_KEYS = {
    ("linear", "S1"): "linear_S1",
    ("sobol", "S1"): "sobol_S1", ("sobol", "ST"): "sobol_ST",
    ("morris", "mu_star"): "morris_mu_star", ("morris", "sigma"): "morris_sigma",
    ("efast", "S1"): "efast_S1", ("efast", "ST"): "efast_ST",
    ("delta", "delta"): "delta_delta", ("delta", "S1"): "delta_S1",
}


def _expand_sources(a, active, fill=0.0):
    """(..., D_active) -> (..., n_sources) with ``fill`` for fixed sources."""
    out = np.full(a.shape[:-1] + (active.size,), fill, dtype=float)
    out[..., active] = a
    # an entry that is undefined for every active source (a pose with failed
    # machines) is undefined for the fixed ones too
    undefined = np.isnan(a).all(axis=-1) if a.shape[-1] else np.zeros(a.shape[:-1], bool)
    out[undefined] = np.nan
    return out


def _merge(parts):
    out = {}
    for key in parts[0]:
        if key == "all_meet":
            out[key] = np.logical_and.reduce([p[key] for p in parts])
        elif key == "sobol_conv":
            out[key] = {n: tuple(np.concatenate([p[key][n][i] for p in parts]) for i in range(3))
                        for n in parts[0][key]}
        else:
            out[key] = np.concatenate([p[key] for p in parts])
    return out


def _z(conf_level):
    from scipy.stats import norm

    return float(norm.ppf(0.5 + conf_level / 2))


def run_monte_carlo(mech, model, q, tolerances, methods, config: MCConfig, seed, *, labels, points,
                    samples: dict | None = None, label: str = "") -> MCResult:
    """Sample, evaluate through the exact map of ``model``, and analyse.

    Parameters
    ----------
    mech : Mechanism
    model : {"chain-sum", "closed-loop"}
    q : ndarray, shape (n_poses, n_joints)
    tolerances : ToleranceSet
    methods : sequence of str
        Any of "sobol", "morris", "efast", "delta".
    config : MCConfig
    seed : int, SeedSequence or None
        The study seed; every sample and bootstrap index is derived from it.
    labels, points : pose labels and nominal positions (mm)
    samples : dict, optional
        Pre-drawn designs from :func:`sample_methods` (so several models share
        the same machines); drawn here if omitted.
    """
    from joblib import Parallel, delayed, parallel_config

    t0 = time.perf_counter()
    for m in methods:
        check_choice(m, WORKSPACE_METHODS + POINT_METHODS, "methods", "run_monte_carlo")
    seeds = study_seeds(seed)
    active = tolerances.active
    D = int(active.sum())
    X = dict(samples) if samples is not None else sample_methods(methods, tolerances, config, seeds)
    X = {m: X[m] for m in methods}
    if "sobol" not in X:
        X["_stats"] = tolerances.sample(config.samples, np.random.default_rng(seeds["stats"]))
    r_index = draw_resample_index(config.samples, config.bootstrap, seed=seeds["bootstrap"]) if "sobol" in X else None
    pose_seeds = spawn(seeds["pose"], len(q))
    J = mech.jacobian(model, q)
    conv_sizes = []
    if config.convergence and "sobol" in X:
        conv_sizes = [config.samples // 2**k for k in (4, 3, 2, 1) if config.samples // 2**k >= 16]
    rows = sum(x.shape[0] for x in X.values())
    size = config.chunk_poses or max(1, int(2**21 // rows))
    chunks = _chunks(len(q), size)
    progress = _Progress(len(q), f"{label or model}", config.progress)
    tasks = (delayed(_chunk_task)(mech, model, q[c], J[c], active, X, r_index, pose_seeds[c], config, conv_sizes)
             for c in chunks)
    parts = []
    # parallel_config (not Parallel(backend=...)) so that joblib registers its
    # external dask backend; the generator keeps the chunk order
    with parallel_config(backend=config.backend, n_jobs=config.n_jobs):
        for c, part in zip(chunks, Parallel(return_as="generator")(tasks)):
            parts.append(part)
            progress.step(c.stop - c.start)
    pp = _merge(parts)

    # expand index arrays to all sources
    for key in list(pp):
        if key.endswith(("_S1", "_ST", "_conf", "_mu_star", "_sigma", "_delta")) and pp[key].ndim == 3:
            pp[key] = _expand_sources(pp[key], active)
    std = tolerances.std
    contrib, lin_var = linear_contributions(J, std)
    pp["linear_S1"] = contrib
    pp["linear_variance"] = lin_var

    outputs = tuple(mech.outputs) + ("norm",)
    agg = _aggregate(pp, mech, model, outputs, active, config)
    conv = None
    if conv_sizes:
        conv = _convergence(pp, mech, model, outputs, active, config)
    all_meet = float(pp["all_meet"].mean()) if "all_meet" in pp else None
    return MCResult(model, tuple(methods), mech.source_names, tuple(mech.groups), outputs, tuple(labels),
                    np.asarray(points), pp, agg, conv, all_meet,
                    {m: x.shape[0] for m, x in X.items()}, time.perf_counter() - t0)


def _targets(outputs):
    """Aggregation targets: every output alone, and the error components jointly.

    The joint target (named e.g. ``"xz"``) is the multivariate index of
    Gamboa et al. (2013) over the components *and* the poses:
    ``Σ_{p,k} V_pk S_pk / Σ_{p,k} V_pk``.
    """
    comps = [k for k, o in enumerate(outputs) if o != "norm"]
    return [(o, [k]) for k, o in enumerate(outputs)] + [("".join(outputs[k] for k in comps), comps)]


def _stack(a, ks):
    """(P, n_out, ...) -> (P * len(ks), ...) for the outputs ``ks``."""
    a = a[:, ks]
    return a.reshape((-1,) + a.shape[2:])


def _aggregate(pp, mech, model, outputs, active, cfg) -> pd.DataFrame:
    """Workspace aggregation: variance-weighted (Gamboa et al. 2013) and plain mean.

    ``conf`` is the bootstrap half-width of the aggregate for Sobol (the same
    resamples at every pose), the mean of the per-pose half-widths for the
    other methods, and 0 for the linearised contributions (no sampling).
    """
    Z = _z(cfg.conf_level)
    rows = []
    names = mech.source_names
    n = len(names)

    def emit(method, index, agg_name, val, conf, target):
        for j, src in enumerate(names):
            rows.append((model, method, target, src, index, float(val[j]), float(conf[j]), agg_name))

    targets = _targets(outputs)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Mean of empty slice", category=RuntimeWarning)
        # linearised contributions: components only (the norm is not a linear output)
        lc, lv = pp["linear_S1"], pp["linear_variance"]
        for name, ks in targets:
            if outputs[ks[0]] == "norm":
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
                    emit("sobol", index, "gamboa", aggregate_gamboa(S, V), _expand_sources(gc, active), name)
                    mc = Z * Sb.mean(axis=0).std(axis=0, ddof=1)
                    emit("sobol", index, "mean", S.mean(axis=0), _expand_sources(mc, active), name)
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


def _convergence(pp, mech, model, outputs, active, cfg) -> pd.DataFrame:
    """Aggregated Sobol indices at N/16 ... N, from sub-samples of the same design."""
    rows = []
    good = ~np.isnan(pp["sobol_variance"][:, 0])
    sizes = sorted(pp["sobol_conv"]) + [cfg.samples]
    for n in sizes:
        if n == cfg.samples:
            S1, ST, V = pp["sobol_S1"], pp["sobol_ST"], pp["sobol_variance"]
        else:
            S1, ST, V = pp["sobol_conv"][n]
            S1, ST = _expand_sources(S1, active), _expand_sources(ST, active)
        for name, ks in _targets(outputs):
            for index, S in (("S1", S1), ("ST", ST)):
                g = aggregate_gamboa(_stack(S[good], ks), _stack(V[good], ks))
                for j, src in enumerate(mech.source_names):
                    rows.append((model, n, name, src, index, float(g[j])))
    return pd.DataFrame(rows, columns=["model", "N", "output", "source", "index", "value"])
