"""Benchmark suite: kinsens against baselines measured in the same run.

``kinsens bench [--quick] [--out DIR]`` runs thirteen cases and writes
``bench.json`` (machine facts, package versions, every figure with its median,
minimum and maximum over repeats) and ``bench.md`` (a readable table with the
ratios and whether each target is met). Absolute times are noisy on shared
machines, so every target is a **ratio against a baseline run in the same
process tree, in the same run**:

1. *Exact FK throughput* -- ``PAR2().perturbed_position("closed-loop", q, dp)``
   on the flagship workspace (105 poses) times its Saltelli machines, against
   a per-evaluation :func:`scipy.optimize.fsolve` on the closure equations, a
   pure-Python closed-form loop, and the trigonometric floor (the ``np.cos`` /
   ``np.sin`` calls of the two perturbed motor angles, timed alone on arrays
   of the same shape).
2. *Multi-output Sobol analysis* -- :func:`kinsens.sobol.saltelli_indices` on
   ``Y`` of shape ``(P, 3, N (D + 2))`` against
   :func:`SALib.analyze.sobol.analyze` called once per output (timed on a few
   outputs, extrapolated per output), point estimates checked to 1e-10.
3. *Whole flagship study* -- :func:`kinsens.pipeline.run_study` on
   ``studies/par2_paper.toml`` against a plain SALib ``ProblemSpec`` script
   (sample, per-sample scalar FK loop, ``analyze_sobol`` per output), both in
   subprocesses, time and peak memory; the baseline runs on a subset of poses
   and is extrapolated linearly in poses.
4. *Scaling* -- wall time of the Monte-Carlo stage
   (:func:`kinsens.montecarlo.run_monte_carlo`, sobol, closed-loop) over an 8x
   (or wider) range of ``N x poses`` (log-log least-squares slope), and the
   speed-up of ``n_jobs=2`` over ``n_jobs=1``.
5. *Memory* -- peak PSS (target) and RSS of the ``N = 2^16 x 1000``-pose Monte-Carlo study in a
   subprocess (the whole process tree, sampled, and the largest process).
6. *Generic loop closure* --
   :func:`kinsens.mechanisms.closure.par2_perturbed_position` (the generic
   solver) against PAR2's closed form on the flagship workspace: equal to
   1e-9 mm (asserted), the time ratio reported (no target).
7. *Hexapod FK throughput* -- ``GoughStewart().perturbed_position`` at the
   100 poses of ``studies/gough_stewart.toml`` x 4096 machines, against a
   per-sample :func:`scipy.optimize.fsolve` on the six leg-length equations
   (timed on a few machines per pose, extrapolated per evaluation).
8. *Hexapod study* -- wall time and peak memory of
   ``kinsens.load_study("studies/gough_stewart.toml").run(n_jobs=2)`` in a
   subprocess, with its stage timings.
9. *Calibration* -- :func:`kinsens.calibration.simulate_calibration` of 4096
   machines of the KUKA KR 16-2 URDF (full-pose measurement at 50 poses, 30
   base parameters: the issue's acceptance case; residual at 60 poses),
   against the same function called once per machine (timed on a few
   machines, extrapolated; no target).
10-13. *Morris*, *start-up*, *dask* and the *cluster projection*: see
   :mod:`kinsens.bench.scale`.

``main_bench(only=[...])`` runs some cases only (the probes always run).

Benchmarks measure; they never fail on speed. The assertions are
correctness checks (case 2: kinsens' point estimates equal SALib's to 1e-10;
case 6: the generic closure solver equals PAR2's closed form to 1e-9 mm).
The environment (``OPENBLAS_NUM_THREADS`` etc.) is left as it is and
recorded. Two probes describe the machine: the *parallel capacity* (a
CPU-bound loop alone versus two copies at once, the ceiling of any
``n_jobs = 2`` speed-up) and the *BLAS stall ratio* (per-call time of the
``gemm`` that :func:`~kinsens.sobol.saltelli_indices` issues, in the
benchmark process versus in a diagnostic child limited to one BLAS thread;
no figure is measured in such a child).

Subprocesses run ``python -c "from kinsens.bench.suite import _child; ..."`` with
``kinsens`` importable from the same location as this module; every
baseline lives in this module, so an installed ``kinsens`` can run the
suite without the repository (only the flagship and hexapod study files and
the KR 16-2 URDF are read from ``studies/``).
"""

from __future__ import annotations

import cProfile
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from kinsens.bench import scale as _scale

__all__ = [
    "BenchSettings",
    "bench_settings",
    "main_bench",
    "stats",
    "loglog_slope",
    "fk_closed_loop_scalar",
    "fk_chain_sum_scalar",
    "salib_pipeline",
]

#: packages whose versions are recorded
PACKAGES = ("kinsens", "numpy", "scipy", "pandas", "SALib", "joblib", "matplotlib", "dask", "distributed", "numba")
#: thread-control environment variables recorded (never set) by the suite
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "GOTO_NUM_THREADS")

STUDY_FILE = "studies/par2_paper.toml"
_MARK = "KINSENS-BENCH-RESULT "

# targets: (case, key, label, op, threshold, unit)
TARGETS = (
    ("fk", "vs_fsolve", "FK throughput / fsolve loop", ">=", 300.0, "x"),
    ("fk", "vs_python", "FK throughput / pure-Python loop", ">=", 10.0, "x"),
    ("fk", "vs_trig_floor", "FK throughput / trigonometric floor", ">=", 0.5, "fraction"),
    ("fk", "evals_per_s", "exact FK evaluations/s (PAR2 closed loop, one process)", ">=", 3e7, "/s"),
    ("sobol", "vs_salib", "SALib time per output / kinsens time per output", ">=", 20.0, "x"),
    ("study", "vs_salib", "SALib pipeline time / flagship study time", ">=", 40.0, "x"),
    ("study", "flagship_s", "flagship study wall time", "<", 6.0, "s"),
    ("study", "figures_report_s", "flagship figures and report (figures + report stages)", "<", 1.5, "s"),
    ("scaling", "slope", "log-log slope of MC time vs N x poses", "in", (0.95, 1.05), ""),
    ("scaling", "speedup", "MC stage speed-up n_jobs=2 / n_jobs=1", ">=", 1.8, "x"),
    ("memory", "peak_pss_gb", "peak PSS, N = 2^16 x 1000 poses (process tree)", "<", 1.0, "GB"),
    ("morris", "vs_salib", "SALib morris.analyze CPU time per output / kinsens (flagship layout)", ">=", 50.0, "x"),
    ("startup", "help_s", "kinsens --help wall time", "<", 0.3, "s"),
    ("startup", "heavy_imports", "heavy modules loaded by kinsens --help", "<=", 0, ""),
    ("dask", "dask_over_loky", "MC stage on a 2-worker dask LocalCluster / loky n_jobs = 2", "<=", 1.15, "x"),
    ("closure", "max_abs_diff_mm", "generic closure solver vs PAR2 closed form, max |difference|", "<=", 1e-9,
     "mm"),
    ("hexapod_fk", "vs_fsolve", "hexapod FK throughput / fsolve loop", ">=", 200.0, "x"),
    ("hexapod_study", "study_s", "gough_stewart study wall time (run, n_jobs = 2)", "<", 60.0, "s"),
    ("calibration", "calibration_s", "simulate_calibration, 4096 machines, 6R URDF arm", "<", 30.0, "s"),
)
#: the cases, in order: (key, title in bench.md)
CASE_TITLES = (
    ("fk", "1. Exact FK throughput (PAR2 closed-loop)"),
    ("sobol", "2. Multi-output Sobol analysis"),
    ("study", "3. Whole flagship study vs the plain SALib pipeline"),
    ("scaling", "4. Scaling of the Monte-Carlo stage"),
    ("memory", "5. Memory"),
    ("closure", "6. Generic loop-closure solver vs PAR2's closed form"),
    ("hexapod_fk", "7. Exact FK throughput (Gough-Stewart hexapod)"),
    ("hexapod_study", "8. Gough-Stewart study"),
    ("calibration", "9. Simulated calibration (6R URDF arm)"),
    ("morris", "10. Multi-output Morris"),
    ("startup", "11. Start-up"),
    ("dask", "12. The Monte-Carlo stage on a dask cluster"),
    ("projection", "13. Internet scale, on paper: a 10^4-pose, N = 2^18, 42-source study on 100 and 1,000 dask cores"),
)
HEXAPOD_STUDY = "studies/gough_stewart.toml"
CALIBRATION_URDF = "studies/robots/kuka_kr16_2.urdf"


# --------------------------------------------------------------------------- #
# settings
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class BenchSettings:
    """Sizes of every case.

    Attributes
    ----------
    quick : bool
        The reduced suite (CI smoke test, a few minutes).
    repeats : int
        Repeats of the fast, in-process timings (median, min, max).
    fk_samples : int
        Saltelli base size N of the FK case; ``N (D + 2)`` machines per pose.
    fk_python_rows, fk_fsolve_rows : int
        Machines per pose (the first rows of the same design) evaluated by the
        pure-Python and the fsolve baselines, at every pose.
    sobol_samples : int
        Saltelli base size N of the Sobol case.
    sobol_salib_outputs : int
        Outputs analysed by SALib (spread over poses and components).
    study_samples : int or None
        ``samples`` override of the flagship study (None = the study's).
    study_quick : bool
        ``quick=True`` for :func:`kinsens.pipeline.run_study`.
    study_repeats : int
        Timed runs of the flagship without the memory sampler; 0: the sampled run's times.
    baseline_poses : int
        Poses (evenly spaced over the 105) on which the SALib pipeline runs.
    scaling_samples : tuple of int
        Base sizes N of the scaling case (at every workspace pose).
    speedup_repeats : int
        Repeats of every Monte-Carlo run of the scaling case.
    memory_samples : int
    memory_grid : tuple of int
        ``(nx, nz)`` over the flagship rectangle.
    probe_seconds : float
        Length of the CPU-bound loop of the parallel-capacity probe.
    closure_samples : int
        Saltelli base size N of the loop-closure case (PAR2, all 105 poses).
    hexapod_poses : int or None
        Poses of ``studies/gough_stewart.toml`` (evenly spaced) in the hexapod
        FK case (None = all 100).
    hexapod_samples : int
        Machines per pose of the hexapod FK case.
    hexapod_fsolve_rows : int
        Machines per pose evaluated by the fsolve baseline (at every pose).
    hexapod_study_quick : bool
        ``quick=True`` for the hexapod study's ``run``.
    hexapod_study_samples : int or None
        ``samples`` override of the hexapod study's ``run`` (None = the study's
        4096, or 256 with ``quick``).
    calibration_machines : int
        Machines of the calibration case.
    calibration_loop_machines : int
        Machines calibrated one call each by the per-machine baseline.
    """

    quick: bool
    repeats: int
    fk_samples: int
    fk_python_rows: int
    fk_fsolve_rows: int
    sobol_samples: int
    sobol_salib_outputs: int
    study_samples: int | None
    study_quick: bool
    study_repeats: int
    baseline_poses: int
    scaling_samples: tuple
    speedup_repeats: int
    memory_samples: int
    memory_grid: tuple
    probe_seconds: float
    closure_samples: int = 256
    hexapod_poses: int | None = None
    hexapod_samples: int = 4096
    hexapod_fsolve_rows: int = 8
    hexapod_study_quick: bool = False
    hexapod_study_samples: int | None = None
    calibration_machines: int = 4096
    calibration_loop_machines: int = 16


def bench_settings(quick: bool) -> BenchSettings:
    """The sizes of the full (``quick=False``) or the quick suite."""
    if quick:
        return BenchSettings(quick=True, repeats=3, fk_samples=256, fk_python_rows=100, fk_fsolve_rows=2,
                             sobol_samples=256, sobol_salib_outputs=3, study_samples=64, study_quick=True,
                             study_repeats=0, baseline_poses=4, scaling_samples=(32, 64, 128, 256),
                             speedup_repeats=1, memory_samples=2**8, memory_grid=(5, 4), probe_seconds=0.1,
                             closure_samples=64, hexapod_poses=20, hexapod_samples=256, hexapod_fsolve_rows=1,
                             hexapod_study_quick=True, hexapod_study_samples=16, calibration_machines=128,
                             calibration_loop_machines=2)
    return BenchSettings(quick=False, repeats=5, fk_samples=4096, fk_python_rows=1000, fk_fsolve_rows=10,
                         sobol_samples=4096, sobol_salib_outputs=6, study_samples=None, study_quick=False,
                         study_repeats=3, baseline_poses=15, scaling_samples=(2048, 4096, 8192, 16384),
                         speedup_repeats=3, memory_samples=2**16, memory_grid=(40, 25), probe_seconds=1.0,
                         closure_samples=1024, hexapod_poses=None, hexapod_samples=4096, hexapod_fsolve_rows=8,
                         hexapod_study_quick=False, hexapod_study_samples=None, calibration_machines=4096, calibration_loop_machines=16)


# --------------------------------------------------------------------------- #
# small helpers
# --------------------------------------------------------------------------- #
def stats(values, unit: str = "") -> dict:
    """Median, min and max of repeated measurements.

    Parameters
    ----------
    values : sequence of float
    unit : str

    Returns
    -------
    dict
        ``{"median", "min", "max", "n", "unit"}``.
    """
    a = np.asarray(list(values), dtype=float)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()), "n": int(a.size),
            "unit": unit}


def _rate(n_eval: int, times) -> dict:
    """Evaluations per second for each repeat time."""
    return stats([n_eval / t for t in times], "evals/s")


def loglog_slope(x, y) -> float:
    """Least-squares slope of ``log y`` against ``log x``.

    Parameters
    ----------
    x, y : sequence of float, positive

    Returns
    -------
    float
    """
    lx, ly = np.log(np.asarray(x, dtype=float)), np.log(np.asarray(y, dtype=float))
    return float(np.polyfit(lx, ly, 1)[0])


