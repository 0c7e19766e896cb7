"""Vectorised multi-output Morris screening (elementary effects).

This module reproduces :func:`SALib.analyze.morris.analyze` (SALib 1.6, no
groups, ``scaled=False``) for *many outputs at once*: the same elementary
effects, the same ``mu``, ``mu_star`` and ``sigma``, and the same bootstrap
half-width ``mu_star_conf`` computed from the **same resamples** SALib draws
for a given seed.

What SALib computes
-------------------
``X`` (``n_rows x D``) is read as ``T = n_rows / (D + 1)`` trajectories of
``D + 1`` rows (``groups=None``: one group per input). In trajectory ``t``
input ``j`` moves between two consecutive rows; the elementary effect is
``(y_high - y_low) / delta`` where ``y_high`` is the output at the row where
``x_j`` is the larger of the two (so the sign of the step never flips the
effect) and ``delta = num_levels / (2 (num_levels - 1))`` is the grid step of
the *unit* hypercube, whatever the bounds of ``X`` (an effect is therefore
``dy / dx`` times the width of the input's range). Then, per input,
``mu = mean(ee)``, ``mu_star = mean(|ee|)``, ``sigma = std(ee, ddof=1)`` over
the ``T`` trajectories and ``mu_star_conf = Z * std_b(mean(|ee[idx_b]|),
ddof=1)`` with ``Z = norm.ppf(0.5 + conf_level / 2)``.

SALib's resamples: ``rng = numpy.random.default_rng(seed)`` (a ``Generator``
seed spawns one child), then for ``j = 0 .. D-1`` in turn
``idx_j = rng.integers(T, size=(num_resamples, T))``. Here the same draws are
made once per distinct seed and shared by every output that has this seed, so
``morris_indices(X, Y, seed=s)[k]`` equals ``morris.analyze(problem, X, Y[k],
seed=s)`` for every ``k``, and an array of seeds (one per output, broadcast
over the leading axes) reproduces a SALib loop that passes a different seed per
output (e.g. one per pose).

Agreement with SALib
--------------------
* Elementary effects: bit-for-bit for a design in which every input moves
  exactly once per trajectory (all designs of ``SALib.sample.morris``): SALib's
  ``einsum`` of the outputs with 0/1 masks adds exact zeros to ``y_high`` and
  ``y_low``; here the two rows are gathered. Other designs (an input that never
  or repeatedly moves in a trajectory) take the same ``einsum`` route as SALib
  (agreement to rounding).
* ``mu``, ``mu_star``, ``sigma``: numpy's reductions over the trajectories on
  the same memory layout as SALib (trajectories on a strided axis, inputs
  contiguous): bit-for-bit on the tested machine, guaranteed to rounding.
* ``mu_star_conf``: the resampled means ``mean(|ee[idx_b]|)`` are
  ``sum_t c_bt |ee_t| / T`` with ``c_bt`` the number of times trajectory ``t``
  occurs in resample ``b``: one matrix product per input for a block of
  outputs, instead of SALib's gather and pairwise sum of ``num_resamples x T``
  values per input and output. Rounding differs in the last bits (relative
  ``~1e-15`` of ``mu_star``; the tests require ``1e-12``).

Non-finite outputs: a trajectory with a non-finite output has ``NaN`` effects
for every input (SALib's ``0 * inf``), so ``mu``, ``mu_star``, ``sigma`` are
``NaN``, and ``mu_star_conf`` is ``NaN`` as soon as one resample contains the
trajectory, as in SALib. A constant output has all four statistics 0, as in
SALib.

Batch invariance
----------------
The elementary effects and their statistics are element-wise operations and
numpy reductions over a fixed axis; the bootstrap products are issued on
blocks of exactly :data:`_BLOCK` outputs (the last one zero-padded) with
single-threaded BLAS, so an output's result is bit-for-bit the same alone or
in a batch of any size or leading shape, and in a worker or in the parent.

Cost
----
Per distinct seed: the ``D * num_resamples * T`` bootstrap draws (the same
number SALib makes per *output*), their counts and one small product per block
and input. The draws for an int seed are taken from the raw PCG64 stream
(:func:`_pcg64_integers_raw`: numpy's own algorithm, checked against
``Generator.integers`` once per process, falling back to it on any mismatch or
on a rejection). Per output: the elementary effects (one gather) and numpy
reductions. So the speed-up over one SALib call per output grows with the
number of outputs that share a seed: with a seed per pose and 3 outputs per
pose (the flagship) the draws and counts dominate.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from numbers import Integral

import numpy as np

from kinsens._blas import single_thread_blas
from kinsens._validation import check_conf_level, check_int, z_quantile

__all__ = ["MorrisEstimate", "morris_delta", "morris_indices", "salib_resample_index"]

_OWNER = "morris_indices"

#: Outputs per bootstrap matrix product (fixed, so results do not depend on the
#: batch size); the last block of a seed group is zero-padded to this size.
_BLOCK = 4

#: Working-set bound (float64 values) of one batch of bootstrap products.
_MAX_WORK_FLOATS = 2**22


@dataclass(frozen=True, eq=False)
class MorrisEstimate:
    """Morris statistics of a batch of outputs.

    Attributes
    ----------
    mu : numpy.ndarray, shape (..., D)
        Mean elementary effect.
    mu_star : numpy.ndarray, shape (..., D)
        Mean absolute elementary effect.
    sigma : numpy.ndarray, shape (..., D)
        Standard deviation (``ddof=1``) of the elementary effects.
    mu_star_conf : numpy.ndarray, shape (..., D)
        Bootstrap half-width of ``mu_star``: ``Z * std_b(mu_star_b, ddof=1)``.
    num_levels, num_resamples : int
    conf_level : float
    """

    mu: np.ndarray
    mu_star: np.ndarray
    sigma: np.ndarray
    mu_star_conf: np.ndarray
    num_levels: int
    num_resamples: int
    conf_level: float

    @property
    def D(self) -> int:
        """Number of inputs."""
        return self.mu.shape[-1]

    @property
    def output_shape(self) -> tuple:
        """The leading (output) shape ``...``."""
        return self.mu.shape[:-1]


def morris_delta(num_levels: int) -> float:
    """SALib's step of the unit grid, ``num_levels / (2 (num_levels - 1))``."""
    p = check_int(num_levels, "num_levels", "morris_delta", minimum=2)
    return p / (2.0 * (p - 1))


