"""Per-chunk work, run in the workers: evaluate every sample row through the exact map and reduce to per-pose statistics and indices."""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import warnings
from contextlib import contextmanager

import numpy as np

from kinsens._validation import remember_z_quantiles
from kinsens.gsa.morris import morris_indices
from kinsens.gsa.sobol import (
    saltelli_indices,
)
from kinsens.mechanisms.base import ARCSEC_PER_RAD
from kinsens.montecarlo.designs import POINT_METHODS, Design, resample_index, row_blocks
from kinsens.montecarlo.percentiles import percentile_rows
from kinsens.seeds import seed_int

__all__ = ['CAPABILITY_PERCENTILES', 'FK_ROWS', 'linear_contributions', 'error_outputs', 'exact_errors', 'chunk_task',
           'point_method', 'pose_chunk_task']

#: percentiles of the signed error per direction (the percentile-based capability, ISO 22514-2: the normal
#: ±3σ points and the median)
CAPABILITY_PERCENTILES = (0.135, 50.0, 99.865)
#: sample rows per call of a mechanism's exact map: its per-machine temporaries (PAR2: ~15 float64 per row of
#: perturbed parameters) are bounded by this instead of by the whole design (flagship at N = 2^16: 917,504 rows,
#: 169 MB traced at one pose in one call; 2^16 rows at a time: the errors plus ~12 MB)
FK_ROWS = 2**16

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
def exact_errors(mech, model, q, X, J=None):
    """``mech.error(model, q, X)``, evaluated about :data:`FK_ROWS` sample rows at a time.

    ``X``: an array or a :class:`~kinsens.montecarlo.designs.SaltelliRows`
    (its rows assembled a block at a time). The exact maps are per machine
    (their own blocking does not change a bit: tests/test_montecarlo.py checks
    every registered mechanism), so the errors equal one call's; only the
    map's temporaries shrink. With ``J`` (n_poses, k, n_sources) also the
    linearised errors ``J X^T``, (k, n_poses, n_rows), from the same blocks.
    """
    n = X.shape[0]
    if n <= FK_ROWS and not hasattr(X, "blocks"):
        e, ok = mech.error(model, q, X)
        return (e, ok) if J is None else (e, ok, np.einsum("pks,ns->kpn", J, X))
    e = ok = lin = None
    for r0, r1, Xb in row_blocks(X, FK_ROWS):
        eb, okb = mech.error(model, q, Xb)
        if e is None:
            e = np.empty(eb.shape[:-1] + (n,), dtype=eb.dtype)
            ok = np.empty(okb.shape[:-1] + (n,), dtype=okb.dtype)
            if J is not None:
                lin = np.empty((J.shape[1], len(q), n))
        e[..., r0:r1] = eb
        ok[..., r0:r1] = okb
        if J is not None:
            lin[..., r0:r1] = np.einsum("pks,ns->kpn", J, Xb)
        del eb, okb, Xb
    return (e, ok) if J is None else (e, ok, lin)


def error_outputs(e, rows):
    """(n_out, P, n) errors -> (P, n_out + n_groups, n): one error norm per output group appended.

    ``rows`` are the output-row indices of each group (:meth:`Mechanism.group_rows`):
    a norm never mixes mm and rad. Written into one array (no concatenated copy).
    """
    K, P, n = e.shape
    Y = np.empty((P, K + len(rows), n), dtype=np.result_type(e.dtype, np.float64))
    Y[:, :K] = e.transpose(1, 0, 2)
    for g, r in enumerate(rows):
        Y[:, K + g] = np.sqrt(np.einsum("kpn,kpn->pn", e[r], e[r]))
    return Y