def _repeat(fn, n: int) -> list[float]:
    """Wall times (``time.perf_counter``) of ``n`` calls of ``fn``."""
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _profile_rows(pr: cProfile.Profile, top: int = 8, by: str = "tottime_s", only: str | None = None) -> list[dict]:
    """The ``top`` functions of a finished profile, by own (``tottime_s``) or cumulative time.

    ``only`` keeps the functions whose file path contains that string.
    """
    st = pstats.Stats(pr, stream=io.StringIO())
    rows = []
    for (file, line, func), (_, nc, tt, ct, _) in st.stats.items():
        if only is not None and only not in file:
            continue
        rows.append({"function": f"{Path(file).name}:{line}({func})", "ncalls": int(nc), "tottime_s": float(tt),
                     "cumtime_s": float(ct)})
    rows.sort(key=lambda r: -r[by])
    total = sum(tt for (_, _, tt, _, _) in st.stats.values())  # the profiled wall time, about
    for r in rows:
        r["share"] = r[by] / total if total > 0 else float("nan")
    return rows[:top]


def _profile(fn, top: int = 8) -> list[dict]:
    """Run ``fn`` under cProfile; the ``top`` functions by own time."""
    pr = cProfile.Profile()
    pr.enable()
    try:
        fn()
    finally:
        pr.disable()
    return _profile_rows(pr, top)


def _log(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"kinsens bench: {msg}", file=sys.stderr, flush=True)


def _find_study(rel: str = STUDY_FILE, what: str = "the flagship study file") -> Path:
    here = Path(__file__).resolve()
    for base in (Path.cwd(), *here.parents):
        p = base / rel
        if p.is_file():
            return p
    raise FileNotFoundError(
        f"kinsens bench needs {what} {rel!r}; it was found neither under the current "
        f"directory ({Path.cwd()}) nor above {here.parent}. Run the benchmark from the repository root."
    )


def _flagship(study_path: Path):
    """The flagship's spec and prepared context (mechanism, workspace, tolerances)."""
    from kinsens.pipeline import prepare
    from kinsens.study.spec import load_study

    spec = load_study(study_path)
    return spec, prepare(spec)


def _saltelli_samples(ctx, spec, n: int) -> np.ndarray:
    from kinsens.montecarlo import MCConfig, sample_methods
    from kinsens.seeds import study_seeds

    cfg = MCConfig(samples=n, bootstrap=spec.bootstrap, second_order=False)
    return sample_methods(["sobol"], ctx.tolerances, cfg, study_seeds(spec.seed))["sobol"]


# --------------------------------------------------------------------------- #
# scalar baselines (what a user writes first)
# --------------------------------------------------------------------------- #
def fk_closed_loop_scalar(La1, Lb1, D1, d1, phi11, La2, Lb2, D2, d2, phi12, side):
    """Closed-loop PAR2 forward kinematics of one machine, pure Python.

    The same circle intersection as ``PAR2._closed_loop_position``: ``C`` is
    at distance ``Lb_i`` from ``K_i = P_i + La_i u_i + d_i g_i`` (z down).

    Parameters
    ----------
    La1, Lb1, D1, d1, La2, Lb2, D2, d2 : float
        Perturbed lengths, mm.
    phi11, phi12 : float
        Motor angles (commanded + encoder offset), rad.
    side : float
        +1 or -1, the assembly mode of the nominal pose.

    Returns
    -------
    (x, z) : tuple of float
        mm; ``(nan, nan)`` if the machine cannot assemble.
    """
    k1x = D1 + La1 * math.cos(phi11) - d1
    k1z = -La1 * math.sin(phi11)
    k2x = -D2 - La2 * math.cos(phi12) + d2
    k2z = -La2 * math.sin(phi12)
    ex = k2x - k1x
    ez = k2z - k1z
    L2 = ex * ex + ez * ez
    L = math.sqrt(L2)
    a = (Lb1 * Lb1 - Lb2 * Lb2 + L2) / (2.0 * L)
    h2 = Lb1 * Lb1 - a * a
    if not h2 >= 0.0:
        return math.nan, math.nan
    h = math.sqrt(h2)
    return k1x + (a * ex - side * h * ez) / L, k1z + (a * ez + side * h * ex) / L


def fk_chain_sum_scalar(nominal, q, e):
    """Chain-sum (paper) error of one machine at one pose, pure Python.

    ``sum_i C_i(p + dp_i) - C_i(p)`` with ``C_i`` the open-chain position of
    chain ``i`` (paper eq. 25).

    Parameters
    ----------
    nominal : sequence of two (La, Lb, D, d) tuples
        Nominal geometry of chains 1 and 2, mm.
    q : sequence of 4 float
        Pose ``(phi11, phi21, phi12, phi22)``, rad.
    e : sequence of 12 float
        Error vector in eq. 31 order, mm / rad.

    Returns
    -------
    (ex, ez) : tuple of float
        End-effector error, mm.
    """
    cos, sin = math.cos, math.sin
    ex = ez = 0.0
    for i in (0, 1):
        La, Lb, D, d = nominal[i]
        o = 6 * i
        p1, p2 = q[2 * i], q[2 * i + 1]
        La_, Lb_, D_, d_ = La + e[o], Lb + e[o + 1], D + e[o + 2], d + e[o + 3]
        p1_, p2_ = p1 + e[o + 4], p2 + e[o + 5]
        if i == 0:
            x1 = D_ + La_ * cos(p1_) - Lb_ * cos(p2_) - d_
            x0 = D + La * cos(p1) - Lb * cos(p2) - d
        else:
            x1 = -D_ - La_ * cos(p1_) + Lb_ * cos(p2_) + d_
            x0 = -D - La * cos(p1) + Lb * cos(p2) + d
        z1 = -La_ * sin(p1_) - Lb_ * sin(p2_)
        z0 = -La * sin(p1) - Lb * sin(p2)
        ex += x1 - x0
        ez += z1 - z0
    return ex, ez


def _closure_residual(C, k1x, k1z, lb1, k2x, k2z, lb2):
    """Closure equations ``|C - K_i|^2 - Lb_i^2`` of the closed loop."""
    x, z = C
    return [(x - k1x) ** 2 + (z - k1z) ** 2 - lb1**2, (x - k2x) ** 2 + (z - k2z) ** 2 - lb2**2]


def _fsolve_loop(nominal, q, side, C0, X):
    """Per-evaluation fsolve from the nominal point; (positions, ier)."""
    from scipy.optimize import fsolve

    (La1, Lb1, D1, d1), (La2, Lb2, D2, d2) = nominal
    P, n = len(q), len(X)
    pos = np.empty((2, P, n))
    ier = np.empty((P, n), dtype=int)
    Xl = X.tolist()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for p in range(P):
            q11, q12, x0 = float(q[p, 0]), float(q[p, 2]), C0[p]
            for k, e in enumerate(Xl):
                la1, p11, la2, p12 = La1 + e[0], q11 + e[4], La2 + e[6], q12 + e[10]
                k1x = D1 + e[2] + la1 * math.cos(p11) - (d1 + e[3])
                k1z = -la1 * math.sin(p11)
                k2x = -(D2 + e[8]) - la2 * math.cos(p12) + (d2 + e[9])
                k2z = -la2 * math.sin(p12)
                sol, _, flag, _ = fsolve(_closure_residual, x0, args=(k1x, k1z, Lb1 + e[1], k2x, k2z, Lb2 + e[7]),
                                         full_output=True)
                pos[:, p, k] = sol
                ier[p, k] = flag
    return pos, ier


def _python_loop(nominal, q, side, X):
    """Pure-Python closed-form loop over poses x machines; positions (2, P, n)."""
    (La1, Lb1, D1, d1), (La2, Lb2, D2, d2) = nominal
    Xl = X.tolist()
    ql = q.tolist()
    sl = side.tolist()
    fk = fk_closed_loop_scalar
    rows = []
    for p in range(len(ql)):
        q11, q12, s = ql[p][0], ql[p][2], sl[p]
        rows.append([fk(La1 + e[0], Lb1 + e[1], D1 + e[2], d1 + e[3], q11 + e[4],
                        La2 + e[6], Lb2 + e[7], D2 + e[8], d2 + e[9], q12 + e[10], s) for e in Xl])
    return np.asarray(rows).transpose(2, 0, 1)


# --------------------------------------------------------------------------- #
# the plain SALib pipeline (case 3 baseline)
# --------------------------------------------------------------------------- #
def salib_pipeline(spec, ctx, pose_index, n_samples: int, models=("closed-loop", "chain-sum"),
                   num_resamples: int = 100, seed: int = 1) -> dict:
    """The obvious SALib script for the flagship's Monte-Carlo job.

    For each model: ``ProblemSpec`` with the 12 tolerances, ``sample_sobol``
    (N, no second order), ``evaluate`` with a per-sample loop that calls a
    scalar pure-Python FK at every pose, ``analyze_sobol`` of every output
    (``x``, ``z`` error and error norm per pose). Nominal joint angles come
    from kinsens' vectorised inverse kinematics (not timed as part of the
    work: a user would need them too).

    Parameters
    ----------
    spec : StudySpec
    ctx : StudyContext
        From :func:`kinsens.pipeline.prepare` (mechanism, workspace, tolerances).
    pose_index : sequence of int
        Workspace poses evaluated.
    n_samples : int
        Saltelli base size N.
    models : sequence of str
    num_resamples : int
    seed : int

    Returns
    -------
    dict
        Per model: ``sample_s``, ``evaluate_s``, ``analyse_s`` and
        ``n_outputs``; plus ``n_poses`` and ``n_rows``.
    """
    from SALib import ProblemSpec

    mech, tol = ctx.mechanism, ctx.tolerances
    prob = tol.salib_problem()
    q = ctx.workspace.q[list(pose_index)]
    side = mech._nominal_side(q).tolist()
    nominal = [tuple(map(float, row)) for row in mech._chain]
    (La1, Lb1, D1, d1), (La2, Lb2, D2, d2) = nominal
    ql = q.tolist()
    P = len(ql)
    out = {"n_poses": P}
    for model in models:
        names = [f"{i}:{o}" for i in range(P) for o in ("x", "z", "norm")]
        sp = ProblemSpec({"names": prob["names"], "bounds": prob["bounds"], "outputs": names})
        t0 = time.perf_counter()
        sp.sample_sobol(n_samples, calc_second_order=False, seed=seed)
        t1 = time.perf_counter()

        if model == "closed-loop":
            nominal_xz = [fk_closed_loop_scalar(La1, Lb1, D1, d1, qq[0], La2, Lb2, D2, d2, qq[2], s)
                          for qq, s in zip(ql, side)]

            def model_fn(X):
                Y = np.empty((len(X), 3 * P))
                for r, e in enumerate(X.tolist()):
                    for p in range(P):
                        qq = ql[p]
                        x, z = fk_closed_loop_scalar(La1 + e[0], Lb1 + e[1], D1 + e[2], d1 + e[3], qq[0] + e[4],
                                                     La2 + e[6], Lb2 + e[7], D2 + e[8], d2 + e[9],
                                                     qq[2] + e[10], side[p])
                        ex, ez = x - nominal_xz[p][0], z - nominal_xz[p][1]
                        Y[r, 3 * p: 3 * p + 3] = (ex, ez, math.sqrt(ex * ex + ez * ez))
                return Y
        else:
            def model_fn(X):
                Y = np.empty((len(X), 3 * P))
                for r, e in enumerate(X.tolist()):
                    for p in range(P):
                        ex, ez = fk_chain_sum_scalar(nominal, ql[p], e)
                        Y[r, 3 * p: 3 * p + 3] = (ex, ez, math.sqrt(ex * ex + ez * ez))
                return Y

        sp.evaluate(model_fn)
        t2 = time.perf_counter()
        sp.analyze_sobol(calc_second_order=False, num_resamples=num_resamples, conf_level=spec.conf_level,
                         seed=seed)
        t3 = time.perf_counter()
        out[model] = {"sample_s": t1 - t0, "evaluate_s": t2 - t1, "analyse_s": t3 - t2, "n_outputs": len(names)}
        out["n_rows"] = int(sp.samples.shape[0])
    return out


# --------------------------------------------------------------------------- #
# subprocesses: child entry point and a measuring launcher
# --------------------------------------------------------------------------- #
def _child(argv) -> None:
    """Entry point of the measured subprocesses: ``case`` and a JSON argument."""
    case, args = argv[0], json.loads(argv[1])
    t_start = time.perf_counter()
    if case == "study":
        from kinsens import pipeline
        from kinsens.study.spec import load_study

        spec = load_study(args["study"])
        pr = cProfile.Profile() if args.get("profile") else None
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            if pr is not None:
                pr.enable()
            result = pipeline.run_study(spec, out=Path(tmp) / "out", quiet=True, samples=args["samples"],
                                        quick=args["quick"])
            if pr is not None:
                pr.disable()
            res = {"wall_s": time.perf_counter() - t0, "stages_s": dict(result.timings),  # the pipeline's own
                   "n_figures": len(result.figure_files)}
        if pr is not None:
            res["profile"] = _profile_rows(pr, 8)
            res["profile_kinsens"] = _profile_rows(pr, 10, by="cumtime_s", only=f"kinsens{os.sep}")
    elif case == "salib":
        spec, ctx = _flagship(Path(args["study"]))
        res = salib_pipeline(spec, ctx, args["poses"], args["samples"], num_resamples=args["bootstrap"])
    elif case == "memory":
        from kinsens.montecarlo import run_monte_carlo
        from kinsens.pipeline import mc_config
        from kinsens.study.workspace import rectangle

        spec, ctx = _flagship(Path(args["study"]))
        w = spec.workspace
        ws = rectangle(ctx.mechanism, w["x"], w["z"], args["grid"], w["quadrature"])
        cfg = mc_config(spec, samples=args["samples"])
        t0 = time.perf_counter()
        r = run_monte_carlo(ctx.mechanism, "closed-loop", ws.q, ctx.tolerances, ["sobol"], cfg, spec.seed,
                            labels=ws.labels, points=ws.points)
        res = {"wall_s": time.perf_counter() - t0, "n_poses": ws.n_poses, "n_rows": r.n_rows["sobol"],
               "bootstrap": cfg.bootstrap, "n_jobs": cfg.n_jobs}
    elif case == "hexapod_study":
        import kinsens

        study = kinsens.load_study(args["study"])
        t0 = time.perf_counter()
        result = study.run(n_jobs=args["n_jobs"], quick=args["quick"], samples=args["samples"])
        from kinsens.pipeline import mc_config

        cfg = mc_config(study.spec, n_jobs=args["n_jobs"], quick=args["quick"], samples=args["samples"])
        res = {"wall_s": time.perf_counter() - t0, "stages_s": dict(result.timings),
               "poses": int(result.workspace.n_poses), "methods": list(study.spec.methods),
               "samples": int(cfg.samples), "n_jobs": cfg.n_jobs,
               "active_sources": int(result.tolerances.active.sum())}
    elif case == "gemm":
        res = {"ms": _gemm_times(args["budget_s"])}
    elif case == "kernel_spin":
        # the chunk kernel's own capacity: one process' chunk tasks (no joblib, no transport), from a common start
        from kinsens.montecarlo.kernel import chunk_task

        spec, ctx = _flagship(Path(args["study"]))
        task = _kernel_task(spec, ctx, args["samples"], args["poses"])
        chunk_task(*task)  # the design drawn, the kernels loaded
        late = time.time() > args["start"]  # not ready at the common start: the loops did not overlap throughout
        while time.time() < args["start"]:
            time.sleep(0.001)
        t0 = time.perf_counter()
        for _ in range(args["chunks"]):
            chunk_task(*task)
        res = {"wall_s": time.perf_counter() - t0, "late": late}
    elif case == "spin":
        # parallel-capacity probe: wait for a common start, then a CPU-bound loop
        while time.time() < args["start"]:
            time.sleep(0.001)
        t0 = time.perf_counter()
        s = 0
        for i in range(args["iterations"]):
            s += i
        res = {"wall_s": time.perf_counter() - t0}
    else:  # pragma: no cover - internal
        raise ValueError(f"unknown benchmark child case {case!r}")
    res["child_total_s"] = time.perf_counter() - t_start
    res["self_hwm_kb"] = _proc_mem_kb("self")[1] if os.path.isdir("/proc") else 0
    print(_MARK + json.dumps(res), flush=True)


