"""What a study will cost before it runs: memory, FK evaluations, wall time.

:func:`estimate` sizes a validated :class:`~kinsens.study.spec.StudySpec` the
way the Monte-Carlo driver will run it (``montecarlo/driver.py`` and
``kernel.py``):

* every method's design is counted as drawn in the parent and in every loky
  worker: ``rows × n_sources`` float64 per design (Saltelli ``N (D + 2)`` rows,
  ``N (2D + 2)`` with second order; Morris ``T (D + 1)``; eFAST
  ``max(N, 65) D``; delta ``N``) -- an upper bound, since a process keeps only
  the Saltelli design's scaled base matrices (``2 N D``) and the parent none
  when workers run the chunks (``kinsens.montecarlo.designs``);
* poses are evaluated in chunks of ``chunk_poses`` (default the driver's
  balanced chunks: at most ``2^20 // rows`` poses, at least 1, as many chunks
  as a multiple of the workers); a chunk holds the errors ``(n_outputs, P, rows)``, the
  outputs with the norm ``(n_outputs + 1, P, rows)``, the linearised errors and
  their difference, and the masked copy handed to the Sobol estimator -- about
  ``5 n_outputs + 4`` arrays of ``P × rows`` float64 at its peak, per worker;
* the Sobol bootstrap keeps ``(P, n_outputs + 1, R, D)`` replicates of S1 and
  ST per chunk (about six copies while they are built and returned), and the
  parent keeps them for every pose of every model (``(n_poses, n_outputs + 1,
  R, D)``, twice per model, twice more while the chunks are merged);
* the Monte-Carlo precision design evaluates ``mc_samples`` machines at every
  representative point at once, about ``3 n_outputs + 6`` arrays of
  ``n_points × mc_samples``.

The peak is the parent's designs and kept replicates plus ``n_workers`` chunk
peaks. Wall time is the number of FK evaluations divided by a rate measured on
this machine (a small batch of the mechanism's exact map, timed at start; the
kernel's per-row statistics roughly double it), plus the bootstrap products at
a measured matrix-product rate and per-pose constants for the SALib analyses.
It is an estimate: expect it within a factor of about two.
"""

from __future__ import annotations

import dataclasses

import math
import os
import re
import socket
import threading
import time
from dataclasses import dataclass, field
from urllib.parse import urlsplit

import numpy as np

from kinsens._validation import StudyError

__all__ = [
    "LOCAL_BACKENDS",
    "Estimate",
    "available_memory",
    "cap_n_jobs",
    "check_dask_installed",
    "check_memory",
    "check_scheduler",
    "cpu_count",
    "estimate",
    "fork_available",
    "format_bytes",
    "parse_size",
]

