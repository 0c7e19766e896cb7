"""Worker start-up overlapped with the parent's first stages.

A loky worker pays once per run for its imports (the kernel and its
estimators, ~0.4 s; not scipy.special: the parent sends its normal quantiles)
and for loading numba's cached machine code (~0.3 s import and ~0.5 s first
call per kernel). :func:`start_workers` sends one small task
per worker as soon as a run starts, so that those costs overlap the parent's
preparation, deterministic indices and precision design instead of delaying
the Monte-Carlo stage; :meth:`Warmup.wait` collects them before it. The
warm-up computes nothing that enters a result.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Warmup", "start_workers", "warm_worker"]


#: a warm-up task lasts at least this long (s), so that the tasks overlap and each worker takes one
HOLD_S = 0.2


def warm_worker(mech, models, q, design=None, resamples=None, z_quantiles=None) -> int:
    """Import what a chunk task imports, run each model's kernel once at the pose ``q`` (1, n_joints), and
    draw the study's ``design`` (a :class:`~kinsens.montecarlo.designs.Design`) and bootstrap ``resamples``
    (a :class:`~kinsens.montecarlo.designs.ResampleRecipe`) into this process' cache, as the first chunk
    would. ``z_quantiles`` (``{conf_level: z}``, the parent's :func:`~kinsens._validation.z_quantiles`) are
    remembered, as a chunk task remembers them: scipy.special is not imported.

    Lasts at least :data:`HOLD_S` (an already warm worker waits), so that no
    worker takes two warm-up tasks while another takes none.
    """
    import os
    import time

    t0 = time.perf_counter()
    from kinsens._validation import remember_z_quantiles
    from kinsens.montecarlo import kernel  # noqa: F401 - the import is the point

    from kinsens.gsa.morris import morris_indices
    from kinsens.montecarlo.designs import resample_index
    from kinsens.montecarlo.percentiles import percentile_rows

    remember_z_quantiles(z_quantiles)
    # Morris' compiled bootstrap (its first call loads the kernel and checks it once per process): two
    # one-source trajectories, at a confidence level whose quantile is known here if the parent sent one
    morris_indices(np.array([[0.0], [0.5], [0.5], [0.0]]), np.array([[0.0, 1.0, 2.0, 1.0]]), num_resamples=2,
                   conf_level=next(iter(z_quantiles or {}), 0.95), seed=np.array([1]))
    percentile_rows(np.zeros((1, 2)), 50.0)  # its compiled selection (loaded once per process)
    if design is not None:
        design.sources()
    if resamples is not None:
        resample_index(resamples)
    dp = np.zeros((2, len(mech.source_names)))
    for model in models:
        mech.perturbed_position(model, q, dp)
    time.sleep(max(0.0, HOLD_S - (time.perf_counter() - t0)))
    return os.getpid()


class Warmup:
    """The warm-up tasks in flight; :meth:`wait` returns the worker process ids that ran them."""

    def __init__(self, outputs=None):
        self._outputs = outputs

    def wait(self) -> list:
        out, self._outputs = self._outputs, None
        return [] if out is None else list(out)

    def discard(self) -> None:
        """Let the tasks finish, ignoring their outcome (a run that failed before it needed the workers)."""
        try:
            self.wait()
        except Exception:  # noqa: BLE001 - the run's own error is the one to report
            pass


def start_workers(mech, models, q, config, design=None, resamples=None) -> Warmup:
    """Start the workers of ``config`` (loky, more than one job) warming up; a no-op otherwise.

    The tasks are dispatched asynchronously (joblib's generator output); the
    same reusable loky executor then runs the Monte-Carlo chunks.
    """
    from joblib import Parallel, delayed, effective_n_jobs, parallel_config

    from kinsens._validation import z_quantiles

    if config.backend != "loky" or config.n_jobs == 1 or len(q) == 0:
        return Warmup()
    with parallel_config(backend="loky", n_jobs=config.n_jobs):
        n = effective_n_jobs(config.n_jobs)
        if n <= 1:
            return Warmup()
        zq = z_quantiles(config.conf_level)
        gen = Parallel(return_as="generator_unordered")(
            delayed(warm_worker)(mech, tuple(models), np.asarray(q[:1]), design, resamples, zq) for _ in range(n))
    return Warmup(gen)