def salib_resample_index(seed, D: int, T: int, num_resamples: int) -> np.ndarray:
    """The bootstrap indices SALib's ``morris.analyze`` draws for ``seed``.

    Returns an int array of shape ``(D, num_resamples, T)``: row ``b`` of
    input ``j`` lists the trajectories of resample ``b``. ``seed`` is an int
    (``0`` included), ``None``, a ``SeedSequence``/``BitGenerator`` or a
    ``Generator`` (of which one child is spawned, as SALib does).
    """
    if isinstance(seed, Integral) and not isinstance(seed, bool):
        idx = _pcg64_integers(int(seed), T, D * num_resamples * T)
        if idx is not None:
            return idx.astype(np.int64).reshape(D, num_resamples, T)
    rng = seed.spawn(1)[0] if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    # one call: the same stream as SALib's D calls rng.integers(T, size=(num_resamples, T)), since the bit
    # generator keeps its spare 32-bit half between calls (tested against the D calls)
    return rng.integers(T, size=(D, num_resamples, T))


def _pcg64_integers_raw(seed: int, T: int, n: int):
    """``default_rng(seed).integers(T, size=n)`` (as ``uint32``) from the raw PCG64 stream, or ``None``.

    numpy draws a bounded int below ``2**32`` from one 32-bit half of the
    64-bit PCG64 output (the low half first, the high half kept for the next
    draw) by Lemire's multiply-shift, ``(x * T) >> 32``, rejecting ``x`` when
    ``(x * T) mod 2**32 < (2**32 - T) mod T`` (never for a power of two ``T``,
    where the draw is the top ``log2 T`` bits, shifted in place). The halves
    are a little-endian ``uint32`` view of ``random_raw``. ``None`` if a
    rejection occurs (then the caller takes numpy's own loop).
    """
    x = np.random.PCG64(seed).random_raw(-(-n // 2)).view(np.uint32)[:n]
    if T & (T - 1) == 0:
        k = T.bit_length() - 1
        if k:
            np.right_shift(x, np.uint32(32 - k), out=x)
        else:
            x[...] = 0
        return x
    m = x.astype(np.uint64) * np.uint64(T)  # < 2**63: exact
    thr = (2**32 - T) % T
    if thr and not ((m & np.uint64(0xFFFFFFFF)) >= np.uint64(thr)).all():
        return None
    return (m >> np.uint64(32)).astype(np.uint32)


@functools.lru_cache(maxsize=1)
def _raw_path_ok() -> bool:
    """Whether :func:`_pcg64_integers_raw` reproduces ``Generator.integers`` with this numpy (checked once)."""
    if sys.byteorder != "little":
        return False
    try:
        for seed, T, n in ((12345, 32, 4097), (0, 7, 3001), (2**32 - 1, 1000, 2000), (3, 1, 5)):
            got = _pcg64_integers_raw(seed, T, n)
            if got is None or not np.array_equal(got, np.random.default_rng(seed).integers(T, size=n)):
                return False
    except (AttributeError, TypeError, ValueError):  # pragma: no cover - a numpy without PCG64.random_raw
        return False
    return True


def _pcg64_integers(seed: int, T: int, n: int):
    if seed < 0 or T >= 2**31 or not _raw_path_ok():
        return None
    return _pcg64_integers_raw(seed, T, n)


# --------------------------------------------------------------------------- #
# validation
# --------------------------------------------------------------------------- #
def _as_float_array(a, name):
    try:
        arr = np.asarray(a)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise TypeError(f"The '{name}' parameter of {_OWNER} must be a real array. Got {type(a).__name__} "
                        "instead.") from exc
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"The '{name}' parameter of {_OWNER} must be a real array. Got dtype {arr.dtype} instead.")
    return np.asarray(arr, dtype=float)


def _check_X(X):
    X = _as_float_array(X, "X")
    if X.ndim != 2 or X.shape[1] < 1 or X.shape[0] % (X.shape[1] + 1) or X.shape[0] < 2 * (X.shape[1] + 1):
        raise ValueError(f"The 'X' parameter of {_OWNER} must be a 2-D array of shape (n_rows, D) with n_rows a "
                         f"multiple of D + 1 (at least 2 trajectories). Got shape {X.shape} instead.")
    if not np.isfinite(X).all():
        raise ValueError(f"The 'X' parameter of {_OWNER} must be finite. Got non-finite values instead.")
    return X


def _check_Y(Y, n_rows):
    Y = _as_float_array(Y, "Y")
    if Y.ndim < 1 or Y.shape[-1] != n_rows:
        raise ValueError(f"The 'Y' parameter of {_OWNER} must have shape (..., {n_rows}) (the rows of X on the last "
                         f"axis). Got shape {Y.shape} instead.")
    return Y


def _seed_groups(seed, lead):
    """``(seeds, inverse)``: the distinct seeds and, per flattened output, its seed's position."""
    n = int(np.prod(lead, dtype=np.int64))
    if seed is None or isinstance(seed, (Integral, np.random.Generator, np.random.SeedSequence,
                                         np.random.BitGenerator)):
        if isinstance(seed, bool) or (isinstance(seed, Integral) and seed < 0):
            raise ValueError(f"The 'seed' parameter of {_OWNER} must be a non-negative int, an array of them, a "
                             f"Generator or None. Got {seed!r} instead.")
        return [seed], np.zeros(n, dtype=np.intp)
    arr = np.asarray(seed)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer) or (arr.size and arr.min() < 0):
        raise ValueError(f"The 'seed' parameter of {_OWNER} must be a non-negative int, an array of them, a "
                         f"Generator or None. Got {seed!r} instead.")
    try:
        arr = np.broadcast_to(arr, lead)
    except ValueError:
        raise ValueError(f"The 'seed' parameter of {_OWNER} must be broadcastable to the leading shape "
                         f"{tuple(lead)} of Y. Got shape {arr.shape} instead.") from None
    uniq, inv = np.unique(arr.reshape(-1), return_inverse=True)
    return [int(s) for s in uniq], inv.reshape(-1)