LOCAL_BACKENDS = ("loky", "threading", "sequential")
_QUICK = {"samples": 256, "bootstrap": 20, "trajectories": 8, "mc_samples": 512}  # pipeline.mc_config(quick=True)
#: seconds per call of the analyses on the reference machine (2 cores, 2026), D = 12 sources: Morris is kinsens'
#: multi-output estimator (``kinsens bench``, case morris: 0.04 ms per output at T = 32, R = 100, D = 12; SALib's
#: morris.analyze, which this constant described before, takes 3.4 ms), eFAST and delta SALib's
_MORRIS_S = (2e-6, 1e-9)    # a + b T R D, per pose and output
_EFAST_S = (0.04, 1.7e-6)   # a + b N R, per point and output
_DELTA_S = (0.05, 7e-6)     # a + b N R, per point (all outputs)
_REPORT_BYTES = 8 * 2**20   # tables, figures and the HTML report of a committed study: a few MB
#: resident sizes measured on the reference machine (2026-12-25, RSS): the parent process with numpy, scipy.stats,
#: pandas, SALib and kinsens (130 MiB); a loky worker with numpy, joblib and kinsens' kernel modules (37 MiB warm,
#: no scipy.stats, pandas or SALib); numba, llvmlite and the loaded kernels in a process that runs them (+123 MiB,
#: in every worker, and in the parent when it runs the Monte-Carlo itself; ~50 MiB more while the first run after
#: an install compiles them: puma560 in one process, 583 MiB against 531-542 MiB with the kernels cached); loky's
#: manager and resource tracker (38 + 12 MiB); matplotlib and one figure being drawn (2x canvas, its RGB and
#: palette copies) in a drawing process (+67 MiB: the flagship at n_jobs = 1, 388 MiB without figures, 455 MiB
#: with)
_PROCESS_BYTES = 135 * 2**20
_WORKER_BYTES = 45 * 2**20
_NUMBA_BYTES = 175 * 2**20  # 123 MiB measured warm; the first run after an install compiles: ~50 MiB more
_LOKY_BYTES = 50 * 2**20
#: a worker process of the local dask cluster (``Client(processes=True, n_workers=2)``): distributed, and the
#: samplers it draws its designs with (scipy.stats, SALib): 412-425 MiB RSS at its peak in the flagship, of
#: which 114 MiB of chunk and ~125 MiB of numba
_DASK_WORKER_BYTES = 180 * 2**20
_FIGURE_BYTES = 70 * 2**20
#: the pages of a forked figure process of the flagship (n_jobs = 2) that are its own: 2 PSS - RSS = 2 x 232 - 294 MiB
_FORK_BYTES = 170 * 2**20
#: at most this many processes draw a study's figures (:func:`kinsens.report.figures.render_figures`): beyond it
#: the dearest figure sets the time, and every forked process adds its own matplotlib objects to the memory
MAX_FIGURE_PROCESSES = 8
#: measured cost of the kernel per FK evaluation relative to the bare FK (norms, linearisation, percentiles,
#: the Sobol estimator), of the precision design, and of the bootstrap products relative to a cached gemm
_KERNEL_FACTOR, _DESIGN_FACTOR, _BOOT_FACTOR = 5.0, 1.5, 1.5


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB'."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover


def _format_time(s: float) -> str:
    if s < 1:
        return "under 1 s"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.0f} days"


_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtTpP]?)(i?[bB]?)\s*$")


def parse_size(text: str) -> int:
    """'4G', '512MiB', '1.5 GB', '1e9' -> bytes (K, M, G, T, P are powers of 1024). ValueError otherwise."""
    m = _SIZE.match(str(text))
    if not m:
        raise ValueError(f"must be a size such as 4G, 512M or 1073741824. Got {text!r} instead.")
    value = float(m.group(1)) * 1024 ** " KMGTP".index(m.group(2).upper() or " ")
    if not math.isfinite(value) or value <= 0 or value > 2**62:
        raise ValueError(f"must be a size > 0 such as 4G or 512M. Got {text!r} instead.")
    return int(value)


def available_memory() -> int | None:
    """Memory available to new allocations, bytes: MemAvailable of /proc/meminfo, capped by a cgroup limit."""
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError, AttributeError):
            avail = None
    for path, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(path, encoding="ascii") as f:
                raw = f.read().strip()
            if raw == "max":
                continue
            limit = int(raw)
            with open(usage, encoding="ascii") as f:
                used = int(f.read().strip())
        except (OSError, ValueError):
            continue
        if limit < 2**60:
            free = max(0, limit - used)
            avail = free if avail is None else min(avail, free)
    return avail