def _child_env(extra: dict | None = None) -> dict:
    """The parent's environment, with this kinsens first on PYTHONPATH (and ``extra``, for probes only)."""
    env = dict(os.environ, **(extra or {}))
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _proc_children() -> dict:
    """ppid -> [pid] for every process in /proc."""
    kids: dict = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", "rb") as f:
                ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        kids.setdefault(ppid, []).append(int(d))
    return kids


def _tree(pid: int) -> list[int]:
    kids = _proc_children()
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, ()))
    return out


def _proc_mem_kb(pid) -> tuple[int, int, int]:
    """``(VmRSS, VmHWM, Pss)`` of a process in kB (0 where unreadable).

    ``VmHWM`` is the peak RSS of the process since its ``exec``: unlike
    ``ru_maxrss`` of ``wait4``/``RUSAGE_CHILDREN`` on Linux, it does not
    include the RSS of the parent that spawned it.
    """
    rss = hwm = pss = 0
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1])
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    pss = int(line.split()[1])
                    break
    except (OSError, ValueError, IndexError):
        pass
    return rss, hwm, pss


class _TreeSampler(threading.Thread):
    """Samples the memory of a process and its descendants every ``interval`` s (Linux /proc).

    Attributes
    ----------
    peak_rss_kb, peak_pss_kb : int
        Largest sampled sum of RSS / PSS over the tree.
    hwm_kb : dict
        pid -> largest ``VmHWM`` seen (the peak RSS of that process).
    """

    def __init__(self, pid: int, interval: float = 0.05):
        super().__init__(daemon=True)
        self.pid, self.interval = pid, interval
        self.peak_rss_kb = self.peak_pss_kb = 0
        self.hwm_kb: dict = {}
        self.max_processes = 0
        self.samples = 0
        self._halt = threading.Event()
        self.available = os.path.isdir("/proc")

    def run(self):
        if not self.available:
            return
        while not self._halt.is_set():
            pids = _tree(self.pid)
            mem = [(p, *_proc_mem_kb(p)) for p in pids]
            self.peak_rss_kb = max(self.peak_rss_kb, sum(m[1] for m in mem))
            self.peak_pss_kb = max(self.peak_pss_kb, sum(m[3] for m in mem))
            for p, _, hwm, _ in mem:
                self.hwm_kb[p] = max(self.hwm_kb.get(p, 0), hwm)
            self.max_processes = max(self.max_processes, len(pids))
            self.samples += 1
            self._halt.wait(self.interval)

    def stop(self):
        self._halt.set()
        self.join()


def _child_result(stdout: str) -> dict:
    """The JSON result a child printed (its last line marked :data:`_MARK`)."""
    line = [ln for ln in stdout.splitlines() if ln.startswith(_MARK)][-1]
    return json.loads(line[len(_MARK):])


def _run_child(case: str, args: dict, *, sample_memory: bool = True, env_extra: dict | None = None) -> dict:
    """Run a child case in a fresh interpreter; its result plus time and memory.

    Returns the child's JSON result with ``process_wall_s`` (parent clock,
    interpreter start included), ``wait4_maxrss_kb`` (recorded only: on Linux
    it includes the RSS of this process at the time it spawned the child)
    and, on Linux, ``tree_rss_kb`` / ``tree_pss_kb`` (peak of the summed RSS /
    PSS of the child and its descendants, sampled every 50 ms),
    ``process_peak_kb`` (the largest ``VmHWM`` of any process of the tree) and
    ``sum_process_peaks_kb``.
    """
    code = "import sys; from kinsens.bench.suite import _child; _child(sys.argv[1:])"
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", code, case, json.dumps(args)], stdout=fo, stderr=fe,
                                env=_child_env(env_extra))
        sampler = _TreeSampler(proc.pid) if sample_memory else None
        if sampler is not None:
            sampler.start()
        try:
            _, status, ru = os.wait4(proc.pid, 0)
        finally:
            if sampler is not None:
                sampler.stop()
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read(), fe.read()
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child {case!r} failed with exit status {proc.returncode}:\n"
                           + "\n".join(stderr.splitlines()[-25:]))
    res = _child_result(stdout)
    res["process_wall_s"] = wall
    res["wait4_maxrss_kb"] = int(ru.ru_maxrss)  # on Linux includes the spawning parent's RSS: not used
    if sampler is not None and sampler.available and sampler.samples:
        hwm = dict(sampler.hwm_kb)
        if res.get("self_hwm_kb"):
            hwm[proc.pid] = max(hwm.get(proc.pid, 0), res["self_hwm_kb"])
        res["tree_rss_kb"] = sampler.peak_rss_kb
        res["tree_pss_kb"] = sampler.peak_pss_kb
        res["process_peak_kb"] = max(hwm.values()) if hwm else 0
        res["sum_process_peaks_kb"] = sum(hwm.values())
        res["tree_max_processes"] = sampler.max_processes
    return res


def _peak_gb(r: dict) -> float:
    """Peak memory of a child's tree: the larger of the sampled tree RSS and the largest process peak."""
    kb = max(r.get("tree_rss_kb", 0), r.get("process_peak_kb", 0)) or r["wait4_maxrss_kb"]
    return kb / 1024**2


# --------------------------------------------------------------------------- #
# machine facts and probes
# --------------------------------------------------------------------------- #
def _cpuinfo() -> dict:
    info = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if ":" not in line:
                    if info:
                        break
                    continue
                k, v = (s.strip() for s in line.split(":", 1))
                if k in ("model name", "cpu family", "model", "cpu MHz", "cache size") and k not in info:
                    info[k] = v
    except OSError:
        info["model name"] = platform.processor() or None
    return info


def _meminfo_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return None


def _blas_info() -> dict:
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        return {k: blas.get(k) for k in ("name", "version", "openblas configuration") if k in blas}
    except Exception:  # pragma: no cover - numpy-version dependent
        return {}


def _loadavg(all_three: bool = False):
    """The 1-minute load average (or all three), None where unavailable."""
    try:
        la = os.getloadavg()
    except (AttributeError, OSError):  # pragma: no cover - platform dependent
        return None
    return [round(x, 2) for x in la] if all_three else round(la[0], 2)


def _machine() -> dict:
    versions = {"python": sys.version.split()[0], "implementation": platform.python_implementation()}
    for pkg in PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = None
    env = {k: os.environ.get(k) for k in THREAD_ENV}
    env.update({k: v for k, v in os.environ.items() if k.startswith("OPENBLAS")})
    cpu = _cpuinfo()
    return {"cpu_model": cpu.get("model name"), "cpu": cpu, "nproc": os.cpu_count(), "nproc_affinity": affinity,
            "memory_gb": _meminfo_gb(), "platform": platform.platform(), "versions": versions,
            "blas": _blas_info(), "thread_env": env, "loadavg_start": _loadavg(all_three=True)}


#: seconds between launching the probe's processes and their common start: more than a child's start-up (its
#: interpreter and kinsens' imports, ~0.5 s, longer for two at once), so that the two loops overlap from start to
#: end (with 0.4 s one loop could start late and the capacity read 3.7x)
_PROBE_START_S = 2.0


def _alone_and_pair(case: str, args: dict, alone_start_s: float, pair_start_s: float, repeats: int) -> dict:
    """The child ``case`` run alone, then as two processes at once from a common start, ``repeats`` times: the
    wall times and, per repeat, the capacity ``2 alone / slower of the pair`` (a repeat in which a copy reported
    it missed the common start, ``late``, is not counted), and their median."""
    code = "import sys; from kinsens.bench.suite import _child; _child(sys.argv[1:])"
    alone_s, pairs, caps = [], [], []
    for _ in range(repeats):
        alone = _run_child(case, {**args, "start": time.time() + alone_start_s}, sample_memory=False)["wall_s"]
        start = time.time() + pair_start_s
        procs = [subprocess.Popen([sys.executable, "-c", code, case, json.dumps({**args, "start": start})],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_child_env())
                 for _ in range(2)]
        got = [_child_result(p.communicate()[0]) for p in procs]
        if any(g.get("late") for g in got):  # a copy started after the other: not a measurement of two at once
            continue
        pair = [g["wall_s"] for g in got]
        alone_s.append(alone)
        pairs.append(pair)
        caps.append(2.0 * alone / max(pair))
    return {"alone_s": alone_s, "pair_s": pairs, "capacities": caps,
            "capacity": float(np.median(caps)) if caps else float("nan")}


def _probe_parallel(seconds: float, repeats: int = 3) -> dict:
    """CPU-bound loop alone vs two copies at once, ``repeats`` times (median): the ceiling of an n_jobs=2
    speed-up. The machine's capacity varies from minute to minute where the host shares its CPUs (single probes
    of 1 s read 1.0x to 1.5x within a minute on this VM), hence the repeats; ``capacities`` keeps each."""
    t0 = time.perf_counter()
    s = 0
    for i in range(200_000):
        s += i
    per_it = (time.perf_counter() - t0) / 200_000
    iterations = max(100_000, int(seconds / per_it))
    return _alone_and_pair("spin", {"iterations": iterations}, _PROBE_START_S / 2, _PROBE_START_S, repeats)


def _kernel_task(spec, ctx, samples: int, poses: int) -> tuple:
    """The arguments of one closed-loop Sobol chunk task of the flagship at ``samples`` over its first ``poses``
    poses, as the driver builds them (the design's and the bootstrap's recipes)."""
    from kinsens.montecarlo.designs import ResampleRecipe, sample_methods
    from kinsens.pipeline import mc_config
    from kinsens.seeds import spawn, study_seeds

    mech, tol = ctx.mechanism, ctx.tolerances
    cfg = mc_config(spec, samples=samples, n_jobs=1)
    seeds = study_seeds(spec.seed)
    X = sample_methods(["sobol"], tol, cfg, seeds)
    q = ctx.workspace.q[:poses]
    return (mech, "closed-loop", q, mech.jacobian("closed-loop", q), tol.active, X,
            ResampleRecipe.of(cfg.samples, cfg.bootstrap, seeds["bootstrap"]), spawn(seeds["pose"], poses), cfg, [])


def _probe_kernel(study_path: Path, samples: int, poses: int, chunks: int, repeats: int = 3) -> dict:
    """The chunk kernel alone vs two copies at once (each a process running ``chunks`` chunk tasks from a common
    start, no joblib): the ceiling an n_jobs = 2 Monte-Carlo stage can reach on this machine. It can lie below
    the CPU-bound loop's of :func:`_probe_parallel`: the kernel also shares what the two vCPUs share (caches,
    memory bandwidth, on hyperthreads the vector units)."""
    start_s = 3 * _PROBE_START_S  # the study's imports and the first chunk before the common start
    return _alone_and_pair("kernel_spin", {"study": str(study_path), "samples": samples, "poses": poses,
                                           "chunks": chunks}, start_s, start_s, repeats)


def _gemm_times(budget_s: float) -> list[float]:
    """Per-call times (ms) of the gemm shape saltelli_indices issues ((7, 26, 2048) @ (2048, 100))."""
    rng = np.random.default_rng(0)
    G = rng.normal(size=(7, 26, 2048))
    C = rng.integers(0, 3, size=(100, 2048)).astype(float)
    np.matmul(G, C.T)
    ts = []
    t_end = time.perf_counter() + budget_s
    while (time.perf_counter() < t_end or len(ts) < 5) and len(ts) < 400:
        t0 = time.perf_counter()
        np.matmul(G, C.T)
        ts.append(1e3 * (time.perf_counter() - t0))
    return ts


def _probe_blas(budget_s: float) -> dict:
    """The bootstrap gemm in this process, and in a child limited to one BLAS thread.

    The child (``OPENBLAS_NUM_THREADS=1`` etc. in *its* environment only) is a
    diagnostic reference: no benchmark figure is measured with it. A
    ``stall_ratio`` well above 1 means that multi-threaded BLAS in this process
    waits for CPUs held by other processes.
    """
    here = stats(_gemm_times(budget_s), "ms")
    one = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    ref = _run_child("gemm", {"budget_s": budget_s}, sample_memory=False, env_extra=one)
    child = stats(ref["ms"], "ms")
    return {"in_process": here, "one_thread_child": child, "stall_ratio": here["median"] / child["median"]}