# --------------------------------------------------------------------------- #
# elementary effects
# --------------------------------------------------------------------------- #
def _elementary_effects(X, Y, delta):
    """Effects of shape ``(n_out, T, D)`` (C-contiguous) for ``Y`` of shape ``(n_out, n_rows)``."""
    n_rows, D = X.shape
    T = n_rows // (D + 1)
    Xt = X.reshape(T, D + 1, D)
    dX = Xt[:, 1:, :] - Xt[:, :-1, :]  # (T, step, input): SALib's delta_variables
    inc, dec = dX > 0, dX < 0
    moved = inc | dec
    Y3 = Y.reshape(Y.shape[0], T, D + 1)
    if (moved.sum(axis=1) == 1).all():
        # one step per input and trajectory: SALib's einsum picks exactly y_high and y_low
        step = moved.argmax(axis=1)  # (T, D)
        up = np.take_along_axis(inc, step[:, None, :], axis=1)[:, 0, :]
        hi = np.where(up, step + 1, step)
        lo = np.where(up, step, step + 1)
        base = (np.arange(T) * (D + 1))[:, None]
        diff = np.take(Y, (base + hi).ravel(), axis=-1) - np.take(Y, (base + lo).ravel(), axis=-1)
        ee = (diff / delta).reshape(Y.shape[0], T, D)
        bad = ~np.isfinite(Y3).all(axis=-1)  # SALib: 0 * inf or 0 * nan spreads over the trajectory
        if bad.any():
            ee[bad] = np.nan
        return ee
    # general designs: SALib's masks and einsum
    zero = np.zeros((T, 1, D), dtype=bool)
    w_up = np.concatenate([zero, inc], axis=1).astype(float) + np.concatenate([dec, zero], axis=1)
    w_lo = np.concatenate([inc, zero], axis=1).astype(float) + np.concatenate([zero, dec], axis=1)
    diff = np.einsum("otk,tkj->otj", Y3, w_up) - np.einsum("otk,tkj->otj", Y3, w_lo)
    return np.ascontiguousarray(diff / delta)


