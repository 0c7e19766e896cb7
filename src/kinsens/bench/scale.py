"""Bench cases of the scaling work: Morris, start-up, dask, and the cluster projection.

Called by :func:`kinsens.bench.suite.main_bench` (cases ``morris``,
``startup``, ``dask`` and ``projection``); every figure is measured in the run
that reports it, every ratio against a baseline of the same run.

* ``morris`` -- :func:`kinsens.gsa.morris_indices` on the flagship's layout
  (105 poses x 3 outputs, D = 12, 32 trajectories, 100 resamples, one seed per
  pose) against one ``SALib.analyze.morris.analyze`` call per output with the
  same seeds; all four statistics equal to 1e-12 (asserted).
* ``startup`` -- ``python -m kinsens --help`` in fresh interpreters, and the
  heavy modules (SALib, scipy.stats, matplotlib, dask, pandas) it loads.
* ``dask`` -- the Monte-Carlo stage of the flagship (closed-loop, sobol) on a
  ``LocalCluster(n_workers=2, threads_per_worker=1)`` against loky with
  ``n_jobs=2``; the per-pose results bit-identical (asserted); the cluster's
  per-task overhead (trivial tasks through the same joblib backend).
* ``projection`` -- from the per-core throughput of the chunk task, the pickled
  bytes of one task (the design's recipe; and with the arrays it carried
  before) and of one chunk result, a worker's draw of the design, the parent's
  merge and aggregation time per pose and the per-task overhead measured by
  ``dask``: the wall time and network traffic of a 10^4-pose, N = 2^18,
  42-source study on 100 and 1,000 dask cores, and its first bottleneck.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import time
import warnings
from dataclasses import replace

import numpy as np

#: the projected study
PROJ_POSES, PROJ_SAMPLES, PROJ_SOURCES, PROJ_CORES = 10_000, 2**18, 42, (100, 1000)
#: assumed network bandwidth of the parent / scheduler link (bytes/s): 10 Gbit/s
PROJ_LINK_BPS = 10e9 / 8
HEAVY = ("SALib", "scipy.stats", "matplotlib", "dask", "pandas")


#: helpers of kinsens.bench.suite (``stats``, ``child_env``, ``profile``), set by :func:`use` (this module
#: does not import the suite, which imports it)
_TOOLS: dict = {}


def use(**tools) -> None:
    """Register the suite's helpers: ``stats(values, unit)``, ``child_env()``, ``profile(fn)``."""
    _TOOLS.update(tools)


def _stats(values, unit=""):
    return _TOOLS["stats"](values, unit)