#: glibc's mallopt parameters, and the values a chunk task runs with: glibc's own largest dynamic mmap threshold
#: on 64-bit (32 MiB), and a trim threshold of 256 MiB: the memory a chunk frees stays in the heap for the next
#: chunk's arrays (a chunk's peak does not grow: it reuses what the last one freed). glibc's pairing (twice the
#: mmap threshold, 64 MiB) trimmed and re-faulted the heap top on every chunk once a chunk's temporaries passed
#: it: at N = 16384, 105 poses, n_jobs = 1, ~170,000 page faults per run, 0.7 s of system time, and 7.0-7.4 s
#: against 6.4 s (none at N <= 8192, so the time grew faster than N)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_CHUNK_MMAP_BYTES, _CHUNK_TRIM_BYTES = 32 * 2**20, 256 * 2**20
_GLIBC_MMAP_DEFAULT = 128 * 1024


def _glibc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        lib = ctypes.CDLL(None)
        lib.mallopt, lib.malloc_trim  # noqa: B018 - glibc's, or none
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return None
    return lib


_LIBC = _glibc()


#: a process that asks for freed memory back (``MALLOC_TRIM_THRESHOLD_``) gets it once no chunk task has run in
#: it for this long (s): back-to-back chunks reuse the heap, and an idle worker holds no chunk's temporaries
IDLE_GIVE_BACK_S = 1.0


class _HeapUse:
    """The chunk tasks running in this process (a dask worker's threads may run several) and the pending
    give-back (a :class:`threading.Timer`), under one lock."""

    def __init__(self):
        self.lock = threading.Lock()
        self.active = 0
        self.timer = None


_HEAP = _HeapUse()


@contextmanager
def reused_temporaries():
    """Run a chunk task with glibc keeping freed temporaries for reuse; give them back once idle if the process
    asked.

    A chunk allocates and frees many arrays of a few MB (errors, outputs, the
    estimator's blocks). glibc serves them from its heap once its dynamic mmap
    threshold has grown past them; but a process started with
    ``MALLOC_TRIM_THRESHOLD_`` in its environment (dask's nanny sets 65536 for
    its workers) has a fixed 128 kB threshold, so every such array is a fresh
    ``mmap`` whose pages fault in again: measured +38 % CPU per chunk (N = 1024,
    53 poses: 0.40 s against 0.29 s; 15x the page faults). During the task the
    thresholds are glibc's largest adapted mmap threshold and a trim threshold
    that keeps a chunk's freed temporaries for the next (:data:`_CHUNK_TRIM_BYTES`). In such a process, once
    no chunk task has run for :data:`IDLE_GIVE_BACK_S`, the environment's thresholds come back and
    ``malloc_trim`` returns the freed memory to the system. Giving it back after every task instead made
    the next task fault its temporaries in again: N = 16384, 4 poses a chunk, ~6,800 page faults and ~28 ms of
    system time per chunk, ~15 %. The arithmetic does not change (bit-identical).
    """
    lib = _LIBC
    if lib is None:
        yield
        return
    with _HEAP.lock:
        if _HEAP.timer is not None:  # a chunk follows the last one: keep its heap
            _HEAP.timer.cancel()
            _HEAP.timer = None
        _HEAP.active += 1
        lib.mallopt(_M_MMAP_THRESHOLD, _CHUNK_MMAP_BYTES)
        lib.mallopt(_M_TRIM_THRESHOLD, _CHUNK_TRIM_BYTES)
    try:
        yield
    finally:
        with _HEAP.lock:
            _HEAP.active -= 1
            if _HEAP.active == 0 and os.environ.get("MALLOC_TRIM_THRESHOLD_") is not None:
                timer = threading.Timer(IDLE_GIVE_BACK_S, _give_back, args=(lib,))
                timer.daemon = True
                _HEAP.timer = timer
                timer.start()


def _give_back(lib) -> None:
    """The environment's glibc thresholds back, and the freed memory trimmed: unless a chunk task started (or
    ended, with its own give-back pending) since this one was scheduled."""
    with _HEAP.lock:
        if _HEAP.active or _HEAP.timer is not threading.current_thread():
            return
        _HEAP.timer = None
        try:
            lib.mallopt(_M_TRIM_THRESHOLD, int(os.environ.get("MALLOC_TRIM_THRESHOLD_", _CHUNK_TRIM_BYTES)))
            lib.mallopt(_M_MMAP_THRESHOLD, int(os.environ.get("MALLOC_MMAP_THRESHOLD_", _GLIBC_MMAP_DEFAULT)))
        except ValueError:  # pragma: no cover - a malformed variable: glibc ignored it too
            pass
        lib.malloc_trim(0)


