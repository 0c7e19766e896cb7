"""Monte-Carlo tolerance validation through the exact kinematics (docs/theory.md §2, §4).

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
from the study seed: a task carries the design's recipe, a few kB, and every
process draws the same arrays once, see :mod:`kinsens.montecarlo.designs`) and
seeds spawned per pose in the parent; reductions run along the contiguous
sample axis. Results are therefore bit-identical for any ``n_jobs``, chunk size
and joblib backend.
"""


from __future__ import annotations

import os
import sys
import time

import numpy as np

from kinsens._validation import check_choice, z_quantiles
from kinsens.montecarlo.checkpoint import Checkpoint, plan_chunks
from kinsens.montecarlo.designs import (
    POINT_METHODS,
    WORKSPACE_METHODS,
    Design,
    DesignRecipe,
    MCConfig,
    ResampleRecipe,
)
from kinsens.montecarlo.kernel import linear_contributions, pose_chunk_task
from kinsens.montecarlo.result import (
    MCResult,
    aggregate,
    convergence_table,
    expand_sources,
)
from kinsens.seeds import spawn, study_seeds

__all__ = ['ChunkMerger', 'Progress', 'balanced_chunk_poses', 'balanced_chunks', 'run_monte_carlo', 'split_last_round',
           'task_designs']

# --------------------------------------------------------------------------- #
# driver
# --------------------------------------------------------------------------- #
class Progress:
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


class ChunkMerger:
    """Per-pose results placed into whole-workspace arrays as the chunks arrive, in any order.

    Each chunk's arrays are copied into their pose slice of arrays allocated at
    the first chunk, and ``all_meet_bits`` (machines meeting the spec at every
    pose of the chunk, ``np.packbits``) is folded by ``&`` into one array of
    machines, so the parent holds one copy of the results plus the chunk in
    flight instead of every chunk and then their concatenation (``N = 2^16``,
    1000 poses: 1000 chunks each returning 917,504 flags in 114,688 bytes).
    Placement and ``&`` are exact, so the result is bit-identical to
    concatenating the chunks in pose order; :meth:`result` unpacks the flags
    to ``all_meet`` (one bool per machine: ``n_rows`` of the parts).
    """

    def __init__(self, n_poses: int):
        self.n = n_poses
        self.out: dict = {}
        self.placed = 0

    def _place(self, store, key, c, a):
        a = np.asarray(a)
        if key not in store:
            store[key] = np.empty((self.n,) + a.shape[1:], dtype=a.dtype)
        store[key][c] = a

    def add(self, c: slice, part: dict) -> None:
        self.placed += c.stop - c.start
        for key, a in part.items():
            if key in ("all_meet", "all_meet_bits"):  # bools (a checkpoint of an earlier version) or packed
                if key in self.out:
                    self.out[key] &= a
                else:
                    self.out[key] = np.array(a, dtype=bool if key == "all_meet" else np.uint8)
            elif key == "sobol_conv":
                conv = self.out.setdefault(key, {})
                for n, arrays in a.items():
                    store = conv.setdefault(n, {})
                    for i, x in enumerate(arrays):
                        self._place(store, i, c, x)
            else:
                self._place(self.out, key, c, a)

    def result(self) -> dict:
        if self.placed != self.n:  # pragma: no cover - the plan covers every pose exactly once
            raise RuntimeError(f"internal error: {self.placed} of {self.n} poses merged")
        out = dict(self.out)
        if "all_meet_bits" in out:
            flags = np.unpackbits(out.pop("all_meet_bits"), count=int(out["n_rows"][0])).astype(bool)
            out["all_meet"] = flags & out["all_meet"] if "all_meet" in out else flags
        if "sobol_conv" in out:
            out["sobol_conv"] = {n: tuple(v[i] for i in range(len(v))) for n, v in out["sobol_conv"].items()}
        return out


#: floats of sample rows x poses per chunk; a chunk's working set (FK temporaries, outputs, the Sobol
#: estimator's copies) is ~16x that (measured: 2 poses x 917,504 rows, 266 MB traced), so at N = 2^16 this
#: is one pose per chunk, ~130 MB per worker
CHUNK_FLOATS = 2**20