# --------------------------------------------------------------------------- #
# case 1: exact FK throughput
# --------------------------------------------------------------------------- #
def _trig_loop(p11, p12, out):
    """cos and sin of both motor angles per element, compiled: the sin/cos throughput of a compiled loop."""
    P, n = p11.shape
    for p in range(P):
        for j in range(n):
            out[p, j] = math.cos(p11[p, j]) + math.sin(p11[p, j]) + math.cos(p12[p, j]) + math.sin(p12[p, j])


_JIT: dict = {}


def _compiled_trig():
    if "trig" not in _JIT:
        from kinsens.mechanisms.compiled import jit

        _JIT["trig"] = jit(_trig_loop)
    return _JIT["trig"]


_JIT_CHILD = """
import json, time
t0 = time.perf_counter()
import numpy as np
from kinsens.mechanisms.gough_stewart import GoughStewart
from kinsens.mechanisms.par2 import PAR2
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
m = PAR2()
m._closed_loop_position(m.example_poses(), np.zeros((4, 12)), compiled=True)
t3 = time.perf_counter()
h = GoughStewart()
h.perturbed_position("closed-loop", h.example_poses(), np.zeros((4, 42)), compiled=True)
t4 = time.perf_counter()
print("KINSENS-JIT " + json.dumps({"import_kinsens_s": t1 - t0, "import_numba_s": t2 - t1, "par2_first_call_s": t3 - t2,
                                   "hexapod_first_call_s": t4 - t3}))
"""


def _jit_times(cold: bool) -> dict:
    """First-call times of the compiled kernels in a fresh process: compile (empty cache) or cached load."""
    env = _child_env()
    with tempfile.TemporaryDirectory() as tmp:
        if cold:
            env["NUMBA_CACHE_DIR"] = tmp  # an empty cache: numba compiles (and fills it)
        out = {}
        for what in (("compile", "cached_load") if cold else ("cached_load",)):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-c", _JIT_CHILD], env=env, capture_output=True, text=True,
                               check=True)
            line = [x for x in r.stdout.splitlines() if x.startswith("KINSENS-JIT ")][-1]
            out[what] = dict(json.loads(line[len("KINSENS-JIT "):]), process_s=time.perf_counter() - t0)
    return out


def _case_fk(s: BenchSettings, spec, ctx) -> dict:
    from kinsens.mechanisms import compiled

    mech = ctx.mechanism
    q = ctx.workspace.q
    X = _saltelli_samples(ctx, spec, s.fk_samples)
    P, n = len(q), len(X)
    n_eval = P * n
    fk = lambda: mech.perturbed_position("closed-loop", q, X)  # noqa: E731
    pos, ok = fk()
    # trigonometric floor: cos and sin of the two perturbed motor angles, alone
    p11 = q[:, 0, None] + X[None, :, 4]
    p12 = q[:, 2, None] + X[None, :, 10]
    trig = lambda: (np.cos(p11), np.sin(p11), np.cos(p12), np.sin(p12))  # noqa: E731
    # both kernels of the closed loop, whichever is the default
    have_numba = compiled.available()
    np_fk = lambda: mech._closed_loop_position(q, X, compiled=False)  # noqa: E731
    nb_fk = (lambda: mech._closed_loop_position(q, X, compiled=True)) if have_numba else None  # noqa: E731
    if have_numba:
        trig_out = np.empty(p11.shape)
        nb_trig = lambda: _compiled_trig()(p11, p12, trig_out)  # noqa: E731
        nb_trig()
        nb_pos, nb_ok = nb_fk()
        np_pos, np_ok = np_fk()
        kern_diff = float(np.abs(nb_pos - np_pos)[:, nb_ok].max()) if nb_ok.any() else float("nan")
        kern_flags = int((nb_ok != np_ok).sum())

    nominal = [tuple(map(float, row)) for row in mech._chain]
    side = mech._nominal_side(q)
    Xp = X[: s.fk_python_rows]
    Xf = X[: s.fk_fsolve_rows]
    C0 = mech.forward(q)
    py = lambda: _python_loop(nominal, q, side, Xp)  # noqa: E731
    fs = lambda: _fsolve_loop(nominal, q, side, C0, Xf)  # noqa: E731
    py_pos = py()
    fs_pos, ier = fs()
    py_diff = float(np.nanmax(np.abs(py_pos - pos[:, :, : len(Xp)])))

    # interleaved repeats, so that every timing sees the same background load
    t_fk, t_trig, t_py, t_fs, t_np, t_nb, t_nbt = [], [], [], [], [], [], []
    for r in range(s.repeats):
        t_fk += _repeat(fk, 1)
        t_trig += _repeat(trig, 1)
        t_np += _repeat(np_fk, 1)
        if have_numba:
            t_nb += _repeat(nb_fk, 1)
            t_nbt += _repeat(nb_trig, 1)
        if r < 3:
            t_py += _repeat(py, 1)
            t_fs += _repeat(fs, 1)
    conv = ier == 1
    ref = pos[:, :, : len(Xf)]
    fs_diff = float(np.abs(fs_pos - ref)[:, conv].max()) if conv.any() else float("nan")
    fs_diff_all = float(np.abs(fs_pos - ref).max())

    n_py, n_fs = P * len(Xp), P * len(Xf)
    fig = {
        "kinsens_fk": _rate(n_eval, t_fk),
        "numpy_fk": _rate(n_eval, t_np),
        "trig_floor": _rate(n_eval, t_trig),
        "pure_python": _rate(n_py, t_py),
        "fsolve": _rate(n_fs, t_fs),
        "kinsens_fk_time": stats(t_fk, "s"),
        "trig_floor_time": stats(t_trig, "s"),
    }
    if have_numba:
        fig["numba_fk"] = _rate(n_eval, t_nb)
        fig["numba_trig"] = _rate(n_eval, t_nbt)
    med = {k: fig[k]["median"] for k in fig if not k.endswith("_time")}
    fastest_trig = max(med["trig_floor"], med.get("numba_trig", 0.0))
    res = {
        "setup": {"poses": P, "machines_per_pose": n, "evaluations": n_eval, "saltelli_N": s.fk_samples,
                  "python_evaluations": n_py, "fsolve_evaluations": n_fs, "failed_assemblies": int((~ok).sum()),
                  "default_kernel": "numba" if compiled.enabled() else "numpy"},
        "figures": fig,
        "ratios": {"vs_fsolve": med["kinsens_fk"] / med["fsolve"],
                   "vs_python": med["kinsens_fk"] / med["pure_python"],
                   "vs_trig_floor": med["kinsens_fk"] / med["trig_floor"],
                   "vs_fastest_trig": med["kinsens_fk"] / fastest_trig},
        "values": {"evals_per_s": med["kinsens_fk"], "fastest_trig_per_s": fastest_trig},
        "checks": {"python_max_abs_diff_mm": py_diff, "fsolve_converged": int(conv.sum()),
                   "fsolve_not_converged": int((~conv).sum()), "fsolve_max_abs_diff_converged_mm": fs_diff,
                   "fsolve_max_abs_diff_all_mm": fs_diff_all},
    }
    if have_numba:
        res["ratios"]["numba_vs_numpy"] = med["numba_fk"] / med["numpy_fk"]
        res["checks"].update({"numba_numpy_max_abs_diff_mm": kern_diff, "numba_numpy_flag_differences": kern_flags})
        res["jit"] = _jit_times(cold=not s.quick)
    if res["ratios"]["vs_trig_floor"] < 0.5:
        res["profile"] = _profile(fk)
        res["array_mb"] = n_eval * 8 / 1e6
    return res


# --------------------------------------------------------------------------- #
# case 2: multi-output Sobol analysis
# --------------------------------------------------------------------------- #
def _case_sobol(s: BenchSettings, spec, ctx) -> dict:
    from SALib.analyze import sobol as salib_sobol

    from kinsens.gsa.sobol import saltelli_indices

    mech, q = ctx.mechanism, ctx.workspace.q
    X = _saltelli_samples(ctx, spec, s.sobol_samples)
    D = int(ctx.tolerances.active.sum())
    e, ok = mech.error("closed-loop", q, X)
    norm = np.sqrt(np.einsum("kpn,kpn->pn", e, e))
    Y = np.ascontiguousarray(np.concatenate([e, norm[None]], axis=0).transpose(1, 0, 2))  # (P, 3, n)
    del e, norm
    if not ok.all():  # pragma: no cover - the flagship assembles everywhere
        Y[~ok.all(axis=1)] = 0.0
    P, K, n_rows = Y.shape
    M = P * K
    R, seed = spec.bootstrap, 7
    run = lambda: saltelli_indices(Y, D, num_resamples=R, seed=seed)  # noqa: E731
    est = run()

    prob = ctx.tolerances.salib_problem()
    picks = [(int(p), int(k)) for p, k in zip(np.linspace(0, P - 1, s.sobol_salib_outputs).round().astype(int),
                                              np.arange(s.sobol_salib_outputs) % K)]
    t_k, t_s, d_pt, d_conf = [], [], 0.0, 0.0
    for rep in range(s.repeats):  # interleaved: kinsens, then SALib, per repeat
        t_k += _repeat(run, 1)
        if rep >= 3:
            continue
        for p, k in picks:
            t0 = time.perf_counter()
            r = salib_sobol.analyze(prob, Y[p, k], calc_second_order=False, num_resamples=R,
                                    conf_level=spec.conf_level, seed=seed)
            t_s.append(time.perf_counter() - t0)
            if rep == 0:
                d_pt = max(d_pt, float(np.abs(r["S1"] - est.S1[p, k]).max()),
                           float(np.abs(r["ST"] - est.ST[p, k]).max()))
                d_conf = max(d_conf, float(np.abs(r["S1_conf"] - est.S1_conf[p, k]).max()),
                             float(np.abs(r["ST_conf"] - est.ST_conf[p, k]).max()))
    if not d_pt <= 1e-10:
        raise AssertionError(f"kinsens' Sobol point estimates differ from SALib's by {d_pt:.3g} (> 1e-10) on the "
                             f"outputs {picks}.")
    fig = {
        "kinsens_total": stats(t_k, "s"),
        "kinsens_per_output": stats([t / M for t in t_k], "s"),
        "salib_per_output": stats(t_s, "s"),
        "salib_extrapolated_total": stats([t * M for t in t_s], "s"),
    }
    res = {
        "setup": {"poses": P, "outputs_per_pose": K, "outputs": M, "D": D, "saltelli_N": s.sobol_samples,
                  "rows": n_rows, "num_resamples": R, "salib_outputs_timed": picks},
        "figures": fig,
        "ratios": {"vs_salib": fig["salib_per_output"]["median"] / fig["kinsens_per_output"]["median"]},
        "checks": {"point_estimates_max_abs_diff": d_pt, "conf_max_abs_diff_same_seed": d_conf,
                   "point_estimates_equal_1e-10": bool(d_pt <= 1e-10)},
    }
    if res["ratios"]["vs_salib"] < 20.0:
        res["profile"] = _profile(run)
    return res


# --------------------------------------------------------------------------- #
# case 3: whole study vs the plain SALib pipeline
# --------------------------------------------------------------------------- #
def _case_study(s: BenchSettings, spec, study_path: Path) -> dict:
    args = {"study": str(study_path), "samples": s.study_samples, "quick": s.study_quick}
    # timed runs without the memory sampler (it reads /proc/<pid>/smaps_rollup of every process of the tree
    # every 50 ms: measured 0.2-1.2 s more on the flagship's ~8 s), then one sampled run for the memory figures;
    # study_repeats = 0 (the quick suite, a smoke test): the sampled run gives the times too
    runs = [_run_child("study", args, sample_memory=False) for _ in range(s.study_repeats)]
    mem_run = _run_child("study", args)
    runs = runs or [mem_run]
    from kinsens.pipeline import mc_config, prepare

    ctx = prepare(spec)
    P_all = ctx.workspace.n_poses
    poses = sorted(set(np.linspace(0, P_all - 1, s.baseline_poses).round().astype(int).tolist()))
    cfg = mc_config(spec, samples=s.study_samples, quick=s.study_quick)
    base = _run_child("salib", {"study": str(study_path), "poses": poses, "samples": cfg.samples,
                                "bootstrap": cfg.bootstrap})
    scale = P_all / len(poses)
    models = [m for m in ("closed-loop", "chain-sum") if m in base]
    measured = sum(base[m]["sample_s"] + base[m]["evaluate_s"] + base[m]["analyse_s"] for m in models)
    extrap = sum(base[m]["sample_s"] + scale * (base[m]["evaluate_s"] + base[m]["analyse_s"]) for m in models)
    t_k = [r["wall_s"] for r in runs]
    mem_k = [_peak_gb(mem_run)]
    fig = {
        "kinsens_study": stats(t_k, "s"),
        "kinsens_study_process": stats([r["process_wall_s"] for r in runs], "s"),
        "kinsens_study_memory_sampled": stats([mem_run["wall_s"]], "s"),
        "kinsens_peak_rss": stats(mem_k, "GB"),
        "kinsens_peak_tree_pss": stats([mem_run.get("tree_pss_kb", float("nan")) / 1024**2], "GB"),
        "kinsens_peak_process_rss": stats([mem_run.get("process_peak_kb", float("nan")) / 1024**2], "GB"),
        "salib_measured_subset": stats([measured], "s"),
        "salib_extrapolated": stats([extrap], "s"),
        "salib_peak_rss_subset": stats([_peak_gb(base)], "GB"),
    }
    for stage in runs[0].get("stages_s", {}):
        fig[f"kinsens_stage{stage if stage.startswith('_') else '_' + stage}"] = stats(
            [r["stages_s"][stage] for r in runs], "s")
    # the figures stage writes the CSVs and renders the report while the figure workers draw; the report stage
    # then fills in the figures
    fig["kinsens_figures_and_report"] = stats([r["stages_s"].get("figures", 0.0) + r["stages_s"].get("report", 0.0)
                                               for r in runs], "s")
    for m in models:
        for part in ("sample_s", "evaluate_s", "analyse_s"):
            v = base[m][part] * (scale if part != "sample_s" else 1.0)
            fig[f"salib_{m}_{part[:-2]}_extrapolated"] = stats([v], "s")
    res = {
        "setup": {"study": str(study_path), "samples": cfg.samples, "bootstrap": cfg.bootstrap,
                  "quick": s.study_quick, "models": models, "poses": P_all, "baseline_poses": len(poses),
                  "baseline_pose_index": poses, "baseline_rows": base.get("n_rows"),
                  "kinsens_n_jobs": cfg.n_jobs, "kinsens_methods": list(spec.methods),
                  "kinsens_figures": runs[0].get("n_figures"), "timed_unsampled": runs[0] is not mem_run},
        "figures": fig,
        "ratios": {"vs_salib": extrap / fig["kinsens_study"]["median"],
                   "memory_salib_subset_over_kinsens": fig["salib_peak_rss_subset"]["median"]
                   / fig["kinsens_peak_rss"]["median"]},
        "values": {"flagship_s": fig["kinsens_study"]["median"],
                   "figures_report_s": fig["kinsens_figures_and_report"]["median"]},
    }
    if res["ratios"]["vs_salib"] < 40.0 and not s.quick:
        pr = _run_child("study", {"study": str(study_path), "samples": s.study_samples, "quick": s.study_quick,
                                  "profile": True}, sample_memory=False)
        res["profile"] = pr["profile"]
        res["profile_kinsens"] = pr["profile_kinsens"]
        res["profile_wall_s"] = pr["wall_s"]
    return res