def cpu_count() -> int:
    """Cores this process may run on (the affinity mask, else os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def fork_available() -> bool:
    """Whether worker processes can be forked here (Linux): they inherit the parent's memory, nothing is
    pickled (the figure workers, :func:`kinsens.report.figures.render_figures`)."""
    import multiprocessing
    import sys

    return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()


def cap_n_jobs(n_jobs: int, backend: str, *, name: str = "n_jobs") -> tuple[int, str | None]:
    """The number of local workers to start for ``n_jobs``, and a one-line warning if it was capped.

    joblib's convention: ``-1`` is every core, ``-k`` all but ``k - 1``.
    Local backends (loky, threading) are capped at the core count (more
    workers than cores only add memory and contention); ``sequential`` runs
    one; a dask cluster takes its own size, so ``n_jobs`` is passed through.
    """
    if backend == "dask":
        return n_jobs, None
    if backend == "sequential":
        return 1, None
    cores = cpu_count()
    n = cores + 1 + n_jobs if n_jobs < 0 else n_jobs
    plural = "s" if cores != 1 else ""
    if n < 1:
        return 1, (f"{name} = {n_jobs} leaves no worker on this machine's {cores} core{plural}; "
                   "using 1 worker.")
    if n > cores:
        return cores, (f"{name} = {n_jobs} is more than this machine's {cores} core{plural}; "
                       f"using {cores} workers.")
    return n, None


def check_dask_installed(spec, backend: str | None = None) -> None:
    """Raise :class:`StudyError` if ``spec`` runs a Monte-Carlo on the dask backend (``backend``, the command
    line's or run_study's override, else the study's ``[run] backend``) and dask.distributed cannot be found,
    naming where the backend was chosen: before any work, and by ``--dry-run`` too."""
    import importlib.util

    if (backend or spec.backend) != "dask" or not spec.methods:
        return
    if importlib.util.find_spec("distributed") is None or importlib.util.find_spec("dask") is None:
        where = ("<command line>", "--backend", None) if backend else (spec.path, "run", "backend")
        raise StudyError(where[0], where[1], "chooses the dask backend, which needs dask.distributed (not "
                         "installed here): pip install 'kinsens[dask]', or choose loky.", where[2])


def check_scheduler(address: str, timeout_s: float = 3.0, *, path="<command line>", section="--scheduler",
                    key: str | None = None) -> None:
    """Raise :class:`StudyError` unless something accepts a TCP connection at the scheduler ``address``.

    Checked before ``dask.distributed.Client(address)``, which otherwise
    retries for its 30 s connect timeout. ``tcp://host:port``, ``host:port``,
    ``tls://``, ``ws://`` and ``wss://`` are checked at the TCP level (port
    8786 if none is given); ``inproc://`` and ``ucx://`` are left to dask;
    any other transport is refused.
    """
    def fail(why):
        return StudyError(path, section, f"no dask scheduler answers at {address!r} within {timeout_s:g} s "
                          f"({why}); start one (`dask scheduler`) or check the address.", key)

    raw = address.strip()
    target = raw if "://" in raw else f"tcp://{raw}"
    try:
        parts = urlsplit(target)
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise StudyError(path, section, f"is not a scheduler address such as tcp://127.0.0.1:8786 ({exc}). "
                         f"Got {address!r} instead.", key) from None
    if parts.scheme in ("inproc", "ucx"):
        return
    if parts.scheme not in ("tcp", "tls", "ws", "wss"):
        raise StudyError(path, section, f"has the unknown transport {parts.scheme!r}; a dask scheduler address is "
                         f"tcp://host:port (or tls://, ws://, wss://, ucx://). Got {address!r} instead.", key)
    if not host:
        raise StudyError(path, section, f"is not a scheduler address such as tcp://127.0.0.1:8786. Got {address!r} "
                         "instead.", key)
    port = port or 8786
    deadline = time.monotonic() + timeout_s
    found: dict = {}

    def resolve():  # in a thread: getaddrinfo has no timeout of its own
        try:
            found["infos"] = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError) as exc:
            found["error"] = exc

    worker = threading.Thread(target=resolve, daemon=True)
    worker.start()
    worker.join(timeout_s)
    if "error" in found:
        exc = found["error"]
        raise fail(f"cannot resolve {host!r}: {getattr(exc, 'strerror', None) or exc}")
    if "infos" not in found:
        raise fail(f"resolving {host!r} timed out")
    infos = found["infos"]
    last = "no address"
    for family, kind, proto, _, sockaddr in infos:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            last = "timed out"
            break
        try:
            with socket.socket(family, kind, proto) as s:
                s.settimeout(remaining)
                s.connect(sockaddr)
                return
        except TimeoutError:
            last = "timed out"
        except OSError as exc:
            last = exc.strerror or str(exc)
    raise fail(last)


# --------------------------------------------------------------------------- #
# the estimate
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Estimate:
    """Resources of one study run (all models), as :func:`estimate` predicts them."""

    study: str
    n_workspace: int
    n_points: int
    n_active: int
    n_sources: int
    n_outputs: int
    rows: dict                 # {"workspace": rows per pose, "points": rows per point, "design": mc samples}
    chunk_poses: int
    n_workers: int
    fk_evaluations: int
    largest_array: tuple       # (description, bytes, key that sizes it)
    peak_bytes: int
    parts: dict = field(repr=False)          # {term: (bytes, key)}
    fk_rate: dict = field(default_factory=dict)   # {model: evaluations / s}
    wall_time_s: float | None = None
    report_bytes: int = _REPORT_BYTES
    #: reduced studies of a [robustness] sweep included in fk_evaluations and wall_time_s (docs/robustness.md)
    robustness_runs: int = 0
    robustness_samples: int = 0

    def drivers(self) -> list[str]:
        """The study keys that size the largest memory terms, largest first."""
        keys = []
        terms = sorted((bk for name, bk in self.parts.items() if name not in ("processes", "figures") and bk[0]),
                       key=lambda bk: -bk[0])
        for _, key in terms + ([self.parts["processes"]] if "processes" in self.parts else []):
            for k in key.split(" / "):
                if k not in keys:
                    keys.append(k)
        return keys

    def remedies(self) -> list[str]:
        """What a refused run can change, the study keys first (:meth:`drivers`); ``--no-figures`` where the
        figures' memory is at least a tenth of the peak."""
        keys = self.drivers()[:4]
        if self.parts.get("figures", (0,))[0] >= 0.1 * self.peak_bytes:
            keys.append("--no-figures")
        return keys

    def text(self) -> str:
        """The lines `kinsens run --dry-run` prints."""
        desc, nbytes, _ = self.largest_array
        rate = ", ".join(f"{m} {r:,.0f}/s" for m, r in self.fk_rate.items())
        wall = _format_time(self.wall_time_s) if self.wall_time_s is not None else "not measured"
        lines = [
            f"{self.study}: {self.n_workspace} workspace poses, {self.n_points} representative points, "
            f"{self.n_active} of {self.n_sources} sources toleranced",
            f"  rows per pose: workspace {self.rows['workspace']:,}, points {self.rows['points']:,}, "
            f"precision design {self.rows['design']:,}; {self.chunk_poses} poses per chunk, "
            f"{self.n_workers} worker{'s' if self.n_workers != 1 else ''}",
            f"  FK evaluations: {self.fk_evaluations:,}"
            + (f" (with {self.robustness_runs} reduced studies of the [robustness] sweep at N = "
               f"{self.robustness_samples}, an upper bound)" if self.robustness_runs else ""),
            f"  largest array: {desc} = {format_bytes(nbytes)}",
            f"  peak memory (estimate): {format_bytes(self.peak_bytes)}",
            f"  wall time (estimate): {wall}" + (f" at the measured rate ({rate})" if rate else "")
            + ("; the computation only: the figures and the report come on top (--no-figures skips the figures)"
               if self.wall_time_s is not None else ""),
        ]
        return "\n".join(lines)