# --------------------------------------------------------------------------- #
# morris
# --------------------------------------------------------------------------- #
def case_morris(s, spec) -> dict:
    from SALib.analyze import morris as salib_morris
    from SALib.sample import morris as salib_sampler

    from kinsens.gsa import morris_indices

    D, T, R, P = 12, 32, int(spec.bootstrap), 105
    n_salib = 45 if s.quick else 315
    prob = {"num_vars": D, "names": [f"x{j}" for j in range(D)], "bounds": [[-1.0, 1.0]] * D}
    X = salib_sampler.sample(prob, T, num_levels=4, seed=1)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(P, 2, D))
    e = np.einsum("pkd,nd->pkn", A, np.sin(2.0 * X)) + 0.3 * np.einsum("pkd,nd->pkn", A, X) ** 2
    Y = np.concatenate([e, np.sqrt((e * e).sum(axis=1, keepdims=True))], axis=1)  # (P, 3, rows)
    seeds = rng.integers(0, 2**32, size=P)
    flat = Y.reshape(-1, Y.shape[-1])
    seed_of = np.repeat(seeds, 3)
    morris_indices(X, Y[:1], num_resamples=R, seed=seeds[:1, None])  # warm-up (imports, self-check)
    ks = morris_indices(X, Y, num_resamples=R, seed=seeds[:, None])
    ks_flat = {k: getattr(ks, k).reshape(-1, D) for k in ("mu", "mu_star", "sigma", "mu_star_conf")}
    pick = np.linspace(0, flat.shape[0] - 1, n_salib).round().astype(int)
    c0, w0 = time.process_time(), time.perf_counter()
    worst = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for o in pick:
            r = salib_morris.analyze(dict(prob), X, np.ascontiguousarray(flat[o]), num_resamples=R,
                                     seed=int(seed_of[o]))
            scale = float(np.nanmax(np.abs(r["mu_star"]))) or 1.0
            for k in ks_flat:
                worst = max(worst, float(np.nanmax(np.abs(ks_flat[k][o] - np.asarray(r[k], float)))) / scale)
    c_salib, w_salib = (time.process_time() - c0) / n_salib, (time.perf_counter() - w0) / n_salib
    assert worst <= 1e-12, f"morris_indices differs from SALib's morris.analyze by {worst:.2e} (relative)"
    cpu, wall = [], []
    for _ in range(s.repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        morris_indices(X, Y, num_resamples=R, seed=seeds[:, None])
        cpu.append((time.process_time() - c0) / flat.shape[0])
        wall.append((time.perf_counter() - w0) / flat.shape[0])
    fig = {"salib_per_output_cpu": _stats([c_salib * 1e3], "ms"), "salib_per_output_wall": _stats([w_salib * 1e3], "ms"),
           "kinsens_per_output_cpu": _stats(np.array(cpu) * 1e3, "ms"),
           "kinsens_per_output_wall": _stats(np.array(wall) * 1e3, "ms")}
    res = {"setup": {"D": D, "trajectories": T, "resamples": R, "poses": P, "outputs": flat.shape[0],
                     "salib_outputs": n_salib, "seeds": "one per pose"},
           "figures": fig,
           "ratios": {"vs_salib": c_salib / min(cpu), "vs_salib_wall": w_salib / min(wall),
                      "vs_salib_median_cpu": c_salib / float(np.median(cpu))},
           "values": {"max_rel_diff": worst}}
    if res["ratios"]["vs_salib"] < 50.0:
        res["profile"] = _TOOLS["profile"](lambda: morris_indices(X, Y, num_resamples=R, seed=seeds[:, None]))
    return res


# --------------------------------------------------------------------------- #
# start-up
# --------------------------------------------------------------------------- #
_STARTUP_PROBE = (
    "import sys, time\n"
    "t0 = time.perf_counter()\n"
    "from kinsens.cli import main\n"
    "try:\n"
    "    main(['--help'])\n"
    "except SystemExit:\n"
    "    pass\n"
    "heavy = [m for m in {heavy!r} if m in sys.modules]\n"
    "print('KINSENS-STARTUP', time.perf_counter() - t0, ','.join(heavy), file=sys.stderr)\n"
)


def case_startup(s) -> dict:
    env = _TOOLS["child_env"]()
    walls = []
    for _ in range(max(3, s.repeats)):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "kinsens", "--help"], env=env, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], env=env, check=True)
    bare = time.perf_counter() - t0
    p = subprocess.run([sys.executable, "-c", _STARTUP_PROBE.format(heavy=HEAVY)], env=env, check=True,
                       capture_output=True, text=True)
    line = [x for x in p.stderr.splitlines() if x.startswith("KINSENS-STARTUP")][-1].split(" ")
    heavy = [m for m in (line[2] if len(line) > 2 else "").split(",") if m]
    return {"setup": {"command": "python -m kinsens --help", "repeats": len(walls)},
            "figures": {"help_wall": _stats(walls, "s"), "bare_python": _stats([bare], "s"),
                        "import_and_help_in_process": _stats([float(line[1])], "s")},
            "values": {"help_s": float(np.median(walls)), "heavy_imports": len(heavy)},
            "heavy_modules": heavy}


# --------------------------------------------------------------------------- #
# dask
# --------------------------------------------------------------------------- #
def _mc(spec, ctx, n, **kw):
    from kinsens.montecarlo import run_monte_carlo
    from kinsens.pipeline import mc_config

    cfg = replace(mc_config(spec, samples=n), **kw)
    ws = ctx.workspace
    return run_monte_carlo(ctx.mechanism, "closed-loop", ws.q, ctx.tolerances, ["sobol"], cfg, spec.seed,
                           labels=ws.labels, points=ws.points)


