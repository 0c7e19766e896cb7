"""The study pipeline: :class:`Study` (what to compute) -> :meth:`Study.run` ->
:class:`StudyResult` (frames, figures) -> :meth:`StudyResult.write` (a report folder).

Stages, in order (each timed in :attr:`StudyResult.timings`): ``prepare``
(mechanism, workspace, points, tolerances), ``deterministic`` (the paper's
indices), ``design`` (precision design, deterministic and Monte-Carlo),
``monte_carlo`` (global sensitivity through the exact kinematics), ``compare``
(rankings, agreement, verdict, design review), ``allocation`` (with an
``[allocation]`` table: the cheapest tolerances that meet the spec); then, only when writing,
``figures`` and ``report``. Computing writes nothing; writing goes through
:class:`kinsens.output.OutputFolder`, which never replaces anything kinsens
did not write.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from kinsens._validation import StudyError
from kinsens.compare.ranking import agreement, auto_vital
from kinsens.compare.scores import design_review, rankings, scores_frame, vital_verdict
from kinsens.indices.design import deterministic_design, monte_carlo_design
from kinsens.indices.paper import compute_indices
from kinsens.mechanisms import SingularPoseError, UnreachableError
from kinsens.montecarlo import (
    POINT_METHODS,
    WORKSPACE_METHODS,
    MCConfig,
    run_monte_carlo,
    sample_methods,
)
from kinsens.mechanisms import Mechanism
from kinsens.montecarlo.checkpoint import Checkpoint, study_key
from kinsens.montecarlo.workers import Warmup
from kinsens.output import MIN_FREE_BYTES, REPORT_MARKER, OutputFolder, versions
from kinsens import __version__
from kinsens._validation import API_ORIGIN
from kinsens.study.spec import StudySpec
from kinsens.study.tolerances import ToleranceSet
from kinsens.study.workspace import Workspace
from kinsens.seeds import study_seeds
from kinsens.study.tolerances import tolerance_set
from kinsens.study.workspace import from_points, joint_space, paper13, task_box

__all__ = ["Study", "StudyResult", "load_study", "prepare", "run_study", "write_outputs"]

SCHEMA_VERSION = 2  # docs/outputs.md
CSV_FLOAT_FORMAT = "%.10g"  # 10 significant digits (docs/outputs.md)
#: per-pose tables that grow as poses x outputs x sources x indices: written gzip-compressed
COMPRESSED = frozenset({"gsa_poses"})


def csv_name(key: str) -> str:
    """File name of the frame ``key`` in a report folder."""
    return f"{key}.csv.gz" if key in COMPRESSED else f"{key}.csv"


@dataclass
class StudyResult:
    """A computed study: its inputs, typed results and every output table.

    Attributes
    ----------
    spec : StudySpec
        The validated study.
    mechanism, workspace, points, tolerances
        Built from the spec (``workspace`` and ``points`` are
        :class:`~kinsens.study.workspace.Workspace` objects).
    frames : dict of str -> DataFrame
        Every CSV of the report, keyed by file stem (``indices``, ``gsa``,
        ``ranking``, ``verdict``, ``precision_design``, ...; docs/outputs.md).
    results : dict
        Typed results: ``("indices", model)`` -> IndexResult,
        ``("design", model, evaluation)`` -> design result,
        ``("mc", model, "workspace" | "points")`` -> MCResult.
    timings : dict of str -> float
        Wall time of every stage, s.
    """

    spec: StudySpec
    mechanism: Mechanism
    workspace: Workspace
    points: Workspace
    tolerances: ToleranceSet
    vital_mask: np.ndarray | None = None
    results: dict = field(default_factory=dict)
    frames: dict = field(default_factory=dict)
    figure_files: dict = field(default_factory=dict)
    mc_config: MCConfig | None = None
    quick: bool = False
    mc_design_samples: int | None = None
    t0: float = 0.0
    wall_time_s: float = 0.0
    #: wall time of the whole run, figures and report included (s; None until written): manifest total_time_s
    total_time_s: float | None = None
    timings: dict = field(default_factory=dict)
    out: Path | None = None
    summary_text: str = ""

    def figures(self) -> dict:
        """Every figure of the study as a matplotlib Figure, keyed by file stem (nothing is written)."""
        from kinsens.report.figures import study_figures

        return study_figures(self)

    def write(self, out, *, figures: bool = True, quiet: bool = True) -> Path:
        """Write the report folder ``out``: the same files (and CSV bytes) as ``kinsens run --out``.

        Refused (:class:`kinsens.output.OutputError`) if ``out`` holds anything
        kinsens did not write; see :mod:`kinsens.output`.
        """
        with OutputFolder(out, log=None if quiet else print) as dest:
            self.out = write_outputs(self, dest, figures=figures, log=_progress_log(not quiet))
        return self.out


class Study:
    """A study to run: from a study file (:func:`load_study`) or from Python objects.

    Parameters
    ----------
    mechanism : Mechanism or dict
        A mechanism instance (e.g. ``kinsens.mechanisms.PAR2(La=400.0)``) or the
        ``[mechanism]`` table as a dict (``{"type": "par2", "La": 400.0, ...}``).
    workspace, tolerances : dict
        The ``[workspace]`` and ``[tolerances]`` tables (mm, deg).
    points, analysis, design, allocation, robustness, run : dict, optional
        The other tables of a study file; defaults as in a file (``allocation`` and
        ``robustness`` only run when given).
    calibration : dict, optional
        The ``[calibration]`` table (docs/calibration.md): identifiability, simulated calibration, and with
        the ``sobol`` method the Sobol indices of the residual (``frames["calibration_gsa"]``).
    name : str
        Names the output folder when written by the CLI.
    seed : int

    Every argument is validated like the study file, and messages name the
    argument (``The 'analysis["samples"]' argument of kinsens.Study must ...``).
    """

    def __init__(self, *, mechanism, workspace: dict, tolerances: dict, points: dict | None = None,
                 analysis: dict | None = None, design: dict | None = None, run: dict | None = None,
                 name: str = "study", seed: int = 0, description: str = "", calibration: dict | None = None,
                 allocation: dict | None = None, robustness: dict | None = None):
        from kinsens.study.spec import spec_from_table

        instance = None
        if isinstance(mechanism, Mechanism):
            instance, mechanism = mechanism, {"type": mechanism.name}
        raw = {"study": {"name": name, "seed": seed, "description": description}, "mechanism": mechanism,
               "workspace": workspace, "tolerances": tolerances}
        for key, table in (("points", points), ("analysis", analysis), ("design", design), ("run", run),
                           ("calibration", calibration), ("allocation", allocation),
                           ("robustness", robustness)):
            if table is not None:
                raw[key] = table
        text = json.dumps(raw, indent=1, sort_keys=True, default=repr)
        if instance is not None:
            text += f"\n# mechanism instance: {instance.describe()}\n"
        self.spec = spec_from_table(raw, API_ORIGIN, text, mechanism=instance)

    @classmethod
    def from_spec(cls, spec: StudySpec) -> Study:
        self = cls.__new__(cls)
        self.spec = spec
        return self

    def __repr__(self) -> str:
        return f"<kinsens.Study {self.spec.name!r}: {self.spec.mechanism_type}, models {list(self.spec.models)}, " \
               f"methods {list(self.spec.methods)}>"

    def run(self, *, n_jobs=None, backend=None, scheduler=None, samples=None, quick: bool = False,
            progress: bool = False, checkpoint=None) -> StudyResult:
        """Compute every stage; write nothing.

        Parameters
        ----------
        n_jobs, backend, scheduler : optional
            Override the study's ``[run]`` settings (joblib backend ``loky``,
            ``threading``, ``sequential`` or ``dask``).
        samples : int, optional
            Override ``[analysis] samples`` (a power of 2).
        quick : bool
            Reduced sample sizes (N <= 256), for smoke tests.
        progress : bool
            Progress bar on a terminal.
        checkpoint : path, optional
            A folder for the Monte-Carlo stage's finished pose ranges: a run
            killed part-way resumes from them (bit-identical results). Without
            it nothing is written.
        """
        t0 = time.perf_counter()
        cfg = mc_config(self.spec, n_jobs=n_jobs, backend=backend, samples=samples, quick=quick, progress=progress)
        ckpt = None
        if checkpoint is not None:
            ckpt = Checkpoint(checkpoint, study_key(self.spec, cfg, __version__))
        return _compute(self.spec, cfg, t0, quick=quick, scheduler=scheduler, checkpoint=ckpt)


def load_study(path) -> Study:
    """Read and validate a study file (TOML); :class:`kinsens.StudyError` names the file and key."""
    from kinsens.study.spec import load_study as load_spec

    return Study.from_spec(load_spec(path))


def prepare(spec) -> StudyResult:
    """Build mechanism, workspace, points and tolerances; StudyError on failure."""
    mech = spec.build_mechanism()
    seeds = study_seeds(spec.seed)
    w, p = spec.workspace, spec.points
    try:
        if not mech.task_space:
            ws = joint_space(mech, grid=w["grid"], samples=w["samples"], seed=seeds["workspace"], prefix="w")
        elif "poses" in w:
            ws = from_points(mech, w["poses"], prefix="w")
        else:
            ws = task_box(mech, w["ranges"], grid=w.get("grid"), samples=w.get("samples"), fixed=w["fixed"],
                          quadrature=w["quadrature"], seed=seeds["workspace"])
    except (UnreachableError, SingularPoseError) as exc:
        raise StudyError(spec.path, "workspace", f"is not reachable: {exc}") from None
    try:
        if not mech.task_space:
            points = joint_space(mech, samples=p["samples"], seed=seeds["points"], prefix="P")
        elif "poses" in p:
            points = from_points(mech, p["poses"])
        elif "layout" in p:
            points = from_points(mech, paper13(w["x"], w["z"]))
        else:  # quasi-random points in the workspace box
            box = task_box(mech, w["ranges"], samples=p["samples"], fixed=w["fixed"], seed=seeds["points"]) \
                if "ranges" in w else ws
            points = from_points(mech, box.points[: p["samples"]])
    except (UnreachableError, SingularPoseError) as exc:
        raise StudyError(spec.path, "points", f"is not reachable: {exc}") from None
    for section, poses in (("workspace", ws), ("points", points)):  # here, so that --dry-run refuses it too
        for model in spec.models:
            try:
                mech.jacobian(model, poses.q)
            except SingularPoseError as exc:
                raise StudyError(spec.path, section, f"has a singular pose ({model} model), where the error "
                                 f"Jacobian of the paper's indices does not exist: {exc}") from None
    t = spec.tolerances
    tol = tolerance_set(mech.sources, linear=t["linear"], angular=t["angular"], distribution=t["distribution"],
                        k=t["k"], overrides=t["sources"])
    if not tol.active.any():
        raise StudyError(spec.path, "tolerances", "every tolerance is zero: there is nothing to analyse.")
    ctx = StudyResult(spec, mech, ws, points, tol)
    ctx.frames["poses"] = poses_frame(mech, ws, points)
    return ctx


def poses_frame(mech, ws, points) -> pd.DataFrame:
    """poses.csv: every workspace pose and representative point, by label, with its task coordinates and, for a
    mechanism posed in joint space (a serial arm), its joint values (revolute in deg, prismatic in mm), the pose
    to set on the machine to find a reported pose again."""
    rows = []
    cols = mech.task_columns()
    units = getattr(mech, "joint_units", None) if not mech.task_space else None
    for name, s in (("workspace", ws), ("points", points)):
        f = pd.DataFrame({"set": name, "pose": list(s.labels)})
        P = np.asarray(s.points, dtype=float)
        for j, (c, k) in enumerate(cols):
            f[c] = P[:, j] * k
        if units is not None:
            Q = np.asarray(s.q, dtype=float)
            for j, (joint, u) in enumerate(zip(mech.joint_names, units)):
                f[f"q_{joint}_deg" if u == "rad" else f"q_{joint}_mm"] = np.degrees(Q[:, j]) if u == "rad" else Q[:, j]
        rows.append(f)
    return pd.concat(rows, ignore_index=True)


def _deterministic(ctx: StudyResult) -> None:
    spec, mech = ctx.spec, ctx.mechanism
    frames = []
    undefined = []
    for model in spec.models:
        res = compute_indices(mech, model, ctx.workspace.q, ctx.workspace.weights)
        ctx.results[("indices", model)] = res
        frames.append(res.to_frame())
        undefined.append(res.undefined_frame())
    ctx.frames["indices"] = pd.concat(frames, ignore_index=True)
    if any(len(u) for u in undefined):  # Se's denominator vanished somewhere: counted, never divided
        ctx.frames["undefined"] = pd.concat([u for u in undefined if len(u)], ignore_index=True)


def _vital(ctx: StudyResult) -> np.ndarray:
    """The claimed vital set as a mask.

    ``"auto"`` is the paper's method: the top ``vital_k`` sources of each unit
    group by ``||G||`` of the chain-sum model (the paper's model).
    """
    spec, mech = ctx.spec, ctx.mechanism
    names = list(mech.source_names)
    if spec.vital != "auto":
        return np.isin(names, spec.vital)
    model = "chain-sum" if ("indices", "chain-sum") in ctx.results else spec.models[0]
    res = ctx.results[("indices", model)]
    groups = dict(zip(names, mech.groups))
    sizes = {g: int((mech.groups == g).sum()) for g in set(mech.groups)}
    k = {g: min(spec.vital_k, n) for g, n in sizes.items()}
    chosen = auto_vital(dict(zip(names, res.G_norm)), groups, k)
    return np.isin(names, chosen)


def _compare(ctx: StudyResult, light: bool = False) -> None:
    """Rankings, agreement, vital sets and verdict, (with spec_mm) the design review, and the tolerance stack.

    ``light``: rankings, vital sets and verdict only (the robustness stage's reruns judge nothing else).
    """
    spec, mech = ctx.spec, ctx.mechanism
    groups = dict(zip(mech.source_names, mech.groups))
    joint = mech.output_groups[0].joint  # the position group's joint target (xz, xyz)
    scores = scores_frame(ctx.frames["indices"], ctx.frames.get("gsa"), joint)
    ranked = rankings(scores, groups)
    ctx.frames["ranking"] = ranked
    claimed = [n for n, v in zip(mech.source_names, ctx.vital_mask) if v]
    if not light:
        ctx.frames["agreement"] = agreement(ranked[["model", "method", "source", "score", "conf"]], len(claimed))
    # G/VG: top k_g per unit group; every other method: the smallest set holding vital_share of its total
    from kinsens.compare.scores import VITAL_SHARE, vital_sets

    share = getattr(spec, "vital_share", None) or VITAL_SHARE
    members = vital_sets(ranked, claimed, groups, share)
    ctx.frames["vital_sets"] = members
    ctx.frames["verdict"] = vital_verdict(ranked, claimed, groups, share, members=members)
    if light:
        return
    mc = {m: ctx.results[("mc", m, "workspace")] for m in spec.models if ("mc", m, "workspace") in ctx.results}
    if spec.spec_mm is not None and mc:
        from kinsens.compare.capability import capability_frame

        review, contrib = design_review(mc, spec.spec_mm, spec.conf_level)
        ctx.frames["design_review"] = review
        ctx.frames["contributors"] = contrib
        ctx.frames["capability"] = capability_frame(mc, spec.spec_mm, dict(spec.direction_spec_mm))
    # worst case, RSS and Monte-Carlo side by side, per model and workspace pose
    from kinsens.compare.stack import tolerance_stack

    err = ctx.frames.get("errors")
    groups_out = getattr(mech, "output_groups", None) or ()
    pos = next((g.outputs for g in groups_out if g.unit == "mm"), tuple(mech.outputs))
    rows = [k for k, o in enumerate(mech.outputs) if o in pos]  # position outputs (mm) only
    if mech.name == "par2":  # the paper's claims about its Figs. 6-9 (compare/claims.py)
        from kinsens.compare.claims import applies, check_claims

        if applies(ctx.frames["indices"]):
            ctx.frames["claims"] = check_claims(ctx.frames["indices"])
    ctx.frames["tolerance_stack"] = pd.concat(
        [tolerance_stack(ctx.results[("indices", m)].J[:, rows, :], ctx.tolerances.t, ctx.workspace.labels,
                         [mech.outputs[k] for k in rows], m, None if err is None else err[err["model"] == m])
         for m in spec.models], ignore_index=True)


def _design(ctx: StudyResult, monte_carlo: bool, n_samples: int) -> None:
    spec, mech, pts = ctx.spec, ctx.mechanism, ctx.points
    design, points = [], []
    for model in spec.models:
        res = [deterministic_design(mech, model, pts.q, ctx.tolerances.t, ctx.vital_mask, spec.reduce_factor,
                                    pts.labels, pts.points)]
        if monte_carlo:
            res.append(monte_carlo_design(mech, model, pts.q, ctx.tolerances, ctx.vital_mask, spec.reduce_factor,
                                          pts.labels, pts.points, n_samples=n_samples,
                                          seed=study_seeds(spec.seed)["design"]))
        for r in res:
            ctx.results[("design", model, r.evaluation)] = r
            design.append(r.to_frame())
            points.append(r.points_frame(mech.task_columns()))
    ctx.frames["precision_design"] = pd.concat(design, ignore_index=True)
    ctx.frames["points"] = pd.concat(points, ignore_index=True)


def mc_config(spec, *, n_jobs=None, backend=None, samples=None, quick=False, progress=False) -> MCConfig:
    """The Monte-Carlo settings of a study, with command-line overrides.

    ``quick`` caps the sample sizes (N <= 256, 20 bootstrap resamples, 8
    Morris trajectories) for smoke tests and CI.
    """
    from kinsens.resources import cap_n_jobs

    n = samples if samples is not None else spec.samples
    boot, traj = spec.bootstrap, spec.trajectories
    if quick:
        n, boot, traj = min(n, 256), min(boot, 20), min(traj, 8)
    backend = backend or spec.backend
    jobs = n_jobs if n_jobs is not None else spec.n_jobs
    capped, warning = cap_n_jobs(jobs, backend)
    if warning:  # more local workers than cores: capped (a dask cluster takes its own size)
        warnings.warn(f"{spec.path}: {warning}", stacklevel=3)
        jobs = capped
    return MCConfig(samples=n, trajectories=traj, morris_levels=spec.morris_levels, bootstrap=boot,
                    conf_level=spec.conf_level, second_order=spec.second_order, spec_mm=spec.spec_mm,
                    spec_arcsec=spec.spec_arcsec, direction_spec_mm=spec.direction_spec_mm,
                    convergence=spec.convergence, n_jobs=jobs, backend=backend,
                    chunk_poses=spec.chunk_poses, progress=progress)


def _monte_carlo(ctx: StudyResult, cfg: MCConfig, checkpoint=None) -> None:
    spec, mech = ctx.spec, ctx.mechanism
    seeds = study_seeds(spec.seed)
    gsa, poses, errors, conv = [], [], [], []
    for where, methods, ws in (("workspace", [m for m in spec.methods if m in WORKSPACE_METHODS], ctx.workspace),
                               ("points", [m for m in spec.methods if m in POINT_METHODS], ctx.points)):
        if not methods:
            continue
        X = sample_methods(methods, ctx.tolerances, cfg, seeds)  # the same machines for every model
        for model in spec.models:
            res = run_monte_carlo(mech, model, ws.q, ctx.tolerances, methods, cfg, spec.seed, labels=ws.labels,
                                  points=ws.points, samples=X, label=f"monte-carlo {model} ({where})",
                                  checkpoint=checkpoint, job=f"{model}-{where}")
            ctx.results[("mc", model, where)] = res
            agg = res.to_frame().assign(poses=where)
            gsa.append(agg)
            poses.append(res.poses_frame())
            if where == "workspace":
                errors.append(res.errors_frame())
                if res.convergence is not None:
                    conv.append(res.convergence)
    if gsa:
        ctx.frames["gsa"] = pd.concat(gsa, ignore_index=True)
        ctx.frames["gsa_poses"] = pd.concat(poses, ignore_index=True)
    if errors:
        ctx.frames["errors"] = pd.concat(errors, ignore_index=True)
    if conv:
        ctx.frames["convergence"] = pd.concat(conv, ignore_index=True)


def _calibration(ctx: StudyResult, cal: dict) -> None:
    """Identifiability of the sources from a measurement, and a simulated calibration (docs/calibration.md).

    ``cal``: the validated ``[calibration]`` table: ``measure`` ("pose" |
    "position"), ``poses`` ("workspace" or a number of measurement poses drawn
    from the study seed), ``noise_mm``, ``noise_arcsec``, optional
    ``sweep_poses`` and ``sweep_noise``.
    """
    from kinsens.calibration import (analyse, calibration_shares, calibration_sweep, calibration_verdict,
                                     simulate_calibration)
    from kinsens.mechanisms.base import ARCSEC_PER_RAD

    spec, mech, ws = ctx.spec, ctx.mechanism, ctx.workspace
    seeds = study_seeds(spec.seed)
    rng = np.random.default_rng(seeds["calibration"])
    if cal["poses"] == "workspace":
        qm = ws.q
    elif mech.task_space:  # a parallel machine is measured at poses of its workspace
        n = min(int(cal["poses"]), len(ws.q))
        qm = ws.q[np.sort(rng.choice(len(ws.q), size=n, replace=False))]
    else:
        qm = mech.sample_poses(int(cal["poses"]), rng)
    noise = {"noise_mm": cal["noise_mm"], "noise_rad": cal["noise_arcsec"] / ARCSEC_PER_RAD}
    n_machines = ctx.mc_design_samples or spec.mc_samples
    dp = ctx.tolerances.sample(min(n_machines, 512) if ctx.quick else n_machines, rng)
    ident, summ, verdict, spectrum, sweep, gsa = [], [], [], [], [], []
    for model in spec.models:
        idf = analyse(mech, qm, cal["measure"], scale=ctx.tolerances, model=model, **noise)
        if idf.row_limited:
            raise StudyError(spec.path, "calibration", f"gives {len(qm)} measurement poses x {idf.n_rows // len(qm)} "
                             f"measured outputs = {idf.n_rows} equations for {int(idf.active.sum())} toleranced "
                             "sources: too few to tell what is identifiable (the rank is limited by the rows). "
                             "Give more poses.", key="poses")
        ident.append(idf.to_frame().assign(model=model))
        spectrum.append(idf.spectrum_frame().assign(model=model))
        try:
            res = simulate_calibration(mech, qm, ws.q, dp, measure=cal["measure"], seed=rng, identifiability=idf,
                                       scale=ctx.tolerances, model=model, **noise)
        except ValueError as exc:  # e.g. no more equations than identifiable parameters
            raise StudyError(spec.path, "calibration", f"cannot be simulated: {exc}", key="poses") from None
        ctx.results[("calibration", model)] = res
        summ.append(res.summary().assign(model=model))
        shares = calibration_shares(mech, qm, ws.q, measure=cal["measure"], identifiability=idf,
                                    scale=ctx.tolerances, model=model, **noise)
        for g in mech.output_groups:
            verdict.append(calibration_verdict(shares, g.name).assign(model=model, group=g.name))
        if "sobol" in spec.methods:  # what still matters after calibrating: Sobol indices of the residual
            gsa.append(_residual_sobol(ctx, cal, qm, idf, model, noise).frame.assign(model=model))
        if cal.get("sweep_poses"):
            try:
                sweep.append(calibration_sweep(mech, ws.q, dp[:256], n_poses=tuple(cal["sweep_poses"]),
                                               noise_factors=tuple(cal.get("sweep_noise", (0.5, 1.0, 2.0))),
                                               measure=cal["measure"], seed=rng, scale=ctx.tolerances, model=model,
                                               sample_poses=_sweep_sampler(ctx), **noise).assign(model=model))
            except ValueError as exc:  # e.g. a pose count too small to identify anything
                if isinstance(exc, StudyError):
                    raise
                raise StudyError(spec.path, "calibration", f"sweep_poses cannot be simulated: {exc}",
                                 key="sweep_poses") from None

    def first(frames, lead):
        f = pd.concat(frames, ignore_index=True)
        return f[lead + [c for c in f.columns if c not in lead]]

    ctx.frames["identifiability"] = first(ident, ["model"])
    ctx.frames["calibration_singular_values"] = first(spectrum, ["model"])
    ctx.frames["calibration"] = first(summ, ["model"])
    ctx.frames["calibration_verdict"] = first(verdict, ["model", "group"])
    if sweep:
        ctx.frames["calibration_sweep"] = first(sweep, ["model"])
    if gsa:
        ctx.frames["calibration_gsa"] = first(gsa, ["model"])


#: largest residual-Sobol design (machines x inputs, float64 values) the calibration stage builds: 1 GiB
MAX_RESIDUAL_DESIGN_FLOATS = 2**27


def _residual_sobol(ctx: StudyResult, cal: dict, qm, idf, model: str, noise: dict):
    """Sobol indices of the error before and after calibration, the measurement noise as one group
    (:func:`kinsens.calibration.residual.residual_sobol`), from the study seed's ``calibration_gsa`` slot:
    the same machines and noise draws for every model."""
    from kinsens.calibration.residual import residual_sobol

    spec, cfg = ctx.spec, ctx.mc_config
    n = cal.get("samples") or cfg.samples
    if ctx.quick:  # a reduced run: at most the Monte-Carlo N (itself <= 256)
        n = min(n, cfg.samples)
    n_act = int(ctx.tolerances.active.sum())
    n_noise = idf.n_rows
    floats = n * (n_act + 3) * (n_act + n_noise)
    if floats > MAX_RESIDUAL_DESIGN_FLOATS:
        raise StudyError(spec.path, "calibration", f"asks for a residual Sobol design of {n} x {n_act + 3} machines "
                         f"x {n_act + n_noise} inputs ({n_act} sources, {n_noise} noise coordinates) = "
                         f"{floats * 8 / 2**30:.1f} GiB, above the 1 GiB bound. Lower 'samples' (or the "
                         "measurement poses).", key="samples")
    backend = "loky" if cfg.backend == "dask" else cfg.backend  # runs before the dask client exists
    res = residual_sobol(ctx.mechanism, qm, ctx.workspace.q, ctx.tolerances, samples=n, measure=cal["measure"],
                         seed=study_seeds(spec.seed)["calibration_gsa"], bootstrap=cfg.bootstrap,
                         conf_level=cfg.conf_level, identifiability=idf, model=model, n_jobs=cfg.n_jobs,
                         backend=backend, **noise)
    ctx.results[("calibration_gsa", model)] = res
    return res


def _sweep_sampler(ctx: StudyResult):
    """How the calibration sweep draws N measurement poses: joint space within the limits (serial arms), or
    scrambled Sobol' points in the workspace box (task-space machines; StudyError if the workspace has no box
    or a point is unreachable)."""
    mech, w = ctx.mechanism, ctx.spec.workspace
    if not mech.task_space:
        return None
    if "ranges" not in w:
        raise StudyError(ctx.spec.path, "calibration", "sweep_poses draws measurement poses in the workspace box, "
                         "and this workspace is a list of poses: give [workspace] ranges, or drop sweep_poses.",
                         key="sweep_poses")

    def sample(n, seed):
        try:
            return task_box(mech, w["ranges"], samples=n, fixed=w["fixed"], seed=seed).q
        except (UnreachableError, SingularPoseError) as exc:
            raise StudyError(ctx.spec.path, "calibration", f"sweep_poses: a measurement pose drawn in the "
                             f"workspace box is not reachable: {exc}", key="sweep_poses") from None

    return sample


def _allocation(ctx: StudyResult) -> None:
    """The cheapest tolerances that meet the spec, verified on the exact model (docs/allocation.md)."""
    from kinsens.compare.allocation import AllocationSettings, allocate
    from kinsens.study.spec import allocation_arrays

    spec, mech, al = ctx.spec, ctx.mechanism, ctx.spec.allocation
    arr = allocation_arrays(al, mech.source_names)  # min_factor <= 1 <= max_factor for every source
    settings = AllocationSettings(
        spec_mm=spec.spec_mm, target=al["target"], level=al.get("yield", 0.95), a=arr["a"], b=arr["b"],
        min_factor=arr["min_factor"], max_factor=arr["max_factor"],
        mc_samples=min(al["mc_samples"], 512) if ctx.quick else al["mc_samples"],
        max_iterations=al["max_iterations"], whatif_factor=al["whatif_factor"], whatif_k=al["whatif_k"],
        conf_level=spec.conf_level)
    model = al["model"]
    cfg = ctx.mc_config
    # local joblib workers for the exact evaluations (a dask cluster is the Monte-Carlo stage's)
    backend = cfg.backend if cfg is not None and cfg.backend in ("loky", "threading") else "loky"
    n_jobs = 1 if cfg is None or cfg.backend == "sequential" else cfg.n_jobs
    res = allocate(mech, model, ctx.workspace.q, ctx.workspace.labels, ctx.results[("indices", model)].J,
                   ctx.tolerances, settings, study_seeds(spec.seed)["allocation"], n_jobs=n_jobs, backend=backend)
    ctx.results[("allocation", model)] = res
    ctx.frames.update(res.frames)


def _check_fig14_setting(ctx: StudyResult) -> None:
    """``fig14_tolerance`` compares with the paper's Fig. 14: only meaningful in the paper's setting (bar geometry)."""
    from kinsens.compare.findings import paper_setting

    claimed = [s for s, v in zip(ctx.mechanism.source_names, ctx.vital_mask) if v]
    _, diffs = paper_setting(ctx.mechanism, ctx.spec, ctx.tolerances, claimed)
    diffs = [d for d in diffs if not d.startswith("geometry")]
    if diffs:
        raise StudyError(ctx.spec.path, "robustness", "applies to the paper's setting, which Fig. 14 is about; this "
                         f"study differs: {'; '.join(diffs)}.", key="fig14_tolerance")


def _robustness(ctx: StudyResult, cfg: MCConfig) -> None:
    """The headline conclusions over plausible geometries (docs/robustness.md): robustness.csv and its summary.

    Every geometry is the study itself on a rebuilt mechanism, run by the same
    stages at the reduced ``[robustness] samples`` (Sobol only, no convergence,
    no calibration) and judged by the checks of
    :data:`kinsens.compare.robustness.CONCLUSIONS`. Geometries are drawn from the
    study seed's ``robustness`` slot; the Monte-Carlo of every geometry uses the
    study seed, so its machines are the same relative errors at every geometry.
    """
    from kinsens.compare import robustness as rb
    from kinsens.montecarlo.driver import Progress

    spec, ro = ctx.spec, ctx.spec.robustness
    n = min(ro["samples"], cfg.samples)  # --quick / --samples cap it too
    sub_cfg = dataclasses.replace(cfg, samples=n, second_order=False, convergence=False, progress=False, spec_mm=None,
                                  spec_arcsec=None)
    tol, n14, n_geo = ro["fig14_tolerance"], ro["fig14_geometries"], ro["geometries"]
    if ctx.quick:  # a smoke test: two geometries, one of the Fig. 14 set
        n_geo, n14 = min(n_geo, 2), n14 and 1
    claimed = [s for s, v in zip(ctx.mechanism.source_names, ctx.vital_mask) if v]
    ref = rb.reference(ctx.frames)
    nominal_geo = {k: float(spec.mechanism_kwargs[k]) for k in ro["ranges"]}
    rng = np.random.default_rng(study_seeds(spec.seed)["robustness"])

    def sub_spec(geo):
        return dataclasses.replace(spec, mechanism_kwargs={**spec.mechanism_kwargs, **geo}, mechanism=None,
                                   methods=("sobol",), samples=n, mc_samples=max(16, n), second_order=False,
                                   convergence=False,
                                   calibration=None, robustness=None, spec_mm=None, spec_arcsec=None)

    def row(label, kind, geo):
        return {"geometry": label, "kind": kind, "status": "ok", "note": ""} | {f"param_{k}": geo[k] for k in geo}

    def fig14(r, frames):
        nums = rb.fig14_numbers(frames)
        if nums is not None:
            r.update(fig14_baseline_mm=nums[0], fig14_vital_pct=nums[1], fig14_others_pct=nums[2])
        r["reproduces_fig14"] = "n/a" if tol is None or nums is None else \
            "yes" if rb.reproduces_fig14(nums, tol) else "no"

    def run(label, kind, geo):
        r = row(label, kind, geo)
        try:
            res = _compute(sub_spec(geo), sub_cfg, time.perf_counter(), quick=False, scheduler=None, light=True)
        except StudyError as exc:  # the mechanism cannot be built or its workspace is not reachable
            r.update(status="failed", note=str(exc))
            r.update({f"holds_{c.id}": "n/a" for c in rb.CONCLUSIONS}, reproduces_fig14="n/a")
            return r
        fig14(r, res.frames)
        vs = rb.vital_set(res.frames, rb.EXACT, rb.MC_METHOD)
        r["closed_loop_vital_set"] = ",".join(vs) if vs is not None else ""
        mc = res.frames["precision_design"]
        mc = mc[(mc["model"] == rb.EXACT) & (mc["evaluation"] == "monte-carlo")].set_index("scenario")
        if len(mc):
            r.update(closed_loop_mc_baseline_mm=float(mc.loc["baseline", "mean_error_mm"]),
                     closed_loop_mc_vital_pct=float(mc.loc["vital_reduced", "improvement_pct"]),
                     closed_loop_mc_others_pct=float(mc.loc["nonvital_reduced", "improvement_pct"]))
        r.update({f"holds_{k}": v for k, v in rb.outcomes(res.frames, ref, tol).items()})
        return r

    def reproduces(geo):
        """The cheap check of a candidate: the deterministic Fig. 14 only (the prepare and design stages)."""
        try:
            c = prepare(sub_spec(geo))
        except StudyError:
            return False, {}
        _deterministic(c)
        c.vital_mask = _vital(c)
        _design(c, monte_carlo=False, n_samples=0)
        nums = rb.fig14_numbers(c.frames)
        return nums is not None and rb.reproduces_fig14(nums, tol), c.frames

    total = 1 + n_geo + (n14 or 0)
    progress = Progress(total, "robustness (geometries)", cfg.progress)
    rows = [run("nominal", "nominal", nominal_geo)]
    progress.step(1)
    for i, geo in enumerate(rb.sample_geometries(nominal_geo, ro["ranges"], n_geo, rng)):
        rows.append(run(f"g{i + 1}", "sampled", geo))
        progress.step(1)
    if n14:  # a second set: further draws kept only if they reproduce Fig. 14 (at most 50 candidates per geometry)
        have = sum(r["reproduces_fig14"] == "yes" and r["kind"] == "sampled" for r in rows)
        for j in range(50 * n14):
            if have >= n14:
                break
            geo = rb.sample_geometries(nominal_geo, ro["ranges"], 1, rng)[0]
            ok, frames = reproduces(geo)
            label = f"c{j + 1}"
            if ok:
                rows.append(run(label, "fig14", geo))
                have += rows[-1]["reproduces_fig14"] == "yes"
                progress.step(1)
            else:
                r = row(label, "fig14", geo)
                r.update(status="not-run", note="does not reproduce Fig. 14: only its deterministic design ran")
                fig14(r, frames)
                r.update({f"holds_{c.id}": "n/a" for c in rb.CONCLUSIONS})
                rows.append(r)
        progress.step(total - progress.done)
    table = pd.DataFrame(rows)
    lead = ["geometry", "kind", "status", "note"] + [f"param_{k}" for k in nominal_geo]
    rest = ["fig14_baseline_mm", "fig14_vital_pct", "fig14_others_pct", "reproduces_fig14", "closed_loop_vital_set",
            "closed_loop_mc_baseline_mm", "closed_loop_mc_vital_pct", "closed_loop_mc_others_pct"]
    table = table.reindex(columns=lead + rest + [f"holds_{c.id}" for c in rb.CONCLUSIONS])
    ctx.frames["robustness"] = table
    nominal = rb.outcomes(ctx.frames, ref, tol)
    ctx.frames["robustness_summary"] = rb.summary(table, nominal, ref, claimed, tol, spec.conf_level)


def _dask_client(scheduler):
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover - depends on the installation
        raise StudyError("<command line>", "run", "backend 'dask' needs dask.distributed: "
                         "pip install 'kinsens[dask]'.") from None
    if scheduler:
        from kinsens.resources import check_scheduler

        check_scheduler(scheduler, 3.0)  # one line within seconds, not a 30 s connect timeout
        return Client(scheduler, timeout="5s")
    return Client(processes=True, n_workers=2, threads_per_worker=1)


def run_study(spec, *, out=None, n_jobs=None, backend=None, scheduler=None, quiet=True, samples=None,
              quick=False, figures=True, fresh: bool = False) -> StudyResult:
    """Run every stage of ``spec`` and write the outputs into ``out``.

    Parameters
    ----------
    spec : StudySpec
    out : path, optional
        Output folder; default ``reports/<study name>``.
    n_jobs, backend, scheduler : optional
        Override the study's ``[run]`` settings.
    samples : int, optional
        Override ``[analysis] samples`` (e.g. a quick run).
    """
    from kinsens.resources import available_memory, check_dask_installed, check_memory, estimate

    t0 = time.perf_counter()
    cfg = mc_config(spec, n_jobs=n_jobs, backend=backend, samples=samples, quick=quick, progress=not quiet)
    check_dask_installed(spec, backend)  # before any work, not when the Monte-Carlo starts
    est = estimate(spec, samples=samples, quick=quick, n_jobs=cfg.n_jobs, backend=cfg.backend,
                   scheduler=scheduler, measure=False, figures=figures)
    check_memory(est, available_memory(), spec.path)  # refused up front, with the estimate and the keys
    out = Path(out) if out is not None else Path("reports") / spec.name
    log = (lambda msg: None) if quiet else (lambda msg: print(f"kinsens: {msg}", file=sys.stderr))
    with OutputFolder(out, log=log, required_bytes=max(MIN_FREE_BYTES, est.report_bytes)) as dest:  # before any work
        ckpt = Checkpoint(checkpoint_folder(dest.path), study_key(spec, cfg, __version__))
        if fresh:
            ckpt.remove()
        ctx = _compute(spec, cfg, t0, quick=quick, scheduler=scheduler, checkpoint=ckpt,
                       during_monte_carlo=_import_report_modules if figures else None)
        ctx.out = write_outputs(ctx, dest, figures=figures, log=None if quiet else log)
        ckpt.remove()  # a completed run leaves no checkpoint
    return ctx


def checkpoint_folder(out: Path) -> Path:
    """Where a CLI run into ``out`` keeps its checkpoints: a hidden folder beside it."""
    out = Path(out)
    return out.with_name(f".{out.name}.kinsens-checkpoint")


def _progress_log(on: bool):
    """The stage progress of a run: one ``kinsens: <stage> done in <t> s`` line per stage on stderr, or nothing."""
    return (lambda msg: print(f"kinsens: {msg}", file=sys.stderr, flush=True)) if on else None


class _Stage:
    """Adds the wall time of a ``with`` block to ``timings[name]``; with ``log``, reports it (one line)."""

    def __init__(self, timings: dict, name: str, log=None, what: str = ""):
        self.timings, self.name, self.log, self.what = timings, name, log, what

    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, *exc):
        dt = time.perf_counter() - self.t0
        self.timings[self.name] = self.timings.get(self.name, 0.0) + dt
        if self.log is not None and exc_type is None:
            self.log(f"{self.name} done in {dt:.2f} s" + (f" ({self.what})" if self.what else ""))


def _before_monte_carlo(ctx, spec, timings, log, quick) -> None:
    """The stages before the Monte-Carlo: deterministic indices, early refusals, calibration, precision design."""
    if spec.methods:
        ctx.mc_design_samples = min(spec.mc_samples, 512) if quick else spec.mc_samples
    with _Stage(timings, "deterministic", log, "the paper's indices"):
        _deterministic(ctx)
        ctx.vital_mask = _vital(ctx)
    if spec.robustness and spec.robustness["fig14_tolerance"] is not None:  # refused before the long stages
        _check_fig14_setting(ctx)
    if spec.calibration:  # before the long stages: a measurement set too small is refused within seconds
        with _Stage(timings, "calibration", log):
            _calibration(ctx, spec.calibration)
    with _Stage(timings, "design", log, "precision design"):
        from kinsens.mechanisms.compiled import numpy_paths

        with numpy_paths():  # a few 10^5 evaluations in this process: not worth loading numba here
            _design(ctx, monte_carlo=bool(spec.methods), n_samples=ctx.mc_design_samples)


def _import_report_modules() -> None:
    """Import the figure and report modules (matplotlib, ~0.5 s): what :func:`write_outputs` needs first."""
    import kinsens.report.figures  # noqa: F401
    import kinsens.report.html  # noqa: F401


class _Background:
    """``fn()`` in a daemon thread (nothing if ``fn`` is None); :meth:`join` waits, :meth:`raise_error` re-raises."""

    def __init__(self, fn):
        self.error = None
        self.thread = None
        if fn is not None:
            import threading

            def run():
                try:
                    fn()
                except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                    self.error = exc

            self.thread = threading.Thread(target=run, name="kinsens-background", daemon=True)
            self.thread.start()

    def join(self) -> None:
        if self.thread is not None:
            self.thread.join()

    def raise_error(self) -> None:
        if self.error is not None:
            raise self.error


def _compute(spec, cfg: MCConfig, t0: float, *, quick: bool, scheduler, checkpoint=None,
             light: bool = False, during_monte_carlo=None) -> StudyResult:
    """The computation of a study (every stage before the outputs).

    ``during_monte_carlo`` (a callable or None) runs in a thread of this process while the Monte-Carlo
    stage waits for its workers (e.g. :func:`_import_report_modules`: the imports the outputs need, off the
    critical path); it is joined before the stage ends, and an error in it is raised then.
    """
    timings: dict = {}
    log = _progress_log(cfg.progress and not light)  # a robustness rerun reports per geometry instead
    with _Stage(timings, "prepare", log):
        ctx = prepare(spec)
    ctx.t0, ctx.mc_config, ctx.quick, ctx.timings = t0, cfg, quick, timings
    warm = Warmup()
    if spec.methods and not light:  # the workers import and load their kernels while the parent goes on
        from kinsens.montecarlo.workers import start_workers

        from kinsens.montecarlo.designs import ResampleRecipe

        ws = [m for m in spec.methods if m in WORKSPACE_METHODS]
        resamples = ResampleRecipe.of(cfg.samples, cfg.bootstrap, study_seeds(spec.seed)["bootstrap"]) \
            if "sobol" in ws else None
        # no design in the warm-up tasks: pickling a carried design draws it here first (scipy.stats and SALib,
        # ~1.3 s), and the workers would wait for that instead of loading their kernels meanwhile; the chunk
        # tasks carry the drawn design (run_monte_carlo)
        warm = start_workers(ctx.mechanism, spec.models, ctx.workspace.q, cfg, None, resamples)
    try:
        _before_monte_carlo(ctx, spec, timings, log, quick)
    except BaseException:
        warm.discard()  # a study refused before the Monte-Carlo: the warm-up ends quietly (no cancelled tasks)
        raise
    if spec.methods:
        with _Stage(timings, "monte_carlo", log, ", ".join(spec.methods)):
            warm.wait()
            client = _dask_client(scheduler or spec.scheduler) if cfg.backend == "dask" else None
            side = _Background(during_monte_carlo if cfg.n_jobs != 1 else None)
            try:
                _monte_carlo(ctx, cfg, checkpoint)
            finally:
                side.join()  # before any fork (the figure workers) and before an error propagates
                if client is not None:
                    client.close()
            side.raise_error()
        if log is not None and checkpoint is not None and checkpoint.reused:  # said where it happened
            log(f"resumed: {checkpoint.reused} of {checkpoint.total} Monte-Carlo pose ranges reused from "
                f"{checkpoint.folder}")
    with _Stage(timings, "compare", log, "rankings, verdict, design review"):
        _compare(ctx, light)
    if spec.allocation and not light:
        with _Stage(timings, "allocation", log, "optimised, verified on the exact model"):
            _allocation(ctx)
    if spec.robustness:
        with _Stage(timings, "robustness", log, "the verdicts over geometries"):
            client = _dask_client(scheduler or spec.scheduler) if cfg.backend == "dask" else None
            try:
                _robustness(ctx, cfg)
            finally:
                if client is not None:
                    client.close()
    ctx.wall_time_s = time.perf_counter() - t0
    return ctx


def _manifest(ctx: StudyResult) -> dict:
    spec = ctx.spec
    return {
        REPORT_MARKER: 1,
        "schema_version": SCHEMA_VERSION,
        "study": spec.name,
        "study_file": spec.path,
        "study_sha256": spec.sha256,
        "study_text": spec.text,
        "seed": spec.seed,
        "mechanism": ctx.mechanism.describe(),
        "geometry_inferred": bool(ctx.mechanism.default_geometry_inferred),
        "vital": [n for n, v in zip(ctx.mechanism.source_names, ctx.vital_mask) if v],
        "limit_violations": [{"pose": a, "note": b} for a, b in ctx.workspace.violations() + ctx.points.violations()],
        "versions": versions(),
        "quick": ctx.quick,
        "monte_carlo": dataclasses.asdict(ctx.mc_config) if spec.methods else None,
        "mc_design_samples": ctx.mc_design_samples,
        "wall_time_s": round(ctx.wall_time_s, 3),  # computation; total_time_s adds figures and report
        "stage_times_s": {k: round(v, 3) for k, v in ctx.timings.items()},
        "files": sorted(csv_name(k) for k in ctx.frames) + sorted(f"{k}.png" for k in ctx.figure_files)
        + ["report.html", "summary.md"],
    }


def _figure_processes(ctx: StudyResult) -> int:
    """Processes rendering the figures (:func:`kinsens.resources.figure_processes` of the run's ``n_jobs``)."""
    from kinsens.resources import figure_processes

    cfg = ctx.mc_config
    return 1 if cfg is None else figure_processes(cfg.n_jobs)


def _render_figures(ctx: StudyResult, folder: Path, meanwhile=None) -> None:
    """Render every figure into ``folder``: in this process and ``_figure_processes(ctx) - 1`` forked workers
    (:func:`kinsens.report.figures.render_figures`); ``meanwhile`` runs here while the workers draw."""
    from kinsens.report.figures import figure_jobs, render_figures

    names = list(figure_jobs(ctx))
    render_figures(ctx, names, folder, n_jobs=_figure_processes(ctx), meanwhile=meanwhile)
    for name in names:
        ctx.figure_files[name] = f"{name}.png"


def write_outputs(ctx: StudyResult, dest: OutputFolder, figures: bool = True, log=None) -> Path:
    """Write CSVs, figures, report and manifest into the reserved ``dest``, atomically.

    ``log`` (a callable taking one line, or None) reports the figures and report stages.
    """

    def fill(tmp: Path) -> None:
        from kinsens.report.html import render_report

        def csvs():
            for key, frame in ctx.frames.items():
                # mtime 0: the gzip bytes depend on the table only; level 6 (zlib's default) instead of
                # gzip's 9: the flagship's gsa_poses 3.4x faster (0.07 s against 0.23 s) for 1.3 % more bytes
                frame.to_csv(tmp / csv_name(key), index=False, float_format=CSV_FLOAT_FORMAT,
                             compression={"method": "gzip", "mtime": 0, "compresslevel": 6}
                             if key in COMPRESSED else None)

        def write_manifest() -> dict:
            manifest = _manifest(ctx)
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))  # the report reads it
            return manifest

        pending = None
        if figures and _figure_processes(ctx) > 1:
            # while the figure workers draw, this process writes the CSVs and the manifest (which lists the
            # figures) and renders the report; the figures' bytes are filled in once they are written
            def meanwhile():
                nonlocal pending
                csvs()
                write_manifest()
                ctx.total_time_s = None  # measured when the report is finished (it quotes it)
                pending = render_report(ctx, tmp, figures_pending=True)

            with _Stage(ctx.timings, "figures", log) as stage:  # matplotlib is imported in this stage
                from kinsens.report.figures import figure_jobs

                ctx.figure_files.update({name: f"{name}.png" for name in figure_jobs(ctx)})
                _render_figures(ctx, tmp, meanwhile=meanwhile)
                stage.what = f"{len(ctx.figure_files)} figures; the CSVs and the report rendered meanwhile"
        else:
            csvs()
            if figures:
                with _Stage(ctx.timings, "figures", log) as stage:
                    _render_figures(ctx, tmp)
                    stage.what = f"{len(ctx.figure_files)} figures"
        manifest = write_manifest()
        ctx.total_time_s = None  # the report measures the run's one wall time (it quotes it)
        with _Stage(ctx.timings, "report", log, "report.html, summary.md"
                    + ("; figures filled in" if pending is not None else "")):
            ctx.summary_text = (pending if pending is not None else render_report(ctx, tmp)).finish()
        manifest["stage_times_s"] = {k: round(v, 3) for k, v in ctx.timings.items()}
        manifest["total_time_s"] = ctx.total_time_s  # figures and report included; the number both quote
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))

    return dest.write(fill)