def _pose_counts(spec, mech) -> tuple[int, int]:
    w = spec.workspace
    if mech.task_space:
        n_ws = len(w["poses"]) if "poses" in w else int(np.prod(w["grid"])) if w.get("grid") else int(w["samples"])
    elif w.get("grid") is not None:
        n_ws = int(w["grid"]) ** len(mech.joint_names)
    else:
        n_ws = int(w["samples"])
    p = spec.points
    n_pts = 13 if "layout" in p else len(p["poses"]) if "poses" in p else int(p["samples"])
    return n_ws, n_pts


def _n_active(spec, mech) -> int:
    t = spec.tolerances
    return sum(1 for s in mech.sources if float(t["sources"].get(s.name, t[s.group])) > 0)


def _measure_rates(mech, models, n_sources, repeat: int = 3, rows: int = 2048) -> dict:
    """FK evaluations per second of ``mech.error`` for each model (a few poses x ``rows`` machines)."""
    try:
        q = np.asarray(mech.example_poses(), dtype=float)[:4]
    except Exception:  # noqa: BLE001 - a mechanism without example poses: no measured rate
        return {}
    rng = np.random.default_rng(0)
    dp = rng.uniform(-1e-4, 1e-4, size=(rows, n_sources))
    rates = {}
    for model in models:
        best = math.inf
        try:
            for _ in range(repeat):
                t0 = time.perf_counter()
                mech.error(model, q, dp)
                best = min(best, time.perf_counter() - t0)
        except Exception:  # noqa: BLE001 - no rate rather than a failed estimate
            continue
        rates[model] = q.shape[0] * rows / max(best, 1e-9)
    return rates