def balanced_chunk_poses(n_poses: int, rows: int, n_workers: int, max_floats: int = CHUNK_FLOATS) -> int:
    """Poses per chunk: at most ``max_floats // rows`` (memory), in a number of chunks that is a multiple of the workers.

    ``ceil(n_poses / size)`` chunks of the memory bound are rounded up to a
    multiple of ``n_workers`` and the poses shared out evenly, so every worker
    gets the same number of (nearly equal) chunks (105 poses at a bound of 36
    poses per chunk, 2 workers: 4 chunks of at most 27 poses instead of 36, 36,
    33, after which one worker idles; the flagship at the 2^20 bound has 6
    chunks of at most 18 poses either way); the driver then runs the last round
    in halves (:func:`split_last_round`). Results do not depend on the chunking
    (bit-identical).
    """
    return max(1, -(-n_poses // balanced_chunks(n_poses, rows, n_workers, max_floats)))


def balanced_chunks(n_poses: int, rows: int, n_workers: int, max_floats: int = CHUNK_FLOATS) -> int:
    """The number of chunks of :func:`balanced_chunk_poses`: the fewest that the memory bound allows, rounded up to
    a multiple of ``n_workers`` (at most ``n_poses``). The driver shares the poses out in exactly that many
    chunks (sizes differing by at most one, :func:`~kinsens.montecarlo.checkpoint.plan_chunks`)."""
    bound = max(1, int(max_floats // max(rows, 1)))
    n_chunks = -(-n_poses // bound)
    if n_workers > 1:
        n_chunks = -(-n_chunks // n_workers) * n_workers
    return max(1, min(n_chunks, n_poses))


def split_last_round(plan: list, n_workers: int) -> list:
    """``plan`` (``(slice, part)`` pairs, ``part`` None for a chunk still to run) with the last ``n_workers`` chunks
    still to run each split into two halves.

    Equal chunks do not end together: the two vCPUs run at different speeds from one moment to the next, so one
    worker took the last chunk while the other idled for up to a chunk (N = 16384, 105 poses, n_jobs = 2: a
    mean idle end of 0.12 s in a ~3 s stage, 0.04 s with the halves; ten interleaved runs). Halves of the last
    round bound it by half a chunk, for ``n_workers`` more tasks. Results do not depend on the chunking
    (bit-identical)."""
    if n_workers <= 1:
        return plan
    last = set([i for i, (_, part) in enumerate(plan) if part is None][-n_workers:])  # indexes in the plan
    out = []
    for i, (c, part) in enumerate(plan):
        mid = (c.start + c.stop) // 2
        out += [(slice(c.start, mid), None), (slice(mid, c.stop), None)] if i in last and mid > c.start else [(c, part)]
    return out


def task_designs(methods, tolerances, config, seeds, samples=None):
    """The designs the tasks carry, and their rows: a :class:`Design` (its recipe) unless ``samples`` are arrays.

    Without Sobol' the error statistics come from a plain random sample
    ``"_stats"`` (seed ``"stats"``). Pre-drawn arrays (a plain dict) are
    carried as they are.
    """
    if samples is None or isinstance(samples, Design):
        recipe = samples.recipe if samples is not None else DesignRecipe.of(methods, tolerances, config, seeds)
        X = Design(recipe.only(methods, **({} if "sobol" in methods else {"_stats": seeds["stats"]})))
        return X, {m: X.n_rows(m) for m in X}
    X = {m: samples[m] for m in methods}
    if "sobol" not in X:
        X["_stats"] = tolerances.sample(config.samples, np.random.default_rng(seeds["stats"]))
    return X, {m: x.shape[0] for m, x in X.items()}


def run_monte_carlo(mech, model, q, tolerances, methods, config: MCConfig, seed, *, labels, points,
                    samples: dict | None = None, label: str = "", checkpoint: Checkpoint | None = None,
                    job: str | None = None) -> MCResult:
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
    samples : Design or dict, optional
        The designs of :func:`~kinsens.montecarlo.designs.sample_methods` (so
        several models share the same machines: the tasks carry its recipe and
        every worker draws the arrays once), or a dict of arrays (carried with
        every task as they are); the study's own recipe if omitted.
    checkpoint : Checkpoint, optional
        Finished pose ranges of this ``job`` are taken from it, and every new
        one is saved to it as it arrives (a killed run resumes; the result is
        bit-identical).
    job : str
        Name of this Monte-Carlo job in the checkpoint (e.g. "closed-loop-workspace").
    """
    from joblib import Parallel, delayed, effective_n_jobs, parallel_config

    t0 = time.perf_counter()
    for m in methods:
        check_choice(m, WORKSPACE_METHODS + POINT_METHODS, "methods", "run_monte_carlo")
    seeds = study_seeds(seed)
    active = tolerances.active
    D = int(active.sum())
    X, rows_of = task_designs(methods, tolerances, config, seeds, samples)
    # the tasks carry recipes (a few kB), not the sample matrices and the bootstrap indices: each process
    # draws those once, bit-identical to the parent's draw (kinsens.montecarlo.designs); local loky workers
    # receive the drawn design instead (its base matrices: no sampler to import in every worker)
    if isinstance(X, Design) and config.backend == "loky":
        X = X.carrying_sources()
    r_index = ResampleRecipe.of(config.samples, config.bootstrap, seeds["bootstrap"]) if "sobol" in X else None
    pose_seeds = spawn(seeds["pose"], len(q))
    J = mech.jacobian(model, q)
    conv_sizes = []
    if config.convergence and "sobol" in X:
        conv_sizes = [config.samples // 2**k for k in (4, 3, 2, 1) if config.samples // 2**k >= 16]
    rows = sum(rows_of.values())
    n_chunks = None
    if config.chunk_poses:
        size = config.chunk_poses
    else:
        with parallel_config(backend=config.backend, n_jobs=config.n_jobs):
            n_workers = effective_n_jobs(config.n_jobs)
        n_chunks = balanced_chunks(len(q), rows, n_workers)
        size = -(-len(q) // n_chunks)  # balanced_chunk_poses: the largest of those chunks
    job = job or f"{model}-{label}"
    plan = plan_chunks(len(q), size, checkpoint.load(job) if checkpoint is not None else {}, n_chunks)
    if n_chunks is not None:  # the default chunking: the last round in halves (an explicit chunk_poses is kept)
        plan = split_last_round(plan, n_workers)
    todo = [c for c, part in plan if part is None]
    progress = Progress(len(q), f"{label or model}", config.progress)
    progress.step(sum(c.stop - c.start for c, part in plan if part is not None))
    if checkpoint is not None:
        checkpoint.total += len(plan)
        checkpoint.reused += len(plan) - len(todo)
    # the chunk's own poses, Jacobians and seeds travel together in one tuple: joblib's dask backend scatters
    # every weakref-able argument over 1 kB (a round trip through the scheduler each) but sends a tuple inline
    zq = z_quantiles(config.conf_level)  # the workers' quantiles: computed once, here
    tasks = (delayed(pose_chunk_task)(mech, model, (q[c], J[c], pose_seeds[c]), active, X, r_index, config, conv_sizes,
                                      zq)
             for c in todo)
    merged = ChunkMerger(len(q))
    for c, part in plan:
        if part is not None:
            merged.add(c, part)
    # parallel_config (not Parallel(backend=...)) so that joblib registers its
    # external dask backend; the generator keeps the chunk order
    with parallel_config(backend=config.backend, n_jobs=config.n_jobs):
        # the default chunks one task each (joblib's auto-batching would send two chunks shorter than 0.2 s
        # together, e.g. the halves of the last round); an explicit chunk_poses may be small: auto-batched. The
        # tasks are dispatched from here on; none when every chunk was reused from the checkpoints (a generator
        # never started would be closed unfinished, and joblib warns of its "0 tasks cancelled")
        results = Parallel(return_as="generator", batch_size=1 if n_chunks is not None else "auto")(tasks) \
            if todo else iter(())
        # the parent's own work while the workers compute (about 50 ms: scipy builds a distribution per source)
        contrib, lin_var = linear_contributions(J, tolerances.std)
        for c, part in zip(todo, results):
            if checkpoint is not None:
                checkpoint.save(job, c.start, c.stop, part)
            merged.add(c, part)
            del part
            progress.step(c.stop - c.start)
    pp = merged.result()

    # expand index arrays to all sources
    for key in list(pp):
        if key.endswith(("_S1", "_ST", "_conf", "_mu_star", "_sigma", "_delta")) and pp[key].ndim == 3:
            pp[key] = expand_sources(pp[key], active)
    pp["linear_S1"] = contrib
    pp["linear_variance"] = lin_var

    outputs = mech.output_labels
    agg = aggregate(pp, mech, model, outputs, active, config)
    conv = None
    if conv_sizes:
        conv = convergence_table(pp, mech, model, outputs, active, config)
    all_meet = float(pp["all_meet"].mean()) if "all_meet" in pp else None
    return MCResult(model, tuple(methods), mech.source_names, tuple(mech.groups), outputs, tuple(labels),
                    np.asarray(points), pp, agg, conv, all_meet,
                    rows_of, time.perf_counter() - t0,
                    tuple(g.norm for g in mech.output_groups), tuple(mech.task_columns()),
                    tuple((g.norm, tuple(r)) for g, r in mech.group_rows()))