def _bit_equal(a, b) -> bool:
    """Same keys, shapes, dtypes and bytes (dicts and tuples of arrays compared member by member)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_bit_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(map(_bit_equal, a, b))
    x, y = np.asarray(a), np.asarray(b)
    return x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()


def case_dask(s, spec, ctx) -> dict:
    try:
        import distributed
    except ImportError:  # pragma: no cover - dask is an optional extra
        return {"setup": {"skipped": "distributed is not installed"}, "figures": {}, "values": {}}
    from joblib import Parallel, delayed, parallel_config

    n = s.scaling_samples[-1]
    reps = s.speedup_repeats
    _mc(spec, ctx, s.scaling_samples[0], n_jobs=2, backend="loky")  # warm-up: loky workers
    t_loky, t_dask, same = [], [], True
    ref = None
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl):
        _mc(spec, ctx, s.scaling_samples[0], n_jobs=-1, backend="dask")  # warm-up: the workers' imports
        for _ in range(reps):  # interleaved
            t0 = time.perf_counter()
            a = _mc(spec, ctx, n, n_jobs=2, backend="loky")
            t_loky.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            b = _mc(spec, ctx, n, n_jobs=-1, backend="dask")
            t_dask.append(time.perf_counter() - t0)
            ref = a
            same &= _bit_equal(a.per_pose, b.per_pose)
        # per-task overhead of the cluster through joblib's dask backend (trivial tasks)
        n_tasks = 100 if s.quick else 400
        with parallel_config(backend="dask", n_jobs=-1):
            Parallel()(delayed(abs)(1) for _ in range(20))
            t0 = time.perf_counter()
            Parallel()(delayed(abs)(i) for i in range(n_tasks))
            per_task = (time.perf_counter() - t0) / n_tasks
    assert same, "the dask backend's per-pose results differ from loky's"
    ratio = float(np.median(t_dask) / np.median(t_loky))
    return {"setup": {"samples": n, "poses": len(ctx.workspace.q), "repeats": reps,
                      "cluster": "LocalCluster(n_workers=2, threads_per_worker=1)", "trivial_tasks": n_tasks,
                      "per_pose_keys": len(ref.per_pose)},
            "figures": {"loky_n_jobs2": _stats(t_loky, "s"), "dask_2_workers": _stats(t_dask, "s"),
                        "dask_per_task_overhead": _stats([per_task * 1e3], "ms")},
            "ratios": {"dask_over_loky": ratio},
            "values": {"dask_excess": ratio - 1.0, "bit_identical": float(same), "per_task_s": per_task}}


# --------------------------------------------------------------------------- #
# projection
# --------------------------------------------------------------------------- #
def _pickled(obj) -> int:
    return len(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def case_projection(s, spec, ctx, dask_case: dict | None) -> dict:
    from kinsens.gsa.sobol import draw_resample_index
    from kinsens.montecarlo import designs
    from kinsens.montecarlo.designs import DesignRecipe, ResampleRecipe, sample_methods
    from kinsens.montecarlo.driver import CHUNK_FLOATS, ChunkMerger
    from kinsens.montecarlo.kernel import chunk_task
    from kinsens.montecarlo.result import aggregate, expand_sources
    from kinsens.pipeline import mc_config
    from kinsens.seeds import spawn, study_seeds

    mech, ws, tol = ctx.mechanism, ctx.workspace, ctx.tolerances
    n = s.scaling_samples[-1]
    cfg = replace(mc_config(spec, samples=n), convergence=False)
    seeds = study_seeds(spec.seed)
    X = sample_methods(["sobol"], tol, cfg, seeds)  # a Design: what the tasks carry is its recipe
    r_recipe = ResampleRecipe.of(cfg.samples, cfg.bootstrap, seeds["bootstrap"])
    active = tol.active
    D = int(active.sum())
    p = 8
    q = ws.q[:p]
    J = mech.jacobian("closed-loop", q)
    ps = spawn(seeds["pose"], p)
    # what one task of one pose pickles to (the projected chunks are one pose each): as the driver sends it
    # now (the recipes), and with the sample matrix and the bootstrap indices themselves (before)
    arrays = {"sobol": np.asarray(X["sobol"])}
    r_index = draw_resample_index(cfg.samples, cfg.bootstrap, seed=seeds["bootstrap"])
    task = (mech, "closed-loop", q[:1], J[:1], active, X, r_recipe, ps[:1], cfg, [])
    task_bytes = _pickled(task)
    task_bytes_arrays = _pickled(task[:5] + (arrays, r_index) + task[7:])
    # a worker draws the design and the bootstrap indices once per study (best of repeats, a fresh draw each)
    draws = []
    for _ in range(max(2, s.repeats)):
        designs._cached_design.cache_clear()
        designs._cached_resample_index.cache_clear()
        t0 = time.perf_counter()
        X.sources()
        designs.resample_index(r_recipe)
        draws.append(time.perf_counter() - t0)
    held = X.sources()["sobol"]
    held_bytes = held.A.nbytes + held.B.nbytes + designs.resample_index(r_recipe).nbytes
    chunk_task(mech, "closed-loop", q[:1], J[:1], active, X, r_recipe, ps[:1], cfg, [])  # warm-up
    times = []
    for _ in range(s.repeats):
        t0 = time.perf_counter()
        part = chunk_task(mech, "closed-loop", q, J, active, X, r_recipe, ps, cfg, [])
        times.append(time.perf_counter() - t0)
    rows = X.n_rows("sobol")
    rate = p * rows / min(times)  # row evaluations (FK + estimators) per second and core
    flags = {k: part[k] for k in ("all_meet_bits",) if k in part}  # per chunk, ~rows / 8 bytes
    per_pose = {k: v for k, v in part.items() if k not in flags}
    bytes_pose = _pickled(per_pose) / p
    bytes_flags = _pickled(flags) if flags else 0
    # parent: placing and aggregating a workspace of chunk results (per pose)
    reps = max(1, ws.n_poses // p)
    t0 = time.perf_counter()
    m = ChunkMerger(reps * p)
    for i in range(reps):
        m.add(slice(i * p, (i + 1) * p), part)
    pp = m.result()
    merge_pose = (time.perf_counter() - t0) / (reps * p)
    for key in list(pp):
        if key.endswith(("_S1", "_ST", "_conf")) and pp[key].ndim == 3:
            pp[key] = expand_sources(pp[key], active)
    pp["linear_S1"] = np.zeros(pp["sobol_S1"].shape)
    pp["linear_variance"] = np.ones(pp["sobol_variance"].shape)
    t0 = time.perf_counter()
    aggregate(pp, mech, "closed-loop", mech.output_labels, active, cfg)
    agg_pose = (time.perf_counter() - t0) / (reps * p)
    per_task = (dask_case or {}).get("values", {}).get("per_task_s")
    if per_task is None:
        per_task = 5e-3  # not measured in this run (case dask not run): a typical dask figure, flagged below
    # the projected study: 42 sources, rows N (D + 2) per pose, one pose per chunk (the memory bound)
    Dp = PROJ_SOURCES
    rows_p = PROJ_SAMPLES * (Dp + 2)
    chunk_p = max(1, int(CHUNK_FLOATS // rows_p))
    tasks = -(-PROJ_POSES // chunk_p)
    work = PROJ_POSES * rows_p
    # per-pose results are (outputs x sources x resamples) arrays: scaled by the sources; the packed spec
    # flags are one bit per machine of a chunk: scaled by the rows
    bytes_pose_p = bytes_pose * Dp / D
    results_bytes = PROJ_POSES * bytes_pose_p + tasks * bytes_flags * rows_p / rows
    task_bytes_p = task_bytes * Dp / D  # the recipe (tolerances), the pose's Jacobian: at most ~ sources
    design_bytes = rows_p * Dp * 8  # the Saltelli design, float64: what every task carried before
    r_bytes = PROJ_SAMPLES * int(cfg.bootstrap) * 8  # and the bootstrap indices
    draw_p = min(draws) * (PROJ_SAMPLES * Dp) / (n * D)  # a worker's draw: the base sequence and its scaling
    worker_design_bytes = 2 * PROJ_SAMPLES * Dp * 8 + PROJ_SAMPLES * int(cfg.bootstrap) * 4  # A, B; int32 indices
    proj = {}
    for cores in PROJ_CORES:
        compute = work / (rate * cores)
        sched = tasks * per_task  # the scheduler handles the tasks one after the other
        merge = PROJ_POSES * merge_pose + results_bytes / PROJ_LINK_BPS
        agg = PROJ_POSES * agg_pose * Dp / D
        traffic_tasks = tasks * task_bytes_p / PROJ_LINK_BPS
        parts = {"compute": compute, "scheduler": sched, "result_merging": merge, "parent_aggregation": agg,
                 "task_traffic": traffic_tasks, "worker_draw": draw_p}
        serial = {k: v for k, v in parts.items() if k != "compute"}
        first = max(serial, key=serial.get)
        proj[str(cores)] = {**{f"{k}_s": v for k, v in parts.items()},
                            # merging streams with the tasks; every worker draws the design once at its start (in
                            # parallel); the aggregation waits for the last task
                            "wall_s": draw_p + max(compute, sched, traffic_tasks, merge) + agg,
                            "traffic_bytes": results_bytes + tasks * task_bytes_p,
                            # before: the design and the bootstrap indices with every task
                            "design_broadcast_before_s": tasks * (design_bytes + r_bytes) / PROJ_LINK_BPS,
                            "traffic_bytes_before": results_bytes + tasks * (task_bytes_p + design_bytes + r_bytes),
                            "first_bottleneck": first if serial[first] > 0.1 * compute else "compute"}
    return {"setup": {"measured_samples": n, "measured_poses_per_chunk": p, "measured_sources": D,
                      "projected_poses": PROJ_POSES, "projected_samples": PROJ_SAMPLES, "projected_sources": Dp,
                      "projected_rows_per_pose": rows_p, "projected_tasks": tasks, "link_gbit_s": PROJ_LINK_BPS * 8e-9,
                      "per_task_measured": dask_case is not None},
            "figures": {"chunk_task": _stats(times, "s"), "chunk_result_bytes": _stats([_pickled(part)], "B"),
                        "task_bytes": _stats([task_bytes], "B"), "task_bytes_with_arrays": _stats([task_bytes_arrays], "B"),
                        "worker_draw": _stats(draws, "s")},
            "values": {"rows_per_s_per_core": rate, "bytes_per_pose": bytes_pose, "flag_bytes_per_chunk": bytes_flags,
                       "merge_s_per_pose": merge_pose, "aggregate_s_per_pose": agg_pose, "per_task_s": per_task,
                       "task_bytes": task_bytes, "task_bytes_with_arrays": task_bytes_arrays,
                       "projected_task_bytes": task_bytes_p, "design_bytes": design_bytes,
                       "resample_index_bytes": r_bytes, "worker_design_bytes": worker_design_bytes,
                       "measured_worker_design_bytes": held_bytes, "worker_draw_s": draw_p,
                       "results_bytes": results_bytes, "parent_results_bytes": PROJ_POSES * bytes_pose_p},
            "projection": proj}


def projection_lines(c: dict) -> list[str]:
    """The projection's table and its reading (bench.md)."""
    v, st = c["values"], c["setup"]
    L = [f"Projected study: {st['projected_poses']:,} poses, N = 2^{int(np.log2(st['projected_samples']))}, "
         f"{st['projected_sources']} sources ({st['projected_rows_per_pose']:,} machines per pose, "
         f"{st['projected_tasks']:,} chunk tasks of one pose), from this run's per-core throughput "
         f"({v['rows_per_s_per_core']:.3g} machine evaluations with their estimators per second), "
         f"{v['bytes_per_pose']:.3g} pickled bytes per pose of chunk result (scaled by sources) and "
         f"{v['flag_bytes_per_chunk']:.3g} per chunk of packed spec flags (scaled by machines), "
         f"{v['merge_s_per_pose'] * 1e6:.3g} µs of merging and {v['aggregate_s_per_pose'] * 1e3:.3g} ms of "
         f"aggregation per pose in the parent, {v['per_task_s'] * 1e3:.3g} ms per dask task"
         + ("" if st["per_task_measured"] else " (not measured in this run: assumed)")
         + f", a {st['link_gbit_s']:.0f} Gbit/s link at the parent.", "",
         "| cores | compute (s) | scheduler (s) | task traffic (s) | worker draw (s) | result merging (s) "
         "| parent aggregation (s) | wall (s) | traffic (GB) | first bottleneck |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for cores, p in c["projection"].items():
        L.append(f"| {cores} | {p['compute_s']:.3g} | {p['scheduler_s']:.3g} | {p['task_traffic_s']:.3g} | "
                 f"{p['worker_draw_s']:.3g} | {p['result_merging_s']:.3g} | {p['parent_aggregation_s']:.3g} | "
                 f"{p['wall_s']:.3g} | {p['traffic_bytes'] / 1e9:.3g} | {p['first_bottleneck']} |")
    p1 = c["projection"][max(c["projection"], key=int)]
    first = p1["first_bottleneck"].replace("_", " ")
    L += ["", f"A task carries the design's recipe (seed, tolerances, sizes), not the design: "
          f"{v['task_bytes']:,} pickled bytes for a one-pose task here, against {v['task_bytes_with_arrays']:,} "
          f"with the sample matrix and the bootstrap indices (at the projected size "
          f"{(v['design_bytes'] + v['resample_index_bytes']) / 1e9:.2f} GB per task, "
          f"{p1['design_broadcast_before_s']:.3g} s of the parent's link for the {st['projected_tasks']:,} tasks). "
          f"Every worker draws the design once ({v['worker_draw_s']:.3g} s projected, in parallel) and keeps its "
          f"two scaled base matrices and the bootstrap indices ({v['worker_design_bytes'] / 1e9:.2f} GB). "
          f"The per-pose results come back once ({v['results_bytes'] / 1e9:.2f} GB in all, "
          f"{v['parent_results_bytes'] / 1e9:.2f} GB kept by the parent), are placed in pose order as they arrive "
          f"(exact copies, no arithmetic) and aggregated once in the parent. At {max(c['projection'], key=int)} "
          f"cores the first bottleneck is now the {first}"
          + (" (the per-task overhead measured on the local cluster, taken as serial at the scheduler: fewer, "
             "larger tasks would shorten it, but a chunk is one pose at this size to bound the workers' "
             "memory)." if p1["first_bottleneck"] == "scheduler" else ".")]
    return L
