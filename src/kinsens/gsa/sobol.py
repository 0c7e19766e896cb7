"""Vectorised multi-output Sobol' indices from a Saltelli design.

This module reproduces the estimators of :func:`SALib.analyze.sobol.analyze`
(SALib 1.6) for *many outputs at once*: first order and total order following
Saltelli et al. (2010), second order following Saltelli (2002), with the same
normalisation of the output, the same row layout and the same bootstrap
definition of the confidence half-widths. For the same bootstrap row indices
the point estimates and the half-widths agree with SALib's to rounding
(far below 1e-10).

Design
------
* ``Y`` has shape ``(..., n_rows)``: any leading axes are outputs (for example
  ``(poses, outputs)``) and the Saltelli sample rows are on the **last** axis.
  All reductions over sample rows run along a contiguous last axis, one output
  at a time as far as floating point is concerned, so the result for one output
  is bit-for-bit the same whether it is computed alone or in a batch of any
  size or leading shape.
* The bootstrap mean of a per-row statistic ``f`` over resample ``b`` is
  ``sum_i c_bi f_i / N`` where ``c_bi`` is the number of times row ``i`` occurs
  in resample ``b``. All bootstrap statistics of one output are therefore a
  single matrix product ``F @ C.T`` (``F``: statistics x rows, ``C``: resamples
  x rows), issued per output with a fixed shape (BLAS ``gemm``), instead of
  ``D`` fancy-indexing gathers of size ``N x num_resamples`` per output.
* Outputs and resamples are processed in blocks of at most about
  :data:`_MAX_BLOCK_FLOATS` float64 values each (one output is never split).

Degenerate outputs
------------------
SALib divides ``0/0`` for a constant output (with ``RuntimeWarning``) and then
reports 0. Here an index is ``NaN`` when it is undefined, i.e. when the
normalised ``concat(A, B)`` has a range or a variance ``<= eps``
(``eps = np.finfo(float).eps``, SALib's threshold); its half-width is 0 and no
warning is emitted. Bootstrap replicates whose resampled variance is
``<= eps`` are 0, as in SALib, and half-widths are 0 where the resampled
``A``/``B`` values have zero range, as in SALib.

References
----------
.. [Saltelli2010] Saltelli, A., Annoni, P., Azzini, I., Campolongo, F., Ratto,
   M., Tarantola, S. (2010). Variance based sensitivity analysis of model
   output. Design and estimator for the total sensitivity index. Computer
   Physics Communications 181(2), 259-270. doi:10.1016/j.cpc.2009.09.018
.. [Saltelli2002] Saltelli, A. (2002). Making best use of model evaluations to
   compute sensitivity indices. Computer Physics Communications 145(2),
   280-297. doi:10.1016/S0010-4655(02)00280-1
.. [Gamboa2013] Gamboa, F., Janon, A., Klein, T., Lagnoux, A. (2013).
   Sensitivity indices for multivariate outputs. Comptes Rendus Mathematique
   351(7-8), 307-310. doi:10.1016/j.crma.2013.04.016
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from numbers import Integral

import numpy as np

from kinsens._blas import single_thread_blas
from kinsens._validation import check_conf_level, check_int, z_quantile
from kinsens.seeds import as_generator

__all__ = [
    "SobolEstimate",
    "split_saltelli",
    "saltelli_indices",
    "draw_resample_index",
    "salib_resample_index",
    "aggregate_gamboa",
    "aggregate_gamboa_bootstrap",
]

_EPS = np.finfo(float).eps

#: Upper bound (in float64 values) of the working arrays of one block of
#: outputs and of one block of bootstrap counts. A single output whose working
#: set exceeds it is still processed (as a block of one). Small blocks are
#: faster (cache, allocator reuse); they do not change any result.
_MAX_BLOCK_FLOATS = 2**21

#: The bootstrap counts (``num_resamples x N`` float64) are computed once and
#: kept if they fit in this many values, else recomputed for every block of
#: outputs (slower, bounded memory).
_MAX_COUNT_FLOATS = 2**25

_DEFAULT_RESAMPLES = 100


# --------------------------------------------------------------------------- #
# validation helpers
# --------------------------------------------------------------------------- #
def _layout(Y, D, calc_second_order: bool, owner: str):
    """Validate ``Y`` and ``D``; return ``(Y, D, N, step)``."""
    D = check_int(D, "D", owner, minimum=1)
    Y = np.asarray(Y)
    if Y.dtype == bool or not (
        np.issubdtype(Y.dtype, np.integer) or np.issubdtype(Y.dtype, np.floating)
    ):
        raise TypeError(
            f"The 'Y' parameter of {owner} must be a real numeric array. "
            f"Got dtype {Y.dtype} instead."
        )
    if Y.ndim < 1:
        raise ValueError(
            f"The 'Y' parameter of {owner} must have at least one axis (the "
            f"sample rows, last). Got a 0-d array instead."
        )
    n_rows = Y.shape[-1]
    step = 2 * D + 2 if calc_second_order else D + 2
    if n_rows % step or n_rows // step < 2:
        form = "2D+2" if calc_second_order else "D+2"
        other = D + 2 if calc_second_order else 2 * D + 2
        hint = ""
        if n_rows % other == 0 and n_rows // other >= 2:
            hint = (
                f" ({n_rows} is N*{other} with N={n_rows // other}: was the sample "
                f"drawn with calc_second_order={not calc_second_order}?)"
            )
        raise ValueError(
            f"The 'Y' parameter of {owner} must have a last (sample-row) axis of "
            f"length N*({form}) = N*{step} with N >= 2 for D={D} and "
            f"calc_second_order={calc_second_order}. Got {n_rows} rows "
            f"(shape {Y.shape}) instead.{hint}"
        )
    return Y, D, n_rows // step, step


def _split(Yb: np.ndarray, D: int, N: int, step: int, second: bool):
    """Split a C-contiguous ``(m, N*step)`` block into contiguous A, B, AB, BA."""
    m = Yb.shape[0]
    Yt = np.ascontiguousarray(Yb.reshape(m, N, step).transpose(0, 2, 1))
    A = Yt[:, 0]
    B = Yt[:, step - 1]
    AB = Yt[:, 1 : D + 1]
    BA = Yt[:, D + 1 : 2 * D + 1] if second else None
    return A, B, AB, BA


def _resample_index(resample_index, num_resamples, N: int, seed, owner: str):
    if resample_index is None:
        R = _DEFAULT_RESAMPLES if num_resamples is None else num_resamples
        R = check_int(R, "num_resamples", owner, minimum=2)
        return draw_resample_index(N, R, seed)
    r = np.asarray(resample_index)
    if r.dtype == bool or not np.issubdtype(r.dtype, np.integer):
        raise TypeError(
            f"The 'resample_index' parameter of {owner} must be an integer array of "
            f"shape (num_resamples, N). Got dtype {r.dtype} instead."
        )
    if r.ndim != 2 or r.shape[1] != N or r.shape[0] < 2:
        raise ValueError(
            f"The 'resample_index' parameter of {owner} must have shape "
            f"(num_resamples, N) = (>=2, {N}). Got shape {r.shape} instead."
        )
    if num_resamples is not None:
        R = check_int(num_resamples, "num_resamples", owner, minimum=2)
        if R != r.shape[0]:
            raise ValueError(
                f"The 'num_resamples' parameter of {owner} must equal "
                f"resample_index.shape[0] = {r.shape[0]}. Got {R} instead."
            )
    if r.size and (r.min() < 0 or r.max() >= N):
        raise ValueError(
            f"The 'resample_index' parameter of {owner} must hold row indices in "
            f"[0, {N}). Got values in [{r.min()}, {r.max()}] instead."
        )
    return np.ascontiguousarray(r, dtype=np.intp)


#: the bootstrap plan of the last read-only resample index seen, kept while that array lives, if it holds at most
#: this many count values: the chunk tasks of a study pass the same cached index (designs.resample_index) and
#: would otherwise validate it, convert it and count it again for every call (~10 ms at N = 16384)
_PLAN_MAX_FLOATS = 2**21
_PLAN_LOCK = threading.Lock()
_PLAN: dict = {}


def _bootstrap_plan(resample_index, num_resamples, N: int, seed, owner: str):
    """``(R, r, r_blocks, counts, used)``: the number of resamples, the validated indices (R, N) (None where the
    counts are kept), the resample blocks (their shape depends on N and R only, not on the outputs), their counts
    (None if they exceed ``_MAX_COUNT_FLOATS``: counted per output block from ``r`` then) and the rows any
    resample uses. A read-only ``resample_index`` array's plan is kept
    (:data:`_PLAN_MAX_FLOATS`) and reused by the next call given the same array; the same integers either
    way, so results are bit-identical."""
    src = resample_index if isinstance(resample_index, np.ndarray) and not resample_index.flags.writeable else None
    key = None
    if src is not None and src.size <= _PLAN_MAX_FLOATS:
        key = (N, num_resamples)  # with the array itself (its weakref): the shape and dtype are its own
        with _PLAN_LOCK:
            ref = _PLAN.get("ref")
            if _PLAN.get("key") == key and ref is not None and ref() is src:
                return _PLAN["plan"]
    r = _resample_index(resample_index, num_resamples, N, seed, owner)
    R = r.shape[0]
    rb = min(R, max(1, _MAX_BLOCK_FLOATS // N))
    r_blocks = [(b0, min(R, b0 + rb)) for b0 in range(0, R, rb)]
    counts = [_count_block(r[b0:b1], N) for b0, b1 in r_blocks] if R * N <= _MAX_COUNT_FLOATS else None
    used = np.zeros(N, dtype=bool)
    used[r.ravel()] = True
    plan = (R, r if counts is None else None, r_blocks, counts, used)
    if key is not None:
        for a in (used, *(counts or ())):
            a.flags.writeable = False
        with _PLAN_LOCK:
            _PLAN.clear()
            _PLAN.update(key=key, ref=weakref.ref(src, _drop_plan), plan=plan)
    return plan


def _drop_plan(ref) -> None:
    """The kept plan's index was freed: free the plan too (unless another index's plan replaced it)."""
    if _PLAN.get("ref") is ref:
        _PLAN.clear()


def _count_block(r: np.ndarray, N: int) -> np.ndarray:
    """Counts ``C[b, i]`` = occurrences of row ``i`` in resample ``b`` (float64)."""
    rb = r.shape[0]
    flat = (r + (np.arange(rb, dtype=np.intp) * N)[:, None]).ravel()
    return np.bincount(flat, minlength=rb * N).reshape(rb, N).astype(np.float64)


# --------------------------------------------------------------------------- #
# public API
# --------------------------------------------------------------------------- #
def draw_resample_index(N: int, num_resamples: int = _DEFAULT_RESAMPLES, seed=None):
    """Bootstrap row indices as drawn by :func:`saltelli_indices` by default.

    Parameters
    ----------
    N : int
        Base sample size (rows of ``A``).
    num_resamples : int, default 100
        Number of bootstrap resamples (>= 2).
    seed : int, SeedSequence, Generator or None
        Normalised by :func:`kinsens._seed.as_generator`; ``seed=0`` is a real
        seed. A ``Generator`` is advanced.

    Returns
    -------
    numpy.ndarray of int, shape (num_resamples, N)
        Row ``b`` holds the ``N`` row indices of resample ``b``. It is the
        transpose of SALib's draw ``rng.integers(N, size=(N, num_resamples))``
        (SALib's resample ``b`` is its column ``b``), so for an int ``seed > 0``
        it equals :func:`salib_resample_index` and the half-widths equal those
        of ``SALib.analyze.sobol.analyze(..., seed=seed)``.
    """
    owner = "draw_resample_index"
    N = check_int(N, "N", owner, minimum=1)
    R = check_int(num_resamples, "num_resamples", owner, minimum=2)
    rng = as_generator(seed)
    return np.ascontiguousarray(rng.integers(N, size=(N, R)).T, dtype=np.intp)


def salib_resample_index(seed: int, N: int, num_resamples: int = _DEFAULT_RESAMPLES):
    """The bootstrap indices SALib's ``sobol.analyze`` uses for an int ``seed > 0``.

    SALib draws ``r = np.random.default_rng(seed).integers(N, size=(N,
    num_resamples))`` and uses column ``b`` as resample ``b``. This returns
    ``r.T`` (shape ``(num_resamples, N)``), the layout of ``resample_index`` in
    :func:`saltelli_indices`.

    SALib tests ``if seed:``, so for ``seed=0`` or ``None`` it draws from the
    global legacy ``np.random`` state instead; that draw cannot be reproduced
    from the seed and is rejected here.

    Raises
    ------
    TypeError
        If ``seed`` is not an int.
    ValueError
        If ``seed <= 0``.
    """
    owner = "salib_resample_index"
    if isinstance(seed, bool) or not isinstance(seed, Integral):
        raise TypeError(
            f"The 'seed' parameter of {owner} must be an int > 0. Got {seed!r} "
            f"({type(seed).__name__}) instead."
        )
    if seed <= 0:
        raise ValueError(
            f"The 'seed' parameter of {owner} must be an int > 0 (SALib ignores a "
            f"falsy seed and uses the global np.random state). Got {seed!r} instead."
        )
    N = check_int(N, "N", owner, minimum=1)
    R = check_int(num_resamples, "num_resamples", owner, minimum=2)
    r = np.random.default_rng(int(seed)).integers(N, size=(N, R))
    return np.ascontiguousarray(r.T, dtype=np.intp)


def split_saltelli(Y, D, calc_second_order=False):
    """Split Saltelli-design outputs into the ``A``, ``B``, ``AB`` and ``BA`` blocks.

    The row layout is that of SALib's ``separate_output_values`` (and of
    ``SALib.sample.sobol.sample``): rows come in groups of ``step = D + 2``
    (or ``2D + 2``) as ``A, AB_1..AB_D, [BA_1..BA_D,] B``.

    Parameters
    ----------
    Y : array_like, shape (..., n_rows)
        Model outputs, sample rows on the last axis, ``n_rows = N*(D+2)``
        (``N*(2D+2)`` if ``calc_second_order``).
    D : int
        Number of inputs (sources).
    calc_second_order : bool, default False
        Whether the design holds the ``BA`` blocks.

    Returns
    -------
    A, B : numpy.ndarray, shape (..., N)
    AB : numpy.ndarray, shape (..., D, N)
        ``AB[..., j, :]`` is ``A`` with column ``j`` taken from ``B``.
    BA : numpy.ndarray, shape (..., D, N) or None
        ``None`` unless ``calc_second_order``.
    """
    Y, D, N, step = _layout(Y, D, calc_second_order, "split_saltelli")
    lead = Y.shape[:-1]
    Yb = np.ascontiguousarray(Y.reshape(-1, Y.shape[-1]))
    A, B, AB, BA = _split(Yb, D, N, step, bool(calc_second_order))
    A = A.reshape(lead + (N,))
    B = B.reshape(lead + (N,))
    AB = AB.reshape(lead + (D, N))
    if BA is not None:
        BA = BA.reshape(lead + (D, N))
    return A, B, AB, BA


@dataclass(frozen=True, eq=False)
class SobolEstimate:
    """Sobol' indices of a batch of outputs (leading shape ``...``).

    Attributes
    ----------
    S1, ST : numpy.ndarray, shape (..., D)
        First-order and total-order indices ([Saltelli2010]_). ``NaN`` for an
        output whose normalised ``concat(A, B)`` is constant.
    S1_conf, ST_conf : numpy.ndarray, shape (..., D)
        Bootstrap half-widths ``Z * std(replicates, ddof=1)``,
        ``Z = norm.ppf(0.5 + conf_level / 2)``.
    S2, S2_conf : numpy.ndarray, shape (..., D, D), or None
        Second-order indices ([Saltelli2002]_) and half-widths in the upper
        triangle (``j < k``), ``NaN`` elsewhere, as SALib; ``None`` unless
        ``calc_second_order``.
    variance : numpy.ndarray, shape (...)
        ``np.var(concat(A, B))`` of the raw (un-normalised) output; exactly 0
        for an output constant on ``A`` and ``B``. The weight of
        :func:`aggregate_gamboa`.
    S1_boot, ST_boot : numpy.ndarray, shape (..., num_resamples, D), or None
        Bootstrap replicates (``keep_resamples=True`` only).
    S2_boot : numpy.ndarray, shape (..., num_resamples, D, D), or None
        Second-order replicates (upper triangle), with ``keep_resamples`` and
        ``calc_second_order`` only.
    variance_boot : numpy.ndarray, shape (..., num_resamples), or None
        Raw variance of the resampled ``concat(A, B)`` of each replicate
        (``keep_resamples=True`` only); the weights of
        :func:`aggregate_gamboa_bootstrap`.
    conf_level : float
    num_resamples : int
    """

    S1: np.ndarray
    S1_conf: np.ndarray
    ST: np.ndarray
    ST_conf: np.ndarray
    variance: np.ndarray
    S2: np.ndarray | None = None
    S2_conf: np.ndarray | None = None
    S1_boot: np.ndarray | None = None
    ST_boot: np.ndarray | None = None
    S2_boot: np.ndarray | None = None
    variance_boot: np.ndarray | None = None
    conf_level: float = 0.95
    num_resamples: int = _DEFAULT_RESAMPLES

    @property
    def D(self) -> int:
        """Number of sources."""
        return self.S1.shape[-1]

    @property
    def output_shape(self) -> tuple:
        """The leading (output) shape ``...``."""
        return self.S1.shape[:-1]

    def to_frame(self, output_names=None, source_names=None):
        """Tidy table of the first- and total-order indices.

        Parameters
        ----------
        output_names : array_like, optional
            ``prod(output_shape)`` labels (any shape, flattened in C order).
            Default: the flat (C-order) output number ``0, 1, ...``.
        source_names : sequence of str, optional
            ``D`` labels. Default ``x1, ..., xD``.

        Returns
        -------
        pandas.DataFrame
            Columns ``output, source, index, value, conf`` with ``index`` in
            ``{'S1', 'ST'}``; one row per output, index kind and source, in
            that nesting order.
        """
        D = self.D
        M = int(np.prod(self.output_shape, dtype=np.int64))
        if output_names is None:
            outs = np.arange(M)
        else:
            outs = np.asarray(output_names, dtype=object).ravel()
            if outs.size != M:
                raise ValueError(
                    f"The 'output_names' parameter of SobolEstimate.to_frame must "
                    f"have {M} labels. Got {outs.size} instead."
                )
        if source_names is None:
            srcs = np.array([f"x{j + 1}" for j in range(D)], dtype=object)
        else:
            srcs = np.asarray(list(source_names), dtype=object)
            if srcs.size != D:
                raise ValueError(
                    f"The 'source_names' parameter of SobolEstimate.to_frame must "
                    f"have {D} labels. Got {srcs.size} instead."
                )
        value = np.stack([self.S1.reshape(M, D), self.ST.reshape(M, D)], axis=1)
        conf = np.stack([self.S1_conf.reshape(M, D), self.ST_conf.reshape(M, D)], axis=1)
        import pandas as pd

        return pd.DataFrame(
            {
                "output": np.repeat(outs, 2 * D),
                "source": np.tile(srcs, 2 * M),
                "index": np.tile(np.repeat(np.array(["S1", "ST"], dtype=object), D), M),
                "value": value.ravel(),
                "conf": conf.ravel(),
            }
        )


def saltelli_indices(Y, D, **kwargs) -> SobolEstimate:
    """First-, total- (and second-) order Sobol' indices of many outputs at once.

    See :func:`_saltelli_indices` for the parameters. The bootstrap's matrix
    products run with single-threaded BLAS: multi-threaded and single-threaded
    gemm round differently, and loky workers run BLAS single-threaded, so this
    keeps results bit-identical whether the analysis runs in this process
    (``n_jobs=1``) or in workers.
    """
    with single_thread_blas():
        return _saltelli_indices(Y, D, **kwargs)


def _saltelli_indices(
    Y,
    D,
    *,
    calc_second_order=False,
    num_resamples=None,
    conf_level=0.95,
    resample_index=None,
    seed=None,
    keep_resamples=False,
) -> SobolEstimate:
    """First-, total- (and second-) order Sobol' indices of many outputs at once.

    Same estimators as ``SALib.analyze.sobol.analyze`` (SALib 1.6): each output
    is normalised as ``(Y - Y.mean()) / Y.std()`` over all its rows, then

    * ``S1_j = mean(B * (AB_j - A)) / var(concat(A, B))`` ([Saltelli2010]_),
    * ``ST_j = 0.5 * mean((A - AB_j)**2) / var(concat(A, B))`` ([Saltelli2010]_),
    * ``S2_jk = mean(BA_j * AB_k - A * B) / var(concat(A, B)) - S1_j - S1_k``
      ([Saltelli2002]_),

    and the half-widths are ``Z * std(replicates, ddof=1)`` over bootstrap
    replicates that resample the ``N`` rows of ``A``, ``B``, ``AB``, ``BA``
    jointly (the same rows for every output of the batch).

    Parameters
    ----------
    Y : array_like, shape (..., n_rows)
        Model outputs; any leading axes are outputs (e.g. poses x outputs), the
        sample rows are the **last** axis in the row order of
        ``SALib.sample.sobol.sample``: ``n_rows = N*(D+2)``, or ``N*(2D+2)``
        with ``calc_second_order``. Must be finite. A C-contiguous array avoids
        a full copy.
    D : int
        Number of sources (inputs or groups).
    calc_second_order : bool, default False
        Whether ``Y`` holds the ``BA`` rows and ``S2`` is wanted.
    num_resamples : int, optional
        Number of bootstrap resamples (>= 2). Default 100, or
        ``resample_index.shape[0]`` (it must match if both are given).
    conf_level : float, default 0.95
        In (0, 1).
    resample_index : array_like of int, shape (num_resamples, N), optional
        Bootstrap row indices, row ``b`` for resample ``b``. Default:
        :func:`draw_resample_index` ``(N, num_resamples, seed)``, i.e. the
        transpose of SALib's ``(N, num_resamples)`` draw from the same
        Generator, so an int ``seed > 0`` reproduces SALib's half-widths for
        the same seed (:func:`salib_resample_index`). Pass the same indices (or
        the same seed) to separate calls whose replicates are to be combined,
        e.g. by :func:`aggregate_gamboa_bootstrap`.
    seed : int, SeedSequence, Generator or None
        Seed of the default draw; ``seed=0`` is a real seed (SALib's
        ``if seed:`` treats it as none). Ignored if ``resample_index`` is given.
    keep_resamples : bool, default False
        Also return the replicates ``S1_boot``, ``ST_boot``, ``S2_boot`` and
        ``variance_boot``.

    Returns
    -------
    SobolEstimate
        ``S1``, ``ST``, confs: ``(..., D)``; ``S2``: ``(..., D, D)``;
        ``variance``: ``(...)``; replicates: ``(..., num_resamples, D)``.

    Notes
    -----
    *Exactness.* Point estimates are computed with the same floating-point
    operations as SALib. Replicate means are computed as
    ``counts @ statistic / N`` rather than by gathering rows, which equals
    SALib's gathered mean to rounding (~1e-16 relative).

    *Batch independence.* Every reduction over rows is done per output along
    a contiguous axis with a shape that does not depend on the batch, so the
    results for one output are bit-identical whether it is alone or in a batch
    of any size or leading shape.

    *Degenerate outputs.* Where the normalised ``concat(A, B)`` has range or
    variance ``<= eps`` the indices are ``NaN`` (SALib: 0 after a ``0/0``
    warning) and their half-widths 0; no warning is emitted. Replicates with a
    resampled variance ``<= eps`` are 0 and half-widths of ``S1``/``ST`` are 0
    when the resampled ``A``/``B`` have zero range, both as in SALib.

    *Memory.* Outputs are processed in blocks of about
    ``_MAX_BLOCK_FLOATS`` float64 working values (at least one output per
    block) and bootstrap counts in blocks of ``min(num_resamples,
    _MAX_BLOCK_FLOATS // N)`` resamples; the counts are kept across output
    blocks if ``num_resamples * N <= _MAX_COUNT_FLOATS``. The results do not
    depend on the output blocking; the resample blocking depends only on ``N``
    and ``num_resamples``.

    Examples
    --------
    >>> from SALib.sample import sobol as sobol_sample
    >>> problem = {"num_vars": 3, "names": ["x1", "x2", "x3"],
    ...            "bounds": [[-np.pi, np.pi]] * 3}
    >>> X = sobol_sample.sample(problem, 256, calc_second_order=False, seed=1)
    >>> Y = np.sin(X[:, 0]) + 7 * np.sin(X[:, 1]) ** 2      # shape (n_rows,)
    >>> est = saltelli_indices(np.stack([Y, 2 * Y]), 3, seed=1)
    >>> est.S1.shape
    (2, 3)
    """
    owner = "saltelli_indices"
    second = bool(calc_second_order)
    Y, D, N, step = _layout(Y, D, second, owner)
    conf_level = check_conf_level(conf_level, owner)
    keep = bool(keep_resamples)
    R, r, r_blocks, counts, used = _bootstrap_plan(resample_index, num_resamples, N, seed, owner)
    Z = z_quantile(conf_level)

    lead = Y.shape[:-1]
    n_rows = Y.shape[-1]
    M = int(np.prod(lead, dtype=np.int64))
    Y2 = Y.reshape(M, n_rows)

    if second:
        pj, pk = np.triu_indices(D, 1)
    else:
        pj = pk = np.empty(0, dtype=np.intp)
    P = pj.size
    K = 2 * D + 2 + P  # statistics per output: F1 (D), F2 (D), u, w, F3 (P)

    per_output = 3 * n_rows + K * N + 2 * P * N + 4 * N
    mb = max(1, _MAX_BLOCK_FLOATS // per_output)

    S1 = np.empty((M, D))
    ST = np.empty((M, D))
    S1c = np.empty((M, D))
    STc = np.empty((M, D))
    var = np.empty(M)
    S1b = np.empty((M, D, R))
    STb = np.empty((M, D, R))
    varb = np.empty((M, R))
    S2 = S2c = S2b_pairs = None
    if second:
        S2 = np.full((M, D, D), np.nan)
        S2c = np.full((M, D, D), np.nan)
        S2b_pairs = np.empty((M, P, R))

    for m0 in range(0, M, mb):
        m1 = min(M, m0 + mb)
        Yraw = np.array(Y2[m0:m1], dtype=np.float64, order="C")
        if not np.isfinite(Yraw).all():
            bad = m0 + int(np.flatnonzero(~np.isfinite(Yraw).all(axis=1))[0])
            raise ValueError(
                f"The 'Y' parameter of {owner} must be finite. Got a non-finite "
                f"value in output {np.unravel_index(bad, lead) if lead else ()} instead."
            )
        m = m1 - m0

        # raw variance of concat(A, B): the Gamboa weight
        raw_ab = np.concatenate([Yraw[:, 0::step], Yraw[:, step - 1 :: step]], axis=1)
        v = raw_ab.var(axis=1)
        v[np.ptp(raw_ab, axis=1) == 0] = 0.0
        var[m0:m1] = v
        del raw_ab

        # SALib normalisation: (Y - Y.mean()) / Y.std(), per output
        mean = Yraw.mean(axis=1, keepdims=True)
        std = Yraw.std(axis=1, keepdims=True)
        Yn = np.subtract(Yraw, mean, out=Yraw)
        pos = std[:, 0] > 0
        np.divide(Yn, std, out=Yn, where=std > 0)
        Yn[~pos] = 0.0
        std2 = np.where(pos, std[:, 0] ** 2, 0.0)

        A, B, AB, BA = _split(Yn, D, N, step, second)
        del Yn, Yraw

        y = np.concatenate([A, B], axis=1)  # (m, 2N), as SALib's np.r_[A, B]
        yvar = y.var(axis=1)
        defined = (np.ptp(y, axis=1) > _EPS) & (yvar > _EPS)
        mu = y.mean(axis=1)
        del y

        # per-row statistics G (m, K, N)
        G = np.empty((m, K, N))
        np.subtract(AB, A[:, None, :], out=G[:, :D])
        np.square(G[:, :D], out=G[:, D : 2 * D])  # (A - AB)**2
        np.multiply(B[:, None, :], G[:, :D], out=G[:, :D])  # B * (AB - A)
        Ac = A - mu[:, None]
        Bc = B - mu[:, None]
        np.add(Ac, Bc, out=G[:, 2 * D])
        np.add(Ac * Ac, Bc * Bc, out=G[:, 2 * D + 1])
        if second:
            np.subtract(BA[:, pj] * AB[:, pk], (A * B)[:, None, :], out=G[:, 2 * D + 2 :])

        # point estimates (same operations as SALib)
        means = G.mean(axis=2)
        dv = defined[:, None]
        yv = yvar[:, None]
        s1 = np.divide(means[:, :D], yv, out=np.full((m, D), np.nan), where=dv)
        S1[m0:m1] = s1
        ST[m0:m1] = np.divide(0.5 * means[:, D : 2 * D], yv, out=np.full((m, D), np.nan), where=dv)
        if second:
            vjk = np.divide(means[:, 2 * D + 2 :], yv, out=np.full((m, P), np.nan), where=dv)
            S2[m0:m1, pj, pk] = vjk - s1[:, pj] - s1[:, pk]

        # bootstrap: replicate means = G @ counts.T / N, one gemm per output
        for i, (b0, b1) in enumerate(r_blocks):
            C = counts[i] if counts is not None else _count_block(r[b0:b1], N)
            T = np.matmul(G, C.T)  # (m, K, b1 - b0)
            T /= N
            mu_b = 0.5 * T[:, 2 * D]
            var_b = 0.5 * T[:, 2 * D + 1] - mu_b * mu_b  # var over the 2N resampled values
            ok = (var_b > _EPS)[:, None, :]
            vb = var_b[:, None, :]
            s1b = np.divide(T[:, :D], vb, out=np.zeros((m, D, b1 - b0)), where=ok)
            S1b[m0:m1, :, b0:b1] = s1b
            STb[m0:m1, :, b0:b1] = np.divide(
                0.5 * T[:, D : 2 * D], vb, out=np.zeros((m, D, b1 - b0)), where=ok
            )
            if second:
                vjkb = np.divide(T[:, 2 * D + 2 :], vb, out=np.zeros((m, P, b1 - b0)), where=ok)
                S2b_pairs[m0:m1, :, b0:b1] = vjkb - s1b[:, pj] - s1b[:, pk]
            varb[m0:m1, b0:b1] = np.maximum(var_b, 0.0) * std2[:, None]
            del T
        del G

        # half-widths; 0 where the resampled A, B have zero range (SALib)
        Au = A[:, used]
        Bu = B[:, used]
        flat = (np.maximum(Au.max(axis=1), Bu.max(axis=1)) - np.minimum(Au.min(axis=1), Bu.min(axis=1))) == 0
        c1 = Z * S1b[m0:m1].std(axis=2, ddof=1)
        ct = Z * STb[m0:m1].std(axis=2, ddof=1)
        c1[flat] = 0.0
        ct[flat] = 0.0
        S1c[m0:m1] = c1
        STc[m0:m1] = ct
        if second:
            S2c[m0:m1, pj, pk] = Z * S2b_pairs[m0:m1].std(axis=2, ddof=1)

    def out(a, tail):
        return a.reshape(lead + tail)

    S1_boot = ST_boot = S2_boot = variance_boot = None
    if keep:
        S1_boot = out(np.ascontiguousarray(S1b.transpose(0, 2, 1)), (R, D))
        ST_boot = out(np.ascontiguousarray(STb.transpose(0, 2, 1)), (R, D))
        variance_boot = out(varb, (R,))
        if second:
            s2b = np.full((M, R, D, D), np.nan)
            s2b[:, :, pj, pk] = S2b_pairs.transpose(0, 2, 1)
            S2_boot = out(s2b, (R, D, D))

    return SobolEstimate(
        S1=out(S1, (D,)),
        S1_conf=out(S1c, (D,)),
        ST=out(ST, (D,)),
        ST_conf=out(STc, (D,)),
        variance=out(var, ()),
        S2=out(S2, (D, D)) if second else None,
        S2_conf=out(S2c, (D, D)) if second else None,
        S1_boot=S1_boot,
        ST_boot=ST_boot,
        S2_boot=S2_boot,
        variance_boot=variance_boot,
        conf_level=conf_level,
        num_resamples=R,
    )


# --------------------------------------------------------------------------- #
# aggregation over outputs (Gamboa et al. 2013)
# --------------------------------------------------------------------------- #
def _agg_args(S, variance, axis, owner):
    S = np.asarray(S, dtype=np.float64)
    V = np.asarray(variance, dtype=np.float64)
    if V.ndim < 1 or S.shape[: V.ndim] != V.shape:
        raise ValueError(
            f"The 'variance' parameter of {owner} must have shape S.shape[:k] for "
            f"some k >= 1. Got S.shape={S.shape} and variance.shape={V.shape} instead."
        )
    if not np.isfinite(V).all() or (V < 0).any():
        raise ValueError(
            f"The 'variance' parameter of {owner} must be finite and >= 0. "
            f"Got values in [{V.min()}, {V.max()}] instead."
        )
    if isinstance(axis, bool) or not isinstance(axis, Integral) or not -V.ndim <= axis < V.ndim:
        raise ValueError(
            f"The 'axis' parameter of {owner} must be an int in "
            f"[-{V.ndim}, {V.ndim}) (an axis of variance). Got {axis!r} instead."
        )
    return S, V, int(axis) % V.ndim


def _weighted(S, V, ax):
    W = V.reshape(V.shape + (1,) * (S.ndim - V.ndim))
    pos = np.broadcast_to(W > 0, S.shape)
    terms = np.multiply(W, S, out=np.zeros(S.shape), where=pos)
    num = terms.sum(axis=ax)
    tot = W.sum(axis=ax)
    tot = np.broadcast_to(tot, num.shape)
    return np.divide(num, tot, out=np.full(num.shape, np.nan), where=tot > 0)


def aggregate_gamboa(S, variance, axis=0):
    """Variance-weighted aggregate of an index over outputs [Gamboa2013]_.

    ``S_agg = sum_p V_p S_p / sum_p V_p`` over ``axis``, the generalised Sobol'
    index of the vector output ``(Y_p)_p`` of Gamboa, Janon, Klein and Lagnoux
    (2013), e.g. a workspace-aggregated index over poses. Meaningful for
    outputs in the same unit (aggregate over poses, not over outputs of
    different units).

    Parameters
    ----------
    S : array_like, shape (P, ..., D) (or any shape starting with variance's)
        Indices, e.g. ``SobolEstimate.S1`` with the pose axis first; trailing
        axes beyond ``variance.ndim`` are index axes (``D`` or ``D, D``).
    variance : array_like, shape (P, ...)
        Output variances, e.g. ``SobolEstimate.variance``; finite, >= 0.
    axis : int, default 0
        The axis of ``variance`` (and the same axis of ``S``) to aggregate over.

    Returns
    -------
    numpy.ndarray
        ``S`` with ``axis`` removed. Outputs with ``V_p = 0`` (constant
        outputs, whose index is ``NaN``) contribute nothing. Where the total
        variance over ``axis`` is 0 the result is ``NaN`` (undefined), with no
        ``RuntimeWarning``.
    """
    S, V, ax = _agg_args(S, variance, axis, "aggregate_gamboa")
    return _weighted(S, V, ax)


def aggregate_gamboa_bootstrap(S_boot, variance_boot, axis=0, conf_level=0.95):
    """Bootstrap half-width of :func:`aggregate_gamboa`.

    Replicate ``b`` of the aggregate is
    ``sum_p V_p^b S_p^b / sum_p V_p^b`` and the half-width is
    ``Z * std_b(replicates, ddof=1)``, ``Z = norm.ppf(0.5 + conf_level / 2)``.
    This is a valid bootstrap of the aggregate only if replicate ``b`` of every
    output ``p`` used the **same** resample (same ``resample_index``): true
    within one :func:`saltelli_indices` call, and across calls given the same
    ``resample_index`` or seed.

    Parameters
    ----------
    S_boot : array_like, shape (P, ..., num_resamples, D)
        ``SobolEstimate.S1_boot`` / ``ST_boot`` (or ``S2_boot``,
        ``(P, ..., num_resamples, D, D)``).
    variance_boot : array_like, shape (P, ..., num_resamples)
        ``SobolEstimate.variance_boot``. Its last axis is the resample axis.
    axis : int, default 0
        Axis of ``variance_boot`` to aggregate over; not the resample axis.
    conf_level : float, default 0.95

    Returns
    -------
    conf : numpy.ndarray, shape (..., D)
        Half-widths (``NaN`` if any replicate has zero total variance).
    S_agg_boot : numpy.ndarray, shape (..., num_resamples, D)
        The aggregated replicates.
    """
    owner = "aggregate_gamboa_bootstrap"
    conf_level = check_conf_level(conf_level, owner)
    S, V, ax = _agg_args(S_boot, variance_boot, axis, owner)
    if ax == V.ndim - 1:
        raise ValueError(
            f"The 'axis' parameter of {owner} must not be the resample axis (the "
            f"last axis of variance_boot). Got {axis!r} instead."
        )
    if V.ndim < 2 or V.shape[-1] < 2:
        raise ValueError(
            f"The 'variance_boot' parameter of {owner} must have shape "
            f"(P, ..., num_resamples) with num_resamples >= 2. Got {V.shape} instead."
        )
    agg = _weighted(S, V, ax)
    conf = z_quantile(conf_level) * agg.std(axis=V.ndim - 2, ddof=1)
    return conf, agg