# --------------------------------------------------------------------------- #
# case 4: scaling
# --------------------------------------------------------------------------- #
def _case_scaling(s: BenchSettings, spec, ctx) -> dict:
    from kinsens.montecarlo import run_monte_carlo
    from kinsens.pipeline import mc_config

    mech, ws, tol = ctx.mechanism, ctx.workspace, ctx.tolerances
    P = ws.n_poses
    D = int(tol.active.sum())

    def run(n, n_jobs, chunk=None):
        cfg = mc_config(spec, samples=n, n_jobs=n_jobs, backend="loky")
        if chunk is not None:
            from dataclasses import replace

            cfg = replace(cfg, chunk_poses=chunk)
        return lambda: run_monte_carlo(mech, "closed-loop", ws.q, tol, ["sobol"], cfg, spec.seed,
                                       labels=ws.labels, points=ws.points)

    n_big = s.scaling_samples[-1]
    rows = n_big * (D + 2)
    from kinsens.montecarlo.driver import balanced_chunk_poses, balanced_chunks

    default_chunk = balanced_chunk_poses(P, rows, 2)  # the driver's default at n_jobs = 2 (its largest chunk)
    n_chunks = balanced_chunks(P, rows, 2)
    even_chunk = math.ceil(P / 8)

    run(s.scaling_samples[0], 2, even_chunk)()  # warm-up: start both loky workers, import everything
    reps = s.speedup_repeats
    t1, t2e = {}, {}
    for n in s.scaling_samples:  # interleaved: n_jobs=1, then n_jobs=2 with 8 chunks, per repeat
        t1[n], t2e[n] = [], []
        for _ in range(reps):
            t1[n] += _repeat(run(n, 1), 1)
            t2e[n] += _repeat(run(n, 2, even_chunk), 1)
    t2 = _repeat(run(n_big, 2), reps)  # default chunking
    work = [n * P for n in s.scaling_samples]
    slope = loglog_slope(work, [float(np.median(t1[n])) for n in s.scaling_samples])
    fig = {f"n_jobs1_N{n}": stats(t1[n], "s") for n in s.scaling_samples}
    fig.update({f"n_jobs2_8chunks_N{n}": stats(t2e[n], "s") for n in s.scaling_samples})
    fig[f"n_jobs2_default_chunks_N{n_big}"] = stats(t2, "s")
    res = {
        "setup": {"poses": P, "samples": list(s.scaling_samples), "work_range": work[-1] / work[0],
                  "speedup_N": n_big, "default_chunk_poses": default_chunk, "default_chunks": n_chunks,
                  "even_chunk_poses": even_chunk, "bootstrap": spec.bootstrap, "repeats": reps},
        "figures": fig,
        "ratios": {"speedup": float(np.median(t1[n_big]) / np.median(t2)),
                   "speedup_8chunks": float(np.median(t1[n_big]) / np.median(t2e[n_big])),
                   "speedup_best_of_repeats": float(min(t1[n_big]) / min(t2))},
        "values": {"slope": slope,
                   "slope_best_of_repeats": loglog_slope(work, [min(t1[n]) for n in s.scaling_samples]),
                   "slope_n_jobs2_8chunks": loglog_slope(work, [float(np.median(t2e[n]))
                                                                for n in s.scaling_samples])},
    }
    if not 0.95 <= slope <= 1.05:
        res["profile_small"] = _profile(run(s.scaling_samples[0], 1))
        res["profile_large"] = _profile(run(n_big, 1))
    if res["ratios"]["speedup"] < 1.8:
        # Amdahl: the part of the n_jobs=1 run outside the per-chunk tasks stays serial in the parent
        pr = cProfile.Profile()
        fn = run(n_big, 1)
        t0 = time.perf_counter()
        pr.enable()
        fn()
        pr.disable()
        total = time.perf_counter() - t0
        every = _profile_rows(pr, 10**6, by="cumtime_s", only=f"kinsens{os.sep}")
        rows = every[:10]
        chunk = sum(r["cumtime_s"] for r in every if r["function"].endswith("(chunk_task)"))
        # the design's draw (once per process, inside its first chunk task; cached from the warm-up if the
        # same study ran before in this process)
        sample = sum(r["cumtime_s"] for r in every if r["function"].endswith(("(_cached_design)",
                                                                             "(_cached_resample_index)")))
        serial = max(0.0, 1.0 - chunk / total)
        res["profile_kinsens"] = rows
        res["values"].update({"serial_fraction": serial, "sampling_fraction": sample / total,
                              "amdahl_bound_2_workers": 1.0 / (serial + (1.0 - serial) / 2.0)})
        if not s.quick:  # the kernel's own two-process ceiling (~30 s: two repeats of one and two processes)
            kp = _probe_kernel(Path(spec.path), n_big, default_chunk, chunks=10, repeats=2)
            res["kernel_probe"] = kp
            res["values"]["kernel_capacity"] = kp["capacity"]
    return res


# --------------------------------------------------------------------------- #
# case 5: memory
# --------------------------------------------------------------------------- #
def _case_memory(s: BenchSettings, spec, study_path: Path) -> dict:
    r = _run_child("memory", {"study": str(study_path), "samples": s.memory_samples,
                              "grid": list(s.memory_grid)})
    nan = float("nan")
    fig = {
        "peak_rss": stats([_peak_gb(r)], "GB"),
        "peak_tree_rss_sampled": stats([r.get("tree_rss_kb", nan) / 1024**2], "GB"),
        "peak_tree_pss_sampled": stats([r.get("tree_pss_kb", nan) / 1024**2], "GB"),
        "peak_process_rss": stats([r.get("process_peak_kb", nan) / 1024**2], "GB"),
        "peak_main_process_rss": stats([r.get("self_hwm_kb", nan) / 1024**2], "GB"),
        "sum_of_process_peaks": stats([r.get("sum_process_peaks_kb", nan) / 1024**2], "GB"),
        "wall": stats([r["wall_s"]], "s"),
    }
    return {
        "setup": {"samples": s.memory_samples, "grid": list(s.memory_grid), "poses": r["n_poses"],
                  "rows": r["n_rows"], "bootstrap": r["bootstrap"], "n_jobs": r["n_jobs"],
                  "max_processes": r.get("tree_max_processes")},
        "figures": fig,
        "values": {"peak_gb": fig["peak_rss"]["median"], "peak_pss_gb": fig["peak_tree_pss_sampled"]["median"]},
    }


# --------------------------------------------------------------------------- #
# case 6: the generic loop-closure solver against PAR2's closed form
# --------------------------------------------------------------------------- #
def _case_closure(s: BenchSettings, spec, ctx) -> dict:
    from kinsens.mechanisms.closure import par2_perturbed_position

    mech, q = ctx.mechanism, ctx.workspace.q  # the flagship's PAR2 and its 105 poses
    X = _saltelli_samples(ctx, spec, s.closure_samples)
    P, n = len(q), len(X)
    closed = lambda: mech.perturbed_position("closed-loop", q, X)  # noqa: E731
    generic = lambda: par2_perturbed_position(mech, q, X)  # noqa: E731
    pos_c, ok_c = closed()
    pos_g, ok_g, res = generic()
    both = ok_c & ok_g
    diff = float(np.abs(pos_g - pos_c)[:, both].max()) if both.any() else float("nan")
    mismatch = int((ok_c != ok_g).sum())
    if not (diff <= 1e-9 and mismatch == 0):
        raise AssertionError(f"The generic closure solver differs from PAR2's closed form: max |difference| "
                             f"{diff:.3g} mm (> 1e-9) or {mismatch} machines assembled by only one of them.")
    t_c, t_g = [], []
    for _ in range(s.repeats if s.quick else 3):  # interleaved
        t_c += _repeat(closed, 1)
        t_g += _repeat(generic, 1)
    n_eval = P * n
    fig = {"closed_form": _rate(n_eval, t_c), "generic_solver": _rate(n_eval, t_g),
           "closed_form_time": stats(t_c, "s"), "generic_solver_time": stats(t_g, "s")}
    it = res.iterations
    return {
        "setup": {"poses": P, "machines_per_pose": n, "evaluations": n_eval, "saltelli_N": s.closure_samples},
        "figures": fig,
        "ratios": {"time_generic_over_closed_form": fig["generic_solver_time"]["median"]
                   / fig["closed_form_time"]["median"]},
        "values": {"max_abs_diff_mm": diff},
        "checks": {"max_abs_diff_mm": diff, "equal_1e-9": True, "ok_mismatch": mismatch,
                   "failed_assemblies": int((~ok_c).sum()), "solver_status": res.counts(),
                   "solver_iterations_mean": float(it.mean()), "solver_iterations_max": int(it.max()),
                   "solver_full_newton_entries": int(res.n_newton)},
    }


# --------------------------------------------------------------------------- #
# case 7: exact FK of the hexapod against a per-sample fsolve
# --------------------------------------------------------------------------- #
def _rotvec_matrix(w0: float, w1: float, w2: float) -> np.ndarray:
    """``exp([w]x)`` of one rotation vector (Rodrigues; first order below 1e-12 rad)."""
    th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    K = K / th
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _hexapod_residual(x, R_nom, Pp, Ab, L):
    """Six leg equations ``|o + R p_i - b_i| - l_i``; ``x = (o, w)``, ``R = exp([w]x) R_nom``."""
    R = _rotvec_matrix(x[3], x[4], x[5]) @ R_nom
    r = x[:3] + Pp @ R.T - Ab
    return np.sqrt((r * r).sum(axis=1)) - L


def _hexapod_fsolve_loop(mech, q, dp):
    """Per-sample fsolve of the six leg equations from the nominal pose; (out (6, P, n), ier (P, n)).

    ``out`` as ``GoughStewart.perturbed_position``: tool point (mm) and the
    rotation vector of ``R_perturbed R_nominal^T`` (rad, here the solved ``w``).
    """
    from scipy.optimize import fsolve

    P, n = len(q), len(dp)
    o, R = mech._platform_frames(q[:, 6:])
    d = dp.reshape(n, 6, 7)
    b, pj, tool = mech.base_joints, mech.platform_joints, mech._tool
    out = np.empty((6, P, n))
    ier = np.empty((P, n), dtype=int)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for p in range(P):
            x0 = np.concatenate([o[p], np.zeros(3)])
            for k in range(n):
                sol, _, flag, _ = fsolve(_hexapod_residual, x0,
                                         args=(R[p], pj + d[k, :, 3:6], b + d[k, :, 0:3], q[p, :6] + d[k, :, 6]),
                                         full_output=True)
                out[:3, p, k] = sol[:3] + (_rotvec_matrix(*sol[3:]) @ R[p]) @ tool
                out[3:, p, k] = sol[3:]
                ier[p, k] = flag
    return out, ier


def _hexapod_context():
    from kinsens.pipeline import prepare
    from kinsens.study.spec import load_study

    path = _find_study(HEXAPOD_STUDY, "the hexapod study file")
    spec = load_study(path)
    return path, spec, prepare(spec)