@functools.lru_cache(maxsize=8)
def _row_offsets(D, T, R):
    """Flat offsets ``(j R + b) T`` of the rows of a ``(D, R, T)`` count array, repeated ``T`` times.

    ``uint32`` (added in place to the ``uint32`` draws) when the array has fewer than ``2**32`` cells.
    """
    dtype = np.uint32 if D * R * T < 2**32 else np.int64
    off = np.repeat(np.arange(D * R, dtype=dtype) * dtype(T), T)
    off.flags.writeable = False
    return off


def _resample_counts(seed, D, T, R, out=None):
    """``(D, R, T)`` float counts: how often trajectory ``t`` occurs in resample ``b`` of input ``j``."""
    off = _row_offsets(D, T, R)
    flat = None
    if isinstance(seed, Integral) and not isinstance(seed, bool):
        x = _pcg64_integers(int(seed), T, D * R * T)  # uint32, flat
        if x is not None:
            if off.dtype == np.uint32:
                x += off  # the draws' count positions, < 2**32
                flat = x.astype(np.intp)
            else:
                flat = off + x
    if flat is None:
        idx = seed if isinstance(seed, np.ndarray) else salib_resample_index(seed, D, T, R)  # a stateful seed
        flat = off.astype(np.int64) + idx.reshape(-1)
    if out is None:
        out = np.empty((D, R, T))
    out[...] = np.bincount(flat, minlength=D * R * T).reshape(D, R, T)
    return out