def pose_chunk_task(mech, model, poses, active, methods_X, r_index, cfg, conv_sizes, z_quantiles=None):
    """:func:`chunk_task` of ``poses = (q, J, pose_seeds)``, the chunk's own arguments in one tuple (what the
    driver sends: joblib's dask backend sends a tuple inline, where it would scatter each array). Defined here,
    so that a worker unpickling the task imports this module only, not the driver (and pandas).
    ``z_quantiles``: the parent's :func:`~kinsens._validation.z_quantiles` (no scipy.special import here)."""
    remember_z_quantiles(z_quantiles)
    q, J, pose_seeds = poses
    return chunk_task(mech, model, q, J, active, methods_X, r_index, pose_seeds, cfg, conv_sizes)


def chunk_task(mech, model, q, J, active, methods_X, r_index, pose_seeds, cfg, conv_sizes):
    """Evaluate all sample rows at the poses ``q``; return per-pose statistics.

    ``methods_X`` is ``{method: X}`` or a :class:`~kinsens.montecarlo.designs.Design` (its recipe: the arrays are
    drawn once in this process), ``r_index`` the bootstrap indices or their
    :class:`~kinsens.montecarlo.designs.ResampleRecipe`. Runs under
    :func:`reused_temporaries`.
    """
    with reused_temporaries():
        return _chunk(mech, model, q, J, active, methods_X, r_index, pose_seeds, cfg, conv_sizes)


def _nanpercentile_rows(a, q):
    return np.nanpercentile(a, q, axis=-1)