def _case_hexapod_fk(s: BenchSettings, hex_ctx) -> dict:
    path, spec, ctx = hex_ctx
    mech, tol = ctx.mechanism, ctx.tolerances
    q_all = ctx.workspace.q
    P_all = len(q_all)
    if s.hexapod_poses is None or s.hexapod_poses >= P_all:
        q = q_all
    else:
        q = q_all[np.unique(np.linspace(0, P_all - 1, s.hexapod_poses).round().astype(int))]
    dp = tol.sample(s.hexapod_samples, np.random.default_rng(spec.seed))
    P, n = len(q), len(dp)
    n_eval = P * n
    fk = lambda: mech.perturbed_position("closed-loop", q, dp)  # noqa: E731
    pos, ok = fk()
    status = dict(mech.last_status)
    from kinsens.mechanisms import compiled

    have_numba = compiled.available()
    np_fk = lambda: mech.perturbed_position("closed-loop", q, dp, compiled=False)  # noqa: E731
    nb_fk = lambda: mech.perturbed_position("closed-loop", q, dp, compiled=True)  # noqa: E731
    kern = {}
    if have_numba:
        a, oka = nb_fk()
        sa = dict(mech.last_status)
        b, okb = np_fk()
        both = oka & okb
        kern = {"numba_numpy_status_equal": sa == dict(mech.last_status),
                "numba_numpy_flag_differences": int((oka != okb).sum()),
                "numba_numpy_max_abs_diff_position_mm": float(np.abs(a - b)[:3][:, both].max()) if both.any() else float("nan"),
                "numba_numpy_max_abs_diff_rotation_rad": float(np.abs(a - b)[3:][:, both].max()) if both.any() else float("nan")}
    dpf = dp[: s.hexapod_fsolve_rows]
    fs = lambda: _hexapod_fsolve_loop(mech, q, dpf)  # noqa: E731
    fs_pos, ier = fs()
    t_fk, t_fs, t_np, t_nb = [], [], [], []
    for r in range(s.repeats if s.quick else 3):  # interleaved
        t_fk += _repeat(fk, 1)
        t_np += _repeat(np_fk, 1)
        if have_numba:
            t_nb += _repeat(nb_fk, 1)
        if r < 2:
            t_fs += _repeat(fs, 1)
    ref = pos[:, :, : len(dpf)]
    conv = (ier == 1) & ok[:, : len(dpf)]
    d = np.abs(fs_pos - ref)
    n_fs = P * len(dpf)
    fig = {"kinsens_fk": _rate(n_eval, t_fk), "fsolve": _rate(n_fs, t_fs),
           "kinsens_fk_time": stats(t_fk, "s"), "fsolve_time_subset": stats(t_fs, "s"),
           "fsolve_extrapolated_time": stats([t * n_eval / n_fs for t in t_fs], "s"),
           "numpy_fk": _rate(n_eval, t_np)}
    ratios = {"vs_fsolve": fig["kinsens_fk"]["median"] / fig["fsolve"]["median"],
              "vs_fsolve_best_of_repeats": fig["kinsens_fk"]["max"] / fig["fsolve"]["max"],
              "numpy_vs_fsolve": fig["numpy_fk"]["median"] / fig["fsolve"]["median"]}
    if have_numba:
        fig["numba_fk"] = _rate(n_eval, t_nb)
        ratios["numba_vs_numpy"] = fig["numba_fk"]["median"] / fig["numpy_fk"]["median"]
    return {
        "setup": {"study": str(path), "poses": P, "machines_per_pose": n, "evaluations": n_eval,
                  "sources": int(mech.n_sources), "fsolve_evaluations": n_fs,
                  "default_kernel": "numba" if compiled.enabled() else "numpy"},
        "figures": fig,
        "ratios": ratios,
        "checks": {"failed_assemblies": int((~ok).sum()), "status": status, **kern,
                   "fsolve_converged": int((ier == 1).sum()), "fsolve_not_converged": int((ier != 1).sum()),
                   "fsolve_max_abs_diff_position_mm": float(d[:3][:, conv].max()) if conv.any() else float("nan"),
                   "fsolve_max_abs_diff_rotation_rad": float(d[3:][:, conv].max()) if conv.any() else float("nan")},
    }


# --------------------------------------------------------------------------- #
# case 8: the committed hexapod study
# --------------------------------------------------------------------------- #
def _case_hexapod_study(s: BenchSettings, hex_ctx) -> dict:
    path = hex_ctx[0]
    r = _run_child("hexapod_study", {"study": str(path), "n_jobs": 2, "quick": s.hexapod_study_quick,
                                     "samples": s.hexapod_study_samples})
    nan = float("nan")
    fig = {"study": stats([r["wall_s"]], "s"), "study_process": stats([r["process_wall_s"]], "s"),
           "peak_rss": stats([_peak_gb(r)], "GB"),
           "peak_tree_pss_sampled": stats([r.get("tree_pss_kb", nan) / 1024**2], "GB"),
           "peak_process_rss": stats([r.get("process_peak_kb", nan) / 1024**2], "GB")}
    for stage, v in r["stages_s"].items():
        fig[f"stage_{stage.strip('_')}"] = stats([v], "s")
    sobol_eval = r["samples"] * (r["active_sources"] + 2) * r["poses"] if "sobol" in r["methods"] else 0
    return {
        "setup": {"study": str(path), "quick": s.hexapod_study_quick, "n_jobs": r["n_jobs"], "samples": r["samples"],
                  "poses": r["poses"], "methods": r["methods"], "active_sources": r["active_sources"],
                  "sobol_fk_evaluations": sobol_eval, "max_processes": r.get("tree_max_processes")},
        "figures": fig,
        "values": {"study_s": r["wall_s"], "peak_gb": fig["peak_rss"]["median"]},
    }


# --------------------------------------------------------------------------- #
# case 9: simulated calibration of a 6R URDF arm
# --------------------------------------------------------------------------- #
def _case_calibration(s: BenchSettings) -> dict:
    from kinsens.calibration import analyse, simulate_calibration
    from kinsens.mechanisms import MECHANISMS
    from kinsens.mechanisms.base import ARCSEC_PER_RAD
    from kinsens.study.tolerances import tolerance_set

    urdf = _find_study(CALIBRATION_URDF, "the URDF file")
    arm = MECHANISMS["urdf"](file=str(urdf), tip_link="tool0", tool=[60.0, 0.0, 120.0, 0.0, 0.0, 0.0])
    tol = tolerance_set(arm.sources, linear=0.05, angular=0.01)  # as studies/kr16_calibration.toml
    rng = np.random.default_rng(16)
    qm, qe = arm.sample_poses(50, rng), arm.sample_poses(60, rng)
    dp = tol.sample(s.calibration_machines, rng)
    noise = {"noise_mm": 0.01, "noise_rad": 5.0 / ARCSEC_PER_RAD}
    kw = {"measure": "pose", "scale": tol, **noise}  # 4R + 2P + 6 = 30 base parameters
    run = lambda: simulate_calibration(arm, qm, qe, dp, seed=7, **kw)  # noqa: E731
    t_run = []
    for _ in range(2 if s.quick else 3):
        t_run += _repeat(run, 1)
    res = run()
    t0 = time.perf_counter()
    ident = analyse(arm, qm, kw["measure"], scale=tol, **noise)
    t_ident = time.perf_counter() - t0
    # baseline: the same function called once per machine (the identifiability analysis done once, reused)
    m = s.calibration_loop_machines
    t0 = time.perf_counter()
    for i in range(m):
        simulate_calibration(arm, qm, qe, dp[i: i + 1], seed=7, identifiability=ident, **kw)
    t_loop = time.perf_counter() - t0
    loop_total = t_ident + t_loop * len(dp) / m
    summ = res.summary().set_index(["group", "stage"])
    fig = {"calibration": stats(t_run, "s"),
           "identifiability_analysis": stats([t_ident], "s"),
           "per_machine_loop_subset": stats([t_loop], "s"),
           "per_machine_loop_extrapolated": stats([loop_total], "s")}
    return {
        "setup": {"urdf": str(urdf), "sources": int(arm.n_sources), "machines": len(dp), "measure": kw["measure"],
                  "measure_poses": len(qm), "eval_poses": len(qe), "noise_mm": noise["noise_mm"],
                  "noise_arcsec": 5.0, "base_parameters": int(res.identifiability.base_index.size),
                  "loop_machines": m},
        "figures": fig,
        "ratios": {"per_machine_loop_over_batched": loop_total / fig["calibration"]["median"]},
        "values": {"calibration_s": fig["calibration"]["median"],
                   "position_rms_before_mm": float(summ.loc[("position", "before"), "rms"]),
                   "position_rms_after_mm": float(summ.loc[("position", "after"), "rms"])},
        "checks": {"base_parameters": int(res.identifiability.base_index.size),
                   "assembled": int(np.asarray(res.assembled).sum())},
    }


# --------------------------------------------------------------------------- #
# targets, report
# --------------------------------------------------------------------------- #
def _targets(cases: dict) -> list[dict]:
    out = []
    for case, key, label, op, thr, unit in TARGETS:
        if case not in cases:  # a run of some cases only (main_bench(only=...))
            continue
        c = cases[case]
        v = c.get("ratios", {}).get(key, c.get("values", {}).get(key))
        if op == ">=":
            met = v >= thr
        elif op == "<":
            met = v < thr
        elif op == "<=":
            met = v <= thr
        else:
            met = thr[0] <= v <= thr[1]
        if case == "memory":
            st = c["setup"]
            label = f"peak PSS, N = 2^{int(math.log2(st['samples']))} x {st['poses']} poses (process tree)"
        elif case == "calibration":
            label = f"simulate_calibration, {c['setup']['machines']} machines, 6R URDF arm"
        elif case == "hexapod_study" and c["setup"]["quick"]:
            label = "gough_stewart study wall time (run, n_jobs = 2, quick)"
        out.append({"case": case, "key": key, "label": label, "value": float(v), "op": op,
                    "threshold": list(thr) if isinstance(thr, tuple) else thr, "unit": unit, "met": bool(met)})
    return out