def _mu_star_conf(a, seeds, inverse, R, z):
    """Half-widths ``(n, D)`` of the absolute effects ``a`` ``(n, T, D)``.

    Output ``o`` is resampled with ``seeds[inverse[o]]``. The outputs of a seed
    are cut into blocks of :data:`_BLOCK` (the last one padded with zeros);
    the resampled means of a block and an input are one ``(_BLOCK, T) @ (T,
    R)`` product, whatever the number of outputs. Seeds with the same number
    of blocks are processed together (one ``matmul`` call for several seeds).
    """
    n, T, D = a.shape
    bad = ~np.isfinite(a)
    any_bad = bad.any(axis=(1, 2))
    aT = np.zeros((D, n + 1, T))  # inputs first, a zero row n for the padding
    aT[:, :n, :] = np.where(bad, 0.0, a).transpose(2, 0, 1) if any_bad.any() else a.transpose(2, 0, 1)
    out = np.empty((n + 1, D))
    order = np.argsort(inverse, kind="stable")
    starts = np.searchsorted(inverse[order], np.arange(len(seeds) + 1))
    n_blocks = -(-np.diff(starts) // _BLOCK)
    per_block = D * _BLOCK * (R + T) + D * T * R  # working floats of a block (with its seed's counts)
    max_blocks = max(1, _MAX_WORK_FLOATS // per_block)
    # batches: consecutive seeds (in order of their number of blocks) with the same number of blocks
    seed_order = np.argsort(n_blocks, kind="stable")
    i = 0
    while i < len(seed_order):
        nb = int(n_blocks[seed_order[i]])
        if nb == 0:
            i += 1
            continue
        if nb > max_blocks:  # one seed, its blocks in parts
            g = seed_order[i]
            C = _resample_counts(seeds[g], D, T, R).transpose(0, 2, 1)[None, :, None]  # (1, D, 1, T, R)
            sel = order[starts[g]:starts[g + 1]]
            for s0 in range(0, sel.size, max_blocks * _BLOCK):
                _conf_batch(aT, out, C, sel[s0:s0 + max_blocks * _BLOCK][None], n, z)
            i += 1
            continue
        j = i
        while j < len(seed_order) and n_blocks[seed_order[j]] == nb and (j - i + 1) * nb <= max_blocks:
            j += 1
        gs = seed_order[i:j]
        C = np.empty((len(gs), D, R, T))
        for s, g in enumerate(gs):
            _resample_counts(seeds[g], D, T, R, out=C[s])
        C = C.transpose(0, 1, 3, 2)[:, :, None]  # (S, D, 1, T, R), a view
        _conf_batch(aT, out, C, [order[starts[g]:starts[g + 1]] for g in gs], n, z)
        i = j
    out = out[:n]
    for o in np.flatnonzero(any_bad):
        # SALib: a resample that draws a non-finite effect is non-finite, and so is the half-width
        C = _resample_counts(seeds[inverse[o]], D, T, R)
        hit = np.einsum("tj,jrt->j", bad[o].astype(float), (C > 0).astype(float)) > 0
        out[o, hit] = np.nan
    return out


def _conf_batch(aT, out, C, sels, n, z):
    """Half-widths of the outputs ``sels[s]`` (a list of index arrays, one per seed) with counts ``C[s]``."""
    D, _, T = aT.shape
    S = len(sels)
    k = max(len(x) for x in sels)
    nb = -(-k // _BLOCK)
    rows = np.full((S, nb * _BLOCK), n)
    for s, x in enumerate(sels):
        rows[s, :len(x)] = x
    A = aT[:, rows.ravel(), :].reshape(D, S, nb, _BLOCK, T).transpose(1, 0, 2, 3, 4)
    means = np.matmul(A, C) / T  # (S, D, nb, _BLOCK, R): resampled mu_star
    half = z * means.std(axis=-1, ddof=1)  # (S, D, nb, _BLOCK)
    out[rows.ravel()] = half.transpose(0, 2, 3, 1).reshape(-1, D)


# --------------------------------------------------------------------------- #
# public
# --------------------------------------------------------------------------- #
def morris_indices(X, Y, num_levels=4, num_resamples=100, conf_level=0.95, seed=None) -> MorrisEstimate:
    """Morris ``mu``, ``mu_star``, ``sigma`` and ``mu_star_conf`` of many outputs at once.

    Equal to ``SALib.analyze.morris.analyze(problem, X, Y[k], num_levels=...,
    num_resamples=..., conf_level=..., seed=seed_k)`` for every output ``k``
    (no groups, unscaled effects); see the module docstring for the precision.

    Parameters
    ----------
    X : array_like, shape (n_rows, D)
        The trajectory design as ``SALib.sample.morris.sample`` returns it:
        ``T = n_rows / (D + 1) >= 2`` trajectories of ``D + 1`` consecutive
        rows, in the units of the model (only the sign of each step is used).
    Y : array_like, shape (..., n_rows)
        Model outputs; any leading axes are outputs (e.g. poses x outputs), the
        rows of ``X`` are the last axis.
    num_levels : int, default 4
        The number of grid levels of the sample (>= 2); sets ``delta``.
    num_resamples : int, default 100
        Bootstrap resamples of the trajectories (>= 2).
    conf_level : float, default 0.95
        In (0, 1).
    seed : int, array of int, Generator, SeedSequence or None
        SALib's ``seed``: an int (``0`` is a real seed), ``None`` or a
        generator gives every output the same resamples; an array of
        non-negative ints broadcastable to ``Y.shape[:-1]`` gives each output
        the resamples SALib draws for its own seed.

    Returns
    -------
    MorrisEstimate
        Arrays of shape ``Y.shape[:-1] + (D,)``.
    """
    X = _check_X(X)
    num_levels = check_int(num_levels, "num_levels", _OWNER, minimum=2)
    num_resamples = check_int(num_resamples, "num_resamples", _OWNER, minimum=2)
    conf_level = check_conf_level(conf_level, _OWNER)
    n_rows, D = X.shape
    Y = _check_Y(Y, n_rows)
    lead = Y.shape[:-1]
    seeds, inverse = _seed_groups(seed, lead)
    if seeds[0] is None or isinstance(seeds[0], (np.random.Generator, np.random.BitGenerator)):
        # stateful: draw once (the counts may be needed twice, for non-finite effects)
        seeds = [salib_resample_index(seeds[0], D, n_rows // (D + 1), num_resamples)]
    delta = morris_delta(num_levels)
    Yf = Y.reshape(-1, n_rows)
    n = Yf.shape[0]

    ee = _elementary_effects(X, Yf, delta)  # (n, T, D)
    a = np.abs(ee)
    mu = np.mean(ee, axis=1)
    mu_star = np.mean(a, axis=1)
    sigma = np.std(ee, axis=1, ddof=1) if n else np.empty((0, D))

    conf = np.empty((n, D))
    if n:
        z = z_quantile(conf_level)
        with single_thread_blas():
            conf = _mu_star_conf(a, seeds, inverse, num_resamples, z)

    shape = lead + (D,)
    return MorrisEstimate(mu=mu.reshape(shape), mu_star=mu_star.reshape(shape), sigma=sigma.reshape(shape),
                          mu_star_conf=conf.reshape(shape), num_levels=num_levels, num_resamples=num_resamples,
                          conf_level=conf_level)