def _chunk(mech, model, q, J, active, methods_X, r_index, pose_seeds, cfg, conv_sizes):
    D = int(active.sum())
    if isinstance(methods_X, Design):
        methods_X = methods_X.sources()  # arrays, the Saltelli design as SaltelliRows
    r_index = resample_index(r_index)
    res = {}
    stats_X = methods_X["sobol"] if "sobol" in methods_X else methods_X["_stats"]
    rows = [r for _, r in mech.group_rows()]
    pos = rows[0]  # the position rows: the linearisation error, the capability, the spec
    e, ok, d = exact_errors(mech, model, q, stats_X, J=J[:, pos])  # d: the linearised errors J dP
    Y = error_outputs(e, rows)  # (P, n_out + n_groups, n)
    nrm = Y[:, e.shape[0], :]  # the first group's (position) norm: the error statistics and the spec
    nf = (~ok).sum(axis=1)
    res["n_failed"] = nf
    res["n_rows"] = np.full(len(q), stats_X.shape[0])
    with np.errstate(invalid="ignore"):
        res["mean"] = nrm.mean(axis=1)
        res["std"] = nrm.std(axis=1)
        res["rms"] = np.sqrt((nrm * nrm).mean(axis=1))
        res["max"] = nrm.max(axis=1)
        res["p95"] = percentile_rows(nrm, 95)
        np.subtract(e[pos], d, out=d)  # the linearisation error of the position (mm), in place
        dn = np.sqrt(np.einsum("kpn,kpn->pn", d, d))
        del d
        res["lin_rms"] = np.sqrt((dn * dn).mean(axis=1))
        res["lin_max"] = dn.max(axis=1)
        del dn
        if len(rows) > 1:  # the orientation error norm, rad
            rn = Y[:, e.shape[0] + 1, :]
            res["rot_mean"] = rn.mean(axis=1)
            res["rot_p95"] = percentile_rows(rn, 95)
            res["rot_max"] = rn.max(axis=1)
    # signed error of every position direction (capability): mean, std and the percentiles of ISO 22514-2
    every = ok.all()
    ep = e[rows[0]] if every else np.where(ok[None], e[rows[0]], np.nan)  # (K, P, n)
    # the nan-functions only if a machine failed: nanpercentile loops over the slices, nanmean and nanstd copy
    # the errors first (the same sums otherwise: bit-identical, ~4x faster); percentile_rows: np.percentile's
    # values by exact selection (kinsens.montecarlo.percentiles)
    pct, mean, std = (percentile_rows, np.mean, np.std) if every else (_nanpercentile_rows, np.nanmean, np.nanstd)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a pose where every machine failed: NaN
        res["dir_mean"] = mean(ep, axis=2).T  # (P, K)
        res["dir_std"] = std(ep, axis=2, ddof=1).T
        res["dir_pct"] = pct(ep, CAPABILITY_PERCENTILES).transpose(2, 1, 0)  # (P, K, 3)
    del ep
    if cfg.spec_mm is not None or cfg.spec_arcsec is not None:
        meets = ok.copy()
        if cfg.spec_mm is not None:
            meets &= nrm <= cfg.spec_mm
        if cfg.spec_arcsec is not None and len(rows) > 1:
            meets &= Y[:, e.shape[0] + 1, :] <= cfg.spec_arcsec / ARCSEC_PER_RAD
        outs = list(mech.outputs)
        for o, s in cfg.direction_spec_mm:
            meets &= np.abs(e[outs.index(o)]) <= s
        res["p_meet"] = meets.mean(axis=1)
        # machines meeting the spec at every pose of the chunk, 8 to a byte (np.packbits: the parent folds the
        # bytes by &, exact; N = 2^16: 115 kB per chunk instead of 917 kB)
        res["all_meet_bits"] = np.packbits(meets.all(axis=0))
        # the independent machines among the rows (Clopper-Pearson): the Saltelli design's base matrix A
        # (every (D+2)-th row, 2D+2 with second order); every row of a plain sample
        step = (2 * D + 2 if cfg.second_order else D + 2) if "sobol" in methods_X else 1
        res["n_meet_base"] = meets[:, ::step].sum(axis=1)
        res["n_base"] = np.full(len(q), meets[:, ::step].shape[1])
        del meets
    del e, nrm  # only the outputs Y from here on
    if "sobol" in methods_X:
        good = nf == 0
        Yg = Y if good.all() else np.where(good[:, None, None], Y, 0.0)  # a pose with a failed machine: NaN below
        del Y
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
        # one vectorised call for the chunk (kinsens.gsa.morris: SALib's morris.analyze per output, with each
        # pose's seed, to rounding); poses with a failed row stay NaN
        Xm = methods_X["morris"]
        em, okm = exact_errors(mech, model, q, Xm)
        Ym = error_outputs(em, rows)
        n_out = Ym.shape[1]
        mu_star = np.full((len(q), n_out, D), np.nan)
        sigma = np.full_like(mu_star, np.nan)
        conf = np.full_like(mu_star, np.nan)
        good = okm.all(axis=1)
        if good.any():
            seeds = np.array([seed_int(s) for s in pose_seeds], dtype=np.int64)[good, None]
            est = morris_indices(Xm[:, active], Ym[good], num_levels=cfg.morris_levels,
                                 num_resamples=cfg.bootstrap, conf_level=cfg.conf_level, seed=seeds)
            mu_star[good], sigma[good], conf[good] = est.mu_star, est.sigma, est.mu_star_conf
        res["morris_mu_star"], res["morris_sigma"], res["morris_mu_star_conf"] = mu_star, sigma, conf
    for m in POINT_METHODS:
        if m not in methods_X:
            continue
        res.update(point_method(m, mech, model, q, methods_X[m], active, pose_seeds, cfg))
    return res


def point_method(m, mech, model, q, X, active, pose_seeds, cfg):
    """eFAST (SALib, one output at a time) or delta (kinsens.gsa.delta, vectorised) at the poses ``q``."""
    from SALib.analyze import fast as fast_analyze

    from kinsens.gsa.delta import delta_indices

    D = int(active.sum())
    e, ok = exact_errors(mech, model, q, X)
    Y = error_outputs(e, [r for _, r in mech.group_rows()])
    del e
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