def _g(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return f"{v:,}"
    av = abs(v)
    if av >= 1e5 or (0 < av < 1e-3):
        return f"{v:.{digits}g}"
    return f"{v:.{digits}g}" if av < 100 else f"{v:,.0f}"


def _fig_table(figs: dict) -> list[str]:
    lines = ["| figure | median | min | max | unit | n |", "|---|---|---|---|---|---|"]
    for k, f in figs.items():
        lines.append(f"| {k} | {_g(f['median'])} | {_g(f['min'])} | {_g(f['max'])} | {f['unit']} | {f['n']} |")
    return lines


def _profile_table(rows: list[dict], title: str, by: str = "own") -> list[str]:
    lines = [f"{title} (cProfile, top functions by {by} time):", "",
             "| function | calls | own time [s] | share | cumulative [s] |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| `{r['function']}` | {r['ncalls']} | {r['tottime_s']:.3f} | {100 * r['share']:.0f} % | "
                     f"{r['cumtime_s']:.3f} |")
    return lines + [""]


def _target_text(t: dict) -> str:
    thr = t["threshold"]
    if t["op"] == "in":
        return f"{thr[0]:g} – {thr[1]:g}"
    unit = {"x": "×", "fraction": "", "": ""}.get(t["unit"], " " + t["unit"])
    if t["unit"] == "fraction":
        return f"{t['op']} {100 * thr:.0f} %"
    return f"{t['op']} {thr:g}{unit}"


def _value_text(t: dict) -> str:
    v = t["value"]
    if t["unit"] == "fraction":
        return f"{100 * v:.0f} %"
    if t["unit"] == "x":
        return f"{_g(v)}×"
    if t["unit"]:
        return f"{_g(v)} {t['unit']}"
    return _g(v)


def _notes(report: dict) -> dict:
    """Plain-language notes per case (with the numbers of this run)."""
    c = report["cases"]
    probes = report["probes"]
    cap = probes["parallel"]["capacity"]
    t = {x["key"] + "@" + x["case"]: x for x in report["targets"]}
    notes = {k: [] for k in c}
    bj = probes["blas"]["in_process"]
    b1 = probes["blas"]["one_thread_child"]
    stall = probes["blas"]["stall_ratio"]
    blas_txt = (f"BLAS probe in this run: the bootstrap gemm takes {_g(bj['median'])} ms per call here "
                f"(max {_g(bj['max'])} ms) against {_g(b1['median'])} ms in a one-thread child, a stall ratio of "
                f"{stall:.1f}×")

    if "fk" in c:
        _notes_fk(c, t, notes)
    if "sobol" in c:
        _notes_sobol(c, t, notes, stall, blas_txt)
    if "study" in c:
        _notes_study(report, c, t, notes)
    if "scaling" in c:
        _notes_scaling(c, t, notes, cap, stall, blas_txt, probes["parallel"].get("capacities", [cap]))
    if "memory" in c:
        _notes_memory(c, notes)
    _notes_new(report, c, t, notes)
    _notes_scale(c, t, notes)
    return notes


def _notes_scale(c, t, notes):
    """Notes of the cases morris, startup, dask and projection (kinsens.bench.scale)."""
    if "morris" in c:
        m = c["morris"]
        notes["morris"].append(
            f"Equal to SALib's morris.analyze to {m['values']['max_rel_diff']:.1e} (relative to each output's "
            f"largest μ*) on {m['setup']['salib_outputs']} of the {m['setup']['outputs']} outputs; CPU time ratio "
            f"{m['ratios']['vs_salib']:.0f}× (best of repeats), {m['ratios']['vs_salib_median_cpu']:.0f}× "
            f"(median), wall {m['ratios']['vs_salib_wall']:.0f}×. With one seed per pose and 3 outputs per pose "
            "the cost is the per-seed bootstrap draws (the D·R·T draws SALib makes per output), their counts and "
            "one small product per input.")
    if "startup" in c:
        st = c["startup"]
        notes["startup"].append("Heavy modules loaded by `kinsens --help`: "
                                + (", ".join(st["heavy_modules"]) or "none") + ".")
    if "dask" in c and c["dask"].get("ratios"):
        d = c["dask"]
        notes["dask"].append(
            f"Per-pose results bit-identical to loky's (asserted). The cluster's per-task overhead is "
            f"{d['figures']['dask_per_task_overhead']['median']:.3g} ms through joblib's dask backend.")
    if "projection" in c:
        notes["projection"].append("\n".join(_scale.projection_lines(c["projection"])))


def _notes_fk(c, t, notes):
    fk = c["fk"]
    ck = fk["checks"]
    notes["fk"].append(
        f"All rates are evaluations (one perturbed machine at one pose) per second. The pure-Python loop agrees "
        f"with the kernel to {_g(ck['python_max_abs_diff_mm'])} mm. fsolve (no Jacobian, started from the "
        f"nominal point) converged in {ck['fsolve_converged']} of "
        f"{ck['fsolve_converged'] + ck['fsolve_not_converged']} evaluations (max deviation "
        f"{_g(ck['fsolve_max_abs_diff_converged_mm'])} mm where converged, "
        f"{_g(ck['fsolve_max_abs_diff_all_mm'])} mm overall).")
    if not t["vs_trig_floor@fk"]["met"]:
        f = fk["figures"]
        trig_share = f["trig_floor_time"]["median"] / f["kinsens_fk_time"]["median"]
        notes["fk"].append(
            f"**Trigonometric floor missed** ({_value_text(t['vs_trig_floor@fk'])} < 50 %): the four sin/cos "
            f"passes are {100 * trig_share:.0f} % of the kernel's time; the rest is about 30 element-wise "
            f"numpy passes (each a separate loop over a cache-sized block, with its own call overhead) between "
            f"the trigonometric calls. The profile shows the time inside `_closed_loop_position` (numpy ufuncs "
            f"are not profiled separately). Fusing those passes would need a compiled kernel (e.g. numba).")
    f, r = fk["figures"], fk["ratios"]
    if "numba_fk" in f:
        notes["fk"].append(
            f"Default kernel: {fk['setup']['default_kernel']} (`KINSENS_NO_NUMBA=1` selects numpy). The numba "
            f"kernel ({_g(f['numba_fk']['median'])} evaluations/s) against the numpy one "
            f"({_g(f['numpy_fk']['median'])}/s): {_g(r['numba_vs_numpy'])}× in this run; they differ by at most "
            f"{_g(ck['numba_numpy_max_abs_diff_mm'])} mm ({ck['numba_numpy_flag_differences']} assembly flags "
            f"differ). Sin/cos floors on the same angles: numpy's {_g(f['trig_floor']['median'])}/s, a compiled "
            f"loop's {_g(f['numba_trig']['median'])}/s; the numba kernel beats both because it takes "
            f"cos/sin(q + e) by angle addition from P + n trigonometric calls instead of P × n "
            f"(kinsens.mechanisms.compiled).")
        jt = fk.get("jit", {})
        parts = [f"{k.replace('_', ' ')}: numba import {_g(v['import_numba_s'])} s, first PAR2 call "
                 f"{_g(v['par2_first_call_s'])} s, first hexapod call {_g(v['hexapod_first_call_s'])} s"
                 for k, v in jt.items()]
        if parts:
            notes["fk"].append("Fresh processes (" + "; ".join(parts) + "). Every loky worker pays the import "
                               "and the cached load once.")


def _notes_sobol(c, t, notes, stall, blas_txt):
    so = c["sobol"]
    notes["sobol"].append(
        f"SALib's `sobol.analyze` timed on {len(so['setup']['salib_outputs_timed'])} outputs and extrapolated "
        f"per output; kinsens analyses all {so['setup']['outputs']} outputs in one call. Same samples, same "
        f"num_resamples ({so['setup']['num_resamples']}), same seed: point estimates agree to "
        f"{_g(so['checks']['point_estimates_max_abs_diff'])} (asserted ≤ 1e-10), half-widths to "
        f"{_g(so['checks']['conf_max_abs_diff_same_seed'])}.")
    k_tot = so["figures"]["kinsens_total"]
    if stall > 2 or k_tot["max"] > 3 * k_tot["min"] or not t["vs_salib@sobol"]["met"]:
        notes["sobol"].append(
            ("**Target missed** " + f"({_value_text(t['vs_salib@sobol'])}, target {_target_text(t['vs_salib@sobol'])}). " if not t["vs_salib@sobol"]["met"]
             else "") +
            f"kinsens' bootstrap is one BLAS gemm per output (inside `saltelli_indices`' own time in the profile), "
            f"run single-threaded as in the loky workers; its time follows what else holds the CPUs "
            f"({blas_txt}; kinsens repeats {_g(k_tot['min'])} – {_g(k_tot['max'])} s). SALib's bootstrap uses no "
            f"BLAS.")


def _notes_study(report, c, t, notes):
    st = c["study"]
    se = st["setup"]
    notes["study"].append(
        f"kinsens: `run_study` on `{Path(se['study']).name}` in a subprocess (N = {se['samples']}"
        f"{', quick' if se['quick'] else ''}, n_jobs = {se['kinsens_n_jobs']}, methods "
        f"{', '.join(se['kinsens_methods'])}, both models, deterministic indices, design review, figures); "
        f"time measured inside the child around `run_study`, "
        + (f"in {st['figures']['kinsens_study']['n']} runs without the memory sampler (kinsens_study; one more "
           f"run, sampled, gives the memory figures and kinsens_study_memory_sampled)" if se.get("timed_unsampled", True)
           else "in the one run, sampled, that gives the memory figures too (the quick suite)")
        + ". Baseline: SALib `ProblemSpec` "
        f"(sample_sobol, per-sample pure-Python FK loop, analyze_sobol per output), {', '.join(se['models'])}, "
        f"sobol only, single process. **The baseline is extrapolated**: it ran on {se['baseline_poses']} of "
        f"{se['poses']} poses; its evaluate and analyse times are scaled linearly by "
        f"{se['poses']}/{se['baseline_poses']}, its sampling is counted once. Its peak memory is the measured "
        f"value on the {se['baseline_poses']}-pose subset (not extrapolated). Peak memory (peak_rss) is the "
        f"larger of the summed RSS of the process tree (the study's loky workers included, sampled every "
        f"50 ms) and the largest single-process peak (`VmHWM`).")
    stages = {k[len("kinsens_stage_"):]: f["median"] for k, f in st["figures"].items()
              if k.startswith("kinsens_stage_")}
    fr = t.get("figures_report_s@study")
    if fr is not None:
        n_fig = se.get("kinsens_figures")
        notes["study"].append(
            f"Figures and report (kinsens_figures_and_report): the figures stage, in which "
            f"{f'{n_fig} figures are' if n_fig else 'the figures are'} drawn by this process and forked copies of "
            f"it (one per core) while this process also writes the CSVs and renders the report, plus the report "
            f"stage that fills the figures in: {_value_text(fr)}"
            + ("." if fr["met"] else f", {_g(fr['value'] / fr['threshold'])}× the target of "
               f"{_target_text(fr)} (**missed**). Every figure is drawn once, at its saved resolution, laid out "
               "from measured text sizes without a draw pass; the time is matplotlib creating and drawing its "
               "artists (axes, ticks, texts) and Pillow quantising and encoding the PNGs."))
    if not t["vs_salib@study"]["met"]:
        split = ", ".join(f"{k.strip('_')} {_g(v)} s" for k, v in stages.items())
        notes["study"].append(
            f"**Target missed** ({_value_text(t['vs_salib@study'])}, target {_target_text(t['vs_salib@study'])}). Where the study's time goes "
            f"(stage wall times, medians): {split}; the baseline does only the Sobol Monte-Carlo job, without "
            f"the deterministic indices, the Monte-Carlo design review, Morris, the convergence study and the "
            f"figures. " + (f"In the quick suite (N = {se['samples']}) these fixed costs dominate; the target is meant "
                            "for the full N." if report["settings"]["quick"] else "")
            + (" In the profile, `time.sleep` is the parent waiting for its loky workers (the Monte-Carlo "
               "stage); the rest of the parent's time is mostly matplotlib (write_outputs draws the figures)."
               if "profile" in st else ""))


def _notes_scaling(c, t, notes, cap, stall, blas_txt, caps=()):
    sc = c["scaling"]
    ss = sc["setup"]
    notes["scaling"].append(
        f"Monte-Carlo stage only (`run_monte_carlo`, sobol, closed-loop, bootstrap {ss['bootstrap']}, "
        f"{ss['poses']} poses, N = {', '.join(map(str, ss['samples']))}: a {ss['work_range']:g}× range of "
        f"N × poses), {ss['repeats']} interleaved repeats per size. The slope target uses the n_jobs = 1 "
        f"medians (best of repeats: {_g(sc['values']['slope_best_of_repeats'])}; n_jobs = 2 with 8 chunks: "
        f"{_g(sc['values']['slope_n_jobs2_8chunks'])}). The speed-up is measured at N = {ss['speedup_N']}, "
        f"where the default chunking gives {ss['default_chunks']} chunk(s) of at most {ss['default_chunk_poses']} "
        f"poses; with 8 chunks of {ss['even_chunk_poses']} poses it is {_g(sc['ratios']['speedup_8chunks'])}×, "
        f"best of repeats (default chunks) {_g(sc['ratios']['speedup_best_of_repeats'])}×.")
    sp = sc["ratios"]["speedup"]
    if sp > max(2.0, 1.1 * cap):
        notes["scaling"].append(
            f"**Read the speed-up with care**: {_g(sp)}× is more than two workers can deliver (2× ideal; the "
            f"parallel-capacity probe measured {cap:.2f}× in this run). The n_jobs = 1 time is inflated (see the "
            f"n_jobs = 1 spread): the machine ran slower during it. This ratio does not show parallel "
            f"efficiency.")
    if not t["speedup@scaling"]["met"]:
        why = [f"**Speed-up target missed** ({_value_text(t['speedup@scaling'])} < 1.8×)."]
        v = sc["values"]
        if "amdahl_bound_2_workers" in v:
            why.append(f"Profile of the n_jobs = 1 run (below): {100 * v['serial_fraction']:.0f} % of its time is "
                       f"outside the per-chunk tasks and stays serial in the parent with any n_jobs, which "
                       f"caps two workers at {v['amdahl_bound_2_workers']:.2f}× (Amdahl); the design's draw, which "
                       f"every worker repeats in its first chunk task, is {100 * v['sampling_fraction']:.0f} %.")
        if cap < 1.8:
            each = ", ".join(f"{x:.2f}×" for x in caps)
            why.append(f"The machine's capacity was short of it: a CPU-bound loop run as two processes at once "
                       f"got {cap:.2f}× the throughput of one (median of the probes: {each}).")
        kc = v.get("kernel_capacity")
        if kc is not None and math.isfinite(kc):
            each = ", ".join(f"{x:.2f}×" for x in sc["kernel_probe"]["capacities"])
            why.append(f"The chunk kernel itself, run as two processes at once (each its own chunk tasks of "
                       f"{ss['default_chunk_poses']} poses at N = {ss['speedup_N']} from a common start: no joblib, no "
                       f"transport), got {kc:.2f}× the throughput of one ({each}), the CPU-bound loop {cap:.2f}×"
                       + (": two copies of the kernel slow each other down more than two loops do (what the two "
                          "vCPUs share: caches, memory bandwidth, on hyperthreads the vector units)"
                          if kc < cap - 0.1 else "") + f". The n_jobs = 2 stage reached {100 * sp / kc:.0f} % of "
                       f"the kernel's ceiling.")
        if ss["default_chunks"] % 2:
            why.append(f"The default chunking gives {ss['default_chunks']} chunk(s) for 2 workers, so one "
                       f"worker idles for part of the run.")
        notes["scaling"].append(" ".join(why))
    if not t["slope@scaling"]["met"]:
        f = sc["figures"]
        spread = max(f[f"n_jobs1_N{n}"]["max"] / f[f"n_jobs1_N{n}"]["min"] for n in ss["samples"])
        best = sc["values"]["slope_best_of_repeats"]
        msg = [f"**Slope target missed** ({_g(sc['values']['slope'])})."]
        lo, hi = t["slope@scaling"]["threshold"]
        two = sc["values"]["slope_n_jobs2_8chunks"]
        if lo <= best <= hi:
            msg.append(f"The best-of-repeats slope ({_g(best)}) is within the target: the miss is timing noise, "
                       f"not the algorithm (n_jobs = 1 repeats differ by up to {spread:.1f}× at one size).")
        else:
            msg.append(f"The best-of-repeats slope ({_g(best)}) misses it too; n_jobs = 1 repeats differ by up "
                       f"to {spread:.1f}× at one size.")
        msg.append(f"The same runs with n_jobs = 2 (8 chunks, in the workers) have a slope of {_g(two)}. With "
                   f"n_jobs = 1 the whole analysis runs in this process (its bootstrap gemm single-threaded, as "
                   f"in the workers); the profiles below show where the time goes at the smallest and the "
                   f"largest N.")
        notes["scaling"].append(" ".join(msg))


def _notes_memory(c, notes):
    me = c["memory"]
    notes["memory"].append(
        f"`run_monte_carlo` (closed-loop, sobol, bootstrap {me['setup']['bootstrap']}, n_jobs = "
        f"{me['setup']['n_jobs']}) with N = {me['setup']['samples']} ({me['setup']['rows']:,} machines per pose) "
        f"on a {me['setup']['grid'][0]}×{me['setup']['grid'][1]} grid ({me['setup']['poses']} poses), in a "
        f"subprocess. peak_rss (the target figure) is the larger of the sampled tree RSS and the largest "
        f"single-process peak: peak_tree_rss_sampled is the largest sum of RSS over the process and its "
        f"workers, sampled every 50 ms (shared pages counted once per process, so it overstates the total, "
        f"while a spike shorter than the sampling interval can be missed); PSS shares the shared pages out; "
        f"peak_process_rss is the largest `VmHWM` of any process of the tree (exact peak RSS of one process "
        f"since its exec), peak_main_process_rss that of the process running `run_monte_carlo`; "
        f"sum_of_process_peaks adds the per-process peaks (an upper bound: the peaks need not coincide).")


def _notes_new(report, c, t, notes):
    """Notes of cases 6-9 (those present)."""
    if "closure" in c:
        cl = c["closure"]
        ck, se = cl["checks"], cl["setup"]
        notes["closure"].append(
            f"`kinsens.mechanisms.closure.par2_perturbed_position` (the generic chord/Newton loop-closure "
            f"solver, the one the spatial machines use) against `PAR2.perturbed_position(\"closed-loop\")` (the "
            f"circle intersection) on the flagship's PAR2, {se['poses']} poses x {se['machines_per_pose']:,} "
            f"Saltelli machines (N = {se['saltelli_N']}). Positions agree to {_g(ck['max_abs_diff_mm'])} mm "
            f"(asserted ≤ 1e-9 mm; {ck['ok_mismatch']} machines assembled by only one of them, asserted 0). "
            f"The time ratio generic / closed form is {_g(cl['ratios']['time_generic_over_closed_form'])}× "
            f"(no target: the price of not having a closed form). Solver: "
            f"{_g(ck['solver_iterations_mean'])} residual evaluations per entry on average (max "
            f"{ck['solver_iterations_max']}), {ck['solver_full_newton_entries']} entries needed full Newton.")
    if "hexapod_fk" in c:
        hx = c["hexapod_fk"]
        ck, se = hx["checks"], hx["setup"]
        notes["hexapod_fk"].append(
            f"`GoughStewart().perturbed_position(\"closed-loop\")` ({se['sources']} sources) at {se['poses']} "
            f"poses of `{Path(se['study']).name}` x {se['machines_per_pose']:,} machines drawn from its "
            f"tolerances; rates are evaluations (one machine at one pose) per second. Baseline: "
            f"`scipy.optimize.fsolve` on the six leg-length equations per evaluation (state: platform origin "
            f"and a rotation vector applied to the nominal orientation, no Jacobian, started from the nominal "
            f"pose), **timed on the first {se['fsolve_evaluations'] // max(se['poses'], 1)} machine(s) at every "
            f"pose ({se['fsolve_evaluations']} evaluations) and extrapolated per evaluation**. fsolve converged "
            f"in {ck['fsolve_converged']} of {ck['fsolve_converged'] + ck['fsolve_not_converged']} evaluations; "
            f"where converged it agrees with kinsens to {_g(ck['fsolve_max_abs_diff_position_mm'])} mm and "
            f"{_g(ck['fsolve_max_abs_diff_rotation_rad'])} rad. kinsens outcomes: {ck['status']}.")
        hf, hr = hx["figures"], hx["ratios"]
        if "numba_fk" in hf:
            notes["hexapod_fk"].append(
                f"Default kernel: {se['default_kernel']}. numba {_g(hf['numba_fk']['median'])} evaluations/s, "
                f"numpy (`solve_closure` over blocks) {_g(hf['numpy_fk']['median'])}/s: "
                f"{_g(hr['numba_vs_numpy'])}×; numpy alone is {_g(hr['numpy_vs_fsolve'])}× fsolve. The two "
                f"paths differ by at most {_g(ck['numba_numpy_max_abs_diff_position_mm'])} mm and "
                f"{_g(ck['numba_numpy_max_abs_diff_rotation_rad'])} rad; outcome counts equal: "
                f"{ck['numba_numpy_status_equal']}.")
        if not t["vs_fsolve@hexapod_fk"]["met"]:
            kf = hx["figures"]["kinsens_fk"]
            notes["hexapod_fk"].append(
                f"**Target missed** ({_value_text(t['vs_fsolve@hexapod_fk'])}, target {_target_text(t['vs_fsolve@hexapod_fk'])}). Best of repeats "
                f"{_g(hx['ratios']['vs_fsolve_best_of_repeats'])}×; kinsens' repeats range over "
                f"{_g(kf['min'])} – {_g(kf['max'])} evaluations/s (machine load, see the probes)."
                + (" In the quick suite the batch is small and the solver's per-block overheads weigh more."
                   if report["settings"]["quick"] else ""))
    if "hexapod_study" in c:
        hs = c["hexapod_study"]
        se = hs["setup"]
        notes["hexapod_study"].append(
            f"`kinsens.load_study(\"{Path(se['study']).name}\").run(n_jobs = {se['n_jobs']}"
            f"{', quick=True, samples=' + str(se['samples']) if se['quick'] else ''})` "
            f"in a subprocess: N = {se['samples']}, {se['poses']} poses, "
            f"methods {', '.join(se['methods'])}, the design review; computation only (`run` writes nothing). "
            f"The time is measured inside the child around `run` (loky workers started inside it); the stage "
            f"rows are `result.timings`. Peak memory as in case 3 (the larger of the sampled tree RSS and the "
            f"largest single-process peak)."
            + (" **Quick settings: the 60 s target is meant for the full study.**" if se["quick"] else ""))
        if not t["study_s@hexapod_study"]["met"]:
            stages = {k[len("stage_"):]: f["median"] for k, f in hs["figures"].items() if k.startswith("stage_")}
            why = (f"**Target missed** ({_value_text(t['study_s@hexapod_study'])} ≥ 60 s). Stage wall times: "
                   + ", ".join(f"{k} {_g(v)} s" for k, v in stages.items()) + ".")
            if "hexapod_fk" in c and se["sobol_fk_evaluations"]:
                rate = c["hexapod_fk"]["figures"]["kinsens_fk"]["median"]
                fk_s = se["sobol_fk_evaluations"] / rate
                cap = report["probes"]["parallel"]["capacity"]
                why += (f" The Sobol design alone is N (D + 2) × poses = {se['samples']} × "
                        f"{se['active_sources'] + 2} × {se['poses']} = {se['sobol_fk_evaluations']:,} exact FK "
                        f"evaluations: at case 7's rate ({_g(rate)} evaluations/s in one process) that is "
                        f"{_g(fk_s)} s of FK on one CPU, {_g(fk_s / 2)} s on two ideal workers (the parallel "
                        f"capacity probe measured {cap:.2f}× for 2 processes in this run), before Morris and "
                        f"the indices: the exact FK is most of the Monte-Carlo stage.")
            notes["hexapod_study"].append(why)
    if "calibration" in c:
        ca = c["calibration"]
        se, v = ca["setup"], ca["values"]
        notes["calibration"].append(
            f"`kinsens.calibration.simulate_calibration` on the KUKA KR 16-2 URDF (tip `tool0`, off-axis target "
            f"[60, 0, 120] mm; {se['sources']} sources, tolerances 0.05 mm / 0.01 deg as in "
            f"`kr16_calibration.toml`) for {se['machines']:,} machines: identifiability analysis, exact "
            f"{se['measure']} measurement at {se['measure_poses']} random poses with {se['noise_mm']} mm / "
            f"{se['noise_arcsec']} arcsec noise, "
            f"least-squares identification of the {se['base_parameters']} base parameters, exact residual at "
            f"{se['eval_poses']} workspace poses (position RMS {_g(v['position_rms_before_mm'])} mm before, "
            f"{_g(v['position_rms_after_mm'])} mm after). Baseline (no target): the same function called once "
            f"per machine with the identifiability analysis done once and reused, **timed on "
            f"{se['loop_machines']} machines and extrapolated** to {se['machines']:,} (plus the analysis).")
        if not t["calibration_s@calibration"]["met"]:
            notes["calibration"].append(f"**Target missed** ({_value_text(t['calibration_s@calibration'])} ≥ 30 s).")


def _markdown(report: dict) -> str:
    m, c = report["machine"], report["cases"]
    v = m["versions"]
    notes = _notes(report)
    env = ", ".join(f"{k}={'unset' if val is None else val}" for k, val in m["thread_env"].items())
    blas = m["blas"]
    caps = report["probes"]["parallel"].get("capacities")  # absent from runs before the probe was repeated
    caps_txt = f"; median of {', '.join(f'{x:.2f}×' for x in caps)}" if caps else ""
    L = [f"# kinsens benchmark ({'quick' if report['settings']['quick'] else 'full'})", "",
         f"Run {report['started']}, total wall time {report['wall_time_s']:.0f} s. Every target is a ratio "
         f"against a baseline measured in the same run; figures are median / min / max over repeats.", "",
         *([f"**Some cases only** (`main_bench(only=...)`): {', '.join(k for k, _ in CASE_TITLES if k in report['cases'])}"
            f"; not run: {', '.join(k for k, _ in CASE_TITLES if k not in report['cases'])}.", ""]
           if any(k not in report["cases"] for k, _ in CASE_TITLES) else []),
         "## Machine", "",
         f"* CPU: {m['cpu_model']} (family {m['cpu'].get('cpu family')}, model {m['cpu'].get('model')}), "
         f"nproc {m['nproc']} (affinity {m['nproc_affinity']}), memory {_g(m['memory_gb'])} GB",
         f"* {m['platform']}; Python {v['python']}; "
         + ", ".join(f"{k} {v[k]}" for k in PACKAGES if v.get(k)),
         f"* BLAS: {blas.get('name')} {blas.get('version', '')}".rstrip(),
         f"* thread environment (recorded, not changed): {env}",
         f"* probes: parallel capacity {report['probes']['parallel']['capacity']:.2f}× for 2 processes (a "
         f"CPU-bound loop alone vs two copies at once{caps_txt}); bootstrap gemm per call median "
         f"{_g(report['probes']['blas']['in_process']['median'])} ms in this process (max "
         f"{_g(report['probes']['blas']['in_process']['max'])} ms) vs "
         f"{_g(report['probes']['blas']['one_thread_child']['median'])} ms in a one-BLAS-thread child "
         f"(diagnostic only): stall ratio {report['probes']['blas']['stall_ratio']:.1f}×",
         f"* load average (1, 5, 15 min) at start {m.get('loadavg_start')}, at end {m.get('loadavg_end')} "
         f"(other processes competing for the {m['nproc']} CPUs inflate times and the spread of repeats)", "",
         "## Targets", "", "| case | figure | measured | target | met |", "|---|---|---|---|---|"]
    for t in report["targets"]:
        L.append(f"| {t['case']} | {t['label']} | {_value_text(t)} | {_target_text(t)} | "
                 f"{'yes' if t['met'] else '**no**'} |")
    L.append("")
    for key, title in CASE_TITLES:
        if key not in c:
            continue
        case = c[key]
        L += [f"## {title}", ""]
        setup = ", ".join(f"{k} = {val}" for k, val in case["setup"].items())
        la = case.get("loadavg_1min", {})
        L += [f"Setup: {setup}.", "",
              f"Case wall time {case['case_wall_s']:.1f} s; 1-minute load average {la.get('start')} at its start, "
              f"{la.get('end')} at its end.", ""]
        L += _fig_table(case["figures"]) + [""]
        extra = {**case.get("ratios", {}), **case.get("values", {})}
        if extra:
            L.append("Derived: " + ", ".join(f"{k} = {_g(val)}" for k, val in extra.items()) + ".")
            L.append("")
        for n in notes[key]:
            L += [n, ""]
        for pk, ptitle in (("profile", "Profile"), ("profile_small", "Profile at the smallest N"),
                           ("profile_large", "Profile at the largest N")):
            if pk in case:
                L += _profile_table(case[pk], ptitle)
        if "profile_kinsens" in case:
            L += _profile_table(case["profile_kinsens"], "kinsens functions", by="cumulative")
    return "\n".join(L) + "\n"


# --------------------------------------------------------------------------- #
# entry point
# --------------------------------------------------------------------------- #
def main_bench(quick: bool = False, out: Path = Path("reports/bench"), quiet: bool = False,
               only=None) -> Path:
    """Run the benchmark suite and write ``bench.json`` and ``bench.md``.

    Parameters
    ----------
    quick : bool, default False
        The reduced suite (a few minutes; smaller N, fewer repeats, the
        memory case at N = 2^8 x 20 poses, the hexapod study quick at N = 16). Its figures are for smoke
        testing, not for the targets.
    out : Path, default ``reports/bench``
        Output folder (created if needed; the two files are overwritten).
    quiet : bool, default False
        No progress lines on stderr.
    only : sequence of str, optional
        Run only these cases (keys of :data:`CASE_TITLES`, e.g.
        ``["hexapod_fk", "calibration"]``); the probes always run. Default all.

    Returns
    -------
    Path
        The output folder.

    Raises
    ------
    AssertionError
        If kinsens' Sobol point estimates differ from SALib's by more than
        1e-10, or the generic closure solver's PAR2 positions from the closed
        form by more than 1e-9 mm (correctness failures, not speed ones).
    ValueError
        If ``only`` names an unknown case.
    FileNotFoundError
        If ``studies/par2_paper.toml`` (or, for cases 7-9, the hexapod study
        or the KR 16-2 URDF) cannot be found.
    """
    t_start = time.perf_counter()
    if only is not None:
        only = [only] if isinstance(only, str) else list(only)
        unknown = sorted(set(only) - {k for k, _ in CASE_TITLES})
        if unknown:
            raise ValueError(f"The 'only' parameter of main_bench names unknown cases {unknown}; the cases are "
                             f"{', '.join(k for k, _ in CASE_TITLES)}.")
    out = Path(out)
    s = bench_settings(bool(quick))
    study_path = _find_study()
    spec, ctx = _flagship(study_path)
    report = {"kinsens_bench": 1, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "settings": asdict(s),
              "machine": _machine(), "probes": {}, "cases": {}}
    _log(quiet, "probes")
    report["probes"]["parallel"] = _probe_parallel(s.probe_seconds)
    report["probes"]["blas"] = _probe_blas(0.5 if s.quick else 1.5)
    hex_ctx = []  # built on first use
    _scale.use(stats=stats, child_env=_child_env, profile=_profile)

    def hexapod():
        if not hex_ctx:
            hex_ctx.append(_hexapod_context())
        return hex_ctx[0]

    steps = (("fk", "exact FK throughput", lambda: _case_fk(s, spec, ctx)),
             ("sobol", "multi-output Sobol", lambda: _case_sobol(s, spec, ctx)),
             ("study", "flagship study vs SALib pipeline", lambda: _case_study(s, spec, study_path)),
             ("scaling", "scaling", lambda: _case_scaling(s, spec, ctx)),
             ("memory", "memory", lambda: _case_memory(s, spec, study_path)),
             ("closure", "generic closure solver vs PAR2 closed form", lambda: _case_closure(s, spec, ctx)),
             ("hexapod_fk", "hexapod FK throughput", lambda: _case_hexapod_fk(s, hexapod())),
             ("hexapod_study", "hexapod study", lambda: _case_hexapod_study(s, hexapod())),
             ("calibration", "simulated calibration", lambda: _case_calibration(s)),
             ("morris", "multi-output Morris", lambda: _scale.case_morris(s, spec)),
             ("startup", "start-up", lambda: _scale.case_startup(s)),
             ("dask", "dask LocalCluster vs loky", lambda: _scale.case_dask(s, spec, ctx)),
             ("projection", "cluster projection",
              lambda: _scale.case_projection(s, spec, ctx, report["cases"].get("dask"))))
    if only is not None:
        steps = tuple(st for st in steps if st[0] in only)
        report["only"] = [k for k, _, _ in steps]
    steps = tuple((k, f"{i}/{len(steps)} {label}", fn) for i, (k, label, fn) in enumerate(steps, 1))
    for key, label, fn in steps:
        t0 = time.perf_counter()
        _log(quiet, f"{label} ...")
        load0 = _loadavg()
        report["cases"][key] = fn()
        report["cases"][key]["case_wall_s"] = time.perf_counter() - t0
        report["cases"][key]["loadavg_1min"] = {"start": load0, "end": _loadavg()}
        _log(quiet, f"{label} done in {time.perf_counter() - t0:.1f} s")
    report["targets"] = _targets(report["cases"])
    report["machine"]["loadavg_end"] = _loadavg(all_three=True)
    report["wall_time_s"] = time.perf_counter() - t_start
    report["notes"] = _notes(report)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(report, indent=2, default=_json_default))
    (out / "bench.md").write_text(_markdown(report))
    _log(quiet, f"wrote {out / 'bench.md'} ({report['wall_time_s']:.0f} s)")
    return out


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