def _gemm_rate() -> float:
    """Floating-point operations per second of a bootstrap-sized matrix product (one thread)."""
    a = np.random.default_rng(0).random((26, 2048))
    c = np.random.default_rng(1).random((64, 2048))
    from threadpoolctl import threadpool_limits

    best = math.inf
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(3):
            t0 = time.perf_counter()
            a @ c.T
            best = min(best, time.perf_counter() - t0)
    return 2 * 26 * 2048 * 64 / max(best, 1e-9)


def estimate(spec, mech=None, *, samples: int | None = None, quick: bool = False, n_jobs: int | None = None,
             backend: str | None = None, scheduler: str | None = None, measure: bool = True,
             figures: bool = True) -> Estimate:
    """Predict the peak memory, FK evaluations and wall time of running ``spec``.

    Parameters
    ----------
    spec : StudySpec
        A validated study (its sizes are bounded by the loader).
    mech : Mechanism, optional
        ``spec.build_mechanism()`` if omitted.
    samples, quick, n_jobs, backend :
        The command-line overrides, as :func:`kinsens.pipeline.mc_config` applies them.
    scheduler : str, optional
        A dask scheduler's address given on the command line (else the study's
        ``[run] scheduler``): its workers are not this machine's and are not
        counted; without one, a dask run's local 2-worker cluster is.
    measure : bool
        Time a small FK batch of the mechanism (a few ms) for the wall-time
        estimate; False leaves ``wall_time_s`` None.
    figures : bool
        The run draws the figures (``--no-figures``: False); their stage comes
        after the Monte-Carlo, and its memory is counted in the peak.
    """
    mech = mech if mech is not None else spec.build_mechanism()
    backend = backend or spec.backend
    jobs = n_jobs if n_jobs is not None else spec.n_jobs
    n_workers, _ = cap_n_jobs(jobs, backend)
    local_dask = backend == "dask" and not (scheduler or spec.scheduler)  # the 2-worker cluster a run starts here
    if backend == "dask":
        n_workers = 2 if local_dask else 1  # a remote cluster's memory is not ours
    n_ws, n_pts = _pose_counts(spec, mech)
    n_src, D, n_out = mech.n_sources, _n_active(spec, mech), len(mech.outputs)
    n_out1 = n_out + 1
    N = samples if samples is not None else spec.samples
    R, T, mc = spec.bootstrap, spec.trajectories, spec.mc_samples
    if quick:
        N, R, T, mc = (min(N, _QUICK["samples"]), min(R, _QUICK["bootstrap"]), min(T, _QUICK["trajectories"]),
                       min(mc, _QUICK["mc_samples"]))
    methods, models = set(spec.methods), tuple(spec.models)
    ws_methods = methods & {"sobol", "morris"}
    pt_methods = methods & {"efast", "delta"}
    sobol_rows = N * (2 * D + 2 if spec.second_order else D + 2) if "sobol" in methods else 0
    stats_rows = sobol_rows if "sobol" in methods else (N if ws_methods else 0)
    morris_rows = T * (D + 1) if "morris" in methods else 0
    efast_rows = max(N, 65) * D if "efast" in methods else 0
    delta_rows = N if "delta" in methods else 0
    rows_ws = stats_rows + morris_rows
    rows_pt = efast_rows + delta_rows
    design_n = mc if methods else 0
    f8 = 8

    def chunk(rows, n):  # the driver's chunk size: [run] chunk_poses, else its balanced chunks
        if not rows or not n:
            return 0
        if spec.chunk_poses:
            return min(n, spec.chunk_poses)
        from kinsens.montecarlo.driver import balanced_chunk_poses

        return balanced_chunk_poses(n, rows, 1 if backend == "sequential" else n_workers)

    P_ws, P_pt = chunk(rows_ws, n_ws), chunk(rows_pt, n_pts)
    parts: dict = {}
    arrays: list = []
    # designs, drawn once in the parent (SALib builds the matrix, then it is expanded to every source)
    design_x = (rows_ws + rows_pt) * n_src * f8
    parts["designs"] = (2 * design_x, "[analysis] samples")
    if rows_ws:
        arrays.append((f"workspace design ({rows_ws:,} rows × {n_src} sources)", rows_ws * n_src * f8,
                       "[analysis] samples"))
    # one chunk per worker: errors, outputs, linearisation, masked copy
    k_ws = (5 * n_out + 4) * P_ws * rows_ws * f8
    k_pt = (3 * n_out + 4) * P_pt * rows_pt * f8
    boot_chunk = 6 * P_ws * n_out1 * R * D * f8 if "sobol" in methods else 0
    worker = max(k_ws + boot_chunk, k_pt)
    parts["chunks"] = (n_workers * worker, "[analysis] samples / [run] chunk_poses / [run] n_jobs")
    if rows_ws:
        arrays.append((f"chunk outputs ({n_out1} outputs × {P_ws} poses × {rows_ws:,} rows)",
                       n_out1 * P_ws * rows_ws * f8, "[analysis] samples"))
    if rows_pt:
        arrays.append((f"point outputs ({n_out1} outputs × {P_pt} points × {rows_pt:,} rows)",
                       n_out1 * P_pt * rows_pt * f8, "[analysis] samples"))
    # Sobol bootstrap replicates kept for every pose, per model
    if "sobol" in methods:
        boot_one = n_ws * n_out1 * R * D * f8
        parts["bootstrap"] = ((2 * len(models) + 2) * boot_one, "[analysis] bootstrap / [workspace] grid")
        arrays.append((f"bootstrap replicates ({n_ws} poses × {n_out1} outputs × {R} resamples × {D} sources)",
                       boot_one, "[analysis] bootstrap"))
        if spec.second_order:
            s2 = n_ws * n_out1 * D * D * f8 * 3
            parts["second_order"] = (s2 * len(models), "[analysis] second_order")
    # Monte-Carlo precision design (all points at once; not concurrent with the chunks)
    des = (3 * n_out + 6) * n_pts * design_n * f8 + design_n * n_src * f8
    kept_design = 2 * n_pts * design_n * f8 * len(models)
    if design_n:
        arrays.append((f"precision-design errors ({n_out} outputs × {n_pts} points × {design_n:,} machines)",
                       n_out * n_pts * design_n * f8, "[design] mc_samples"))
    parts["design"] = (kept_design, "[design] mc_samples / [points] samples")
    # per-pose tables of every model (small next to the rest)
    per_pose = len(models) * (n_ws + n_pts) * n_out1 * n_src * f8 * 12
    parts["tables"] = (per_pose, "[workspace] grid")
    from kinsens.mechanisms.compiled import expected as compiled_expected

    mc = bool(methods)  # worker processes run only a Monte-Carlo
    loky_workers = mc and backend == "loky" and n_workers > 1
    numba = compiled_expected() and mc
    # the processes that run the kernels: the workers (loky, a local dask cluster), else this one (a remote
    # cluster's are not counted)
    in_this = not (loky_workers or local_dask) and backend != "dask"
    kernel_procs = 1 if in_this else (n_workers if loky_workers or local_dask else 0)
    if loky_workers:
        # worker processes: each imports numpy and kinsens' kernels and maps the designs; the parent keeps
        # up to 2 tasks per worker in flight (joblib's pre_dispatch)
        parts["worker designs"] = (3 * n_workers * design_x, "[analysis] samples / [run] n_jobs")
        parts["processes"] = (n_workers * (_WORKER_BYTES + numba * _NUMBA_BYTES) + _LOKY_BYTES, "[run] n_jobs")
    elif mc and local_dask:  # each worker draws its own designs
        parts["worker designs"] = (2 * n_workers * design_x, "[analysis] samples")
        parts["processes"] = (n_workers * (_DASK_WORKER_BYTES + numba * _NUMBA_BYTES), "[run] backend")
    # this process: its interpreter and libraries, and numba where it runs the kernels itself
    this = _PROCESS_BYTES + (numba and in_this) * _NUMBA_BYTES
    kept = _kept_preparations(mech, models, sobol_rows, n_src) if numba else 0
    if kept and kernel_procs:
        parts["kept preparations"] = (kernel_procs * kept, "[analysis] samples")
    parent = sum(b for b, _ in parts.values())
    before = parent - parts["chunks"][0] - kept_design + des  # the precision design, before the Monte-Carlo
    if figures:
        # after the Monte-Carlo (its workers keep their pages): matplotlib and a figure in this process, and
        # each forked drawing process' own pages (copy-on-write copies of this one's, its figures)
        forks = figure_processes(jobs) - 1
        parts["figures"] = (_FIGURE_BYTES + forks * _FORK_BYTES, "--no-figures")
        parent += parts["figures"][0]
    # x 1.15: calibrated against measured peaks (docs/long-runs.md)
    peak = 1.15 * (max(parent, before) + this)
    largest = max(arrays, key=lambda a: a[1]) if arrays else ("none (no Monte-Carlo method)", 0, "[analysis] methods")

    fk_ws = n_ws * rows_ws
    fk_pt = n_pts * rows_pt
    fk_design = 3 * n_pts * design_n
    fk_total = len(models) * (fk_ws + fk_pt + fk_design)

    rates: dict = {}
    wall = None
    if measure:
        rates = _measure_rates(mech, models, n_src)
        if rates and len(rates) == len(models):
            kernel = sum(_KERNEL_FACTOR * (fk_ws + fk_pt) / rates[m] for m in models)
            serial = sum(_DESIGN_FACTOR * fk_design / rates[m] for m in models)
            analysis = 0.0
            if "sobol" in methods:
                K = 2 * D + 2 + (D * (D - 1) // 2 if spec.second_order else 0)
                analysis += _BOOT_FACTOR * 2.0 * K * N * R * n_ws * n_out1 / _gemm_rate()
            if "morris" in methods:
                analysis += n_ws * n_out1 * (_MORRIS_S[0] + _MORRIS_S[1] * T * R * D)
            if "efast" in methods:
                analysis += n_pts * n_out1 * (_EFAST_S[0] + _EFAST_S[1] * max(N, 65) * R) * max(1.0, D / 12)
            if "delta" in methods:
                analysis += n_pts * (_DELTA_S[0] + _DELTA_S[1] * N * R) * max(1.0, D / 12)
            workers = 1 if backend in ("dask", "sequential") else max(1, min(n_workers, cpu_count()))
            wall = 1.0 + serial + (kernel + analysis * len(models)) / workers
    rows_gsa = len(models) * (n_ws * n_out1 * n_src * (1 + 2 * ("sobol" in methods) + 2 * ("morris" in methods))
                              + n_pts * n_out1 * n_src * 2 * len(pt_methods))
    report = _REPORT_BYTES + rows_gsa * 130
    est = Estimate(spec.name, n_ws, n_pts, D, n_src, n_out, {"workspace": rows_ws, "points": rows_pt,
                                                              "design": design_n},
                   max(P_ws, P_pt, 1), n_workers, int(fk_total), largest, int(peak), parts, rates, wall,
                   int(report))
    ro = getattr(spec, "robustness", None)
    if not ro:
        return est
    # the sweep: the same study at the reduced N, once per geometry, one after the other (memory: the larger peak)
    n = min(ro["samples"], N)
    runs = 1 + (min(ro["geometries"], 2) if quick else ro["geometries"]) + \
        ((1 if quick else ro["fig14_geometries"]) if ro["fig14_geometries"] else 0)
    sub = estimate(dataclasses.replace(spec, methods=("sobol",), samples=n, mc_samples=max(16, n),
                                       second_order=False, convergence=False, robustness=None),
                   mech, n_jobs=n_jobs, backend=backend, scheduler=scheduler, measure=measure, figures=False)
    wall_all = None if est.wall_time_s is None or sub.wall_time_s is None else \
        est.wall_time_s + runs * sub.wall_time_s
    return dataclasses.replace(est, fk_evaluations=est.fk_evaluations + runs * sub.fk_evaluations,
                               peak_bytes=max(est.peak_bytes, sub.peak_bytes), wall_time_s=wall_all,
                               robustness_runs=runs, robustness_samples=n)


def _kept_preparations(mech, models, sobol_rows: int, n_src: int) -> int:
    """Bytes of per-sample preparations a process running the compiled kernels keeps for the assembled Saltelli
    design's blocks (:func:`kinsens.mechanisms.base.per_sample`, which keeps at most its byte bound)."""
    from kinsens.mechanisms.base import PER_SAMPLE_MAX_BYTES
    from kinsens.montecarlo.designs import ASSEMBLED_MAX_FLOATS

    if not sobol_rows or sobol_rows * n_src > ASSEMBLED_MAX_FLOATS:
        return 0  # not assembled: its blocks are built per call, writable, and nothing is kept
    # per_sample keeps a block's value unless it is over the bound by itself; the blocks of a design of at most
    # ASSEMBLED_MAX_FLOATS values are smaller than the whole design: counting the whole design's value bounds them
    values = [8 * sobol_rows * mech.kept_floats(m) for m in models]
    return min(PER_SAMPLE_MAX_BYTES, sum(values))


def figure_processes(n_jobs: int) -> int:
    """Processes drawing a run's figures (:func:`kinsens.report.figures.render_figures`): 1 with ``n_jobs = 1``
    or without fork (not Linux), else up to the cores (``n_jobs`` capped as for loky; any backend: the figures
    are drawn on this machine), at most :data:`MAX_FIGURE_PROCESSES`."""
    if n_jobs == 1 or not fork_available():
        return 1
    return min(cap_n_jobs(n_jobs, "loky")[0], MAX_FIGURE_PROCESSES)


def _remedy_text(remedies: list[str]) -> str:
    keys = [r for r in remedies if r.startswith("[")]
    flags = [r for r in remedies if not r.startswith("[")]
    return "; ".join(([f"reduce {', '.join(keys)}"] if keys else []) + [f"pass {f}" for f in flags]) or \
        "reduce [analysis] samples"


def check_memory(est: Estimate, limit: int | None, path, *, source: str = "available memory") -> None:
    """Raise :class:`StudyError` if the estimated peak exceeds ``limit`` bytes (None: no check)."""
    if limit is None or est.peak_bytes <= limit:
        return
    keys = est.drivers()
    first = keys[0] if keys else "[analysis] samples"
    m = re.match(r"\[([^\]]+)\] (\S+)", first)
    section, key = (m.group(1), m.group(2)) if m else ("analysis", None)
    desc, nbytes, _ = est.largest_array
    raise StudyError(path, section, f"is too large for the memory: the study needs an estimated {format_bytes(est.peak_bytes)} of memory at its "
                     f"peak (largest array: {desc}, {format_bytes(nbytes)}), more than the {format_bytes(limit)} of "
                     f"{source}; {_remedy_text(est.remedies())}, or see `kinsens run --dry-run`.", key)
