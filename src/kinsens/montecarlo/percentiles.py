"""Percentiles along the last axis of long rows: ``np.percentile(a, q, axis=-1)``, the same values bit for bit.

A chunk of the Monte-Carlo takes the 95th percentile of the error norm and the
capability percentiles (0.135, 50, 99.865) of every signed position error at
every pose: one row of ``n`` sampled machines per pose and direction (flagship:
315 rows of 57,344). ``np.percentile`` partitions a copy of each row at the
two order statistics around every percentile and at both ends (~20 ns per
value, ~12 % of a flagship chunk).

The compiled path finds the same order statistics by exact selection:

1. a strided sample of the row (:data:`SAMPLE` to ``2 SAMPLE - 1`` values)
   brackets each wanted rank by two of its values ``lo`` and ``hi`` (a margin
   of :data:`MARGIN` binomial standard deviations of the sample rank, plus
   three values);
2. one branch-free pass over the row per bracket counts the values below
   ``lo`` and copies those in ``[lo, hi]``;
3. if the wanted ranks fall inside the copied window, a selection in the
   window (Hoare's, median-of-three pivot) gives them; otherwise (a bracket
   missed: rare, never wrong) they are selected in the whole row. Rows of at
   most :data:`SHORT` values are selected whole.

The order statistics are values of the row, found by comparisons only, so
they do not depend on the method, the CPU or the sample. The interpolation
between them is numpy's own arithmetic for ``method="linear"`` (``_lerp``:
``a + (b - a) * g``, or ``b - (b - a) * (1 - g)`` where ``g >= 0.5``), and a
row holding a NaN gives NaN, as numpy's does. ``tests/test_percentiles.py``
compares both paths with ``np.percentile`` bit for bit. Two caveats: ``-0.0``
and ``0.0`` compare equal, so where both occur at a wanted rank the sign of a
zero result may differ from numpy's (as between any two selection algorithms);
and a row holding a NaN gives ``+nan`` where numpy gives one of the row's NaNs
(a ``-nan`` row: ``-nan``). Other dtypes of the rows or of ``q``, read-only
rows and ``q`` of two or more dimensions take numpy's path.

The numpy path (``compiled=False``, numba absent or ``KINSENS_NO_NUMBA``) is
``np.percentile`` itself.
"""

from __future__ import annotations

import numpy as np

from kinsens.mechanisms.compiled import available, jit, jit_in, once, use_compiled

__all__ = ["percentile_rows"]

#: values in a row's strided sample, at least (its order statistics bracket the wanted ranks)
SAMPLE = 1024
#: half-width of a bracket in binomial standard deviations of the sample rank, plus a few values
MARGIN = 4.0
#: rows no longer than this are selected whole (no sample)
SHORT = 2 * SAMPLE


def _nth(x, lo, hi, k):
    """Rearrange ``x[lo:hi + 1]`` (no NaN) so that ``x[k]`` is its value of rank ``k - lo``, every value
    before it ``<=`` and every value after it ``>=`` (Hoare's selection, median-of-three pivot)."""
    while hi > lo:
        mid = (lo + hi) // 2
        a, b, c = x[lo], x[mid], x[hi]
        pivot = max(min(a, b), min(max(a, b), c))  # the median of the three
        i, j = lo, hi
        while i <= j:
            while x[i] < pivot:
                i += 1
            while x[j] > pivot:
                j -= 1
            if i <= j:
                x[i], x[j] = x[j], x[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:  # j < k < i: x[k] equals the pivot
            return


def _ranks_of(x, n, ranks, out_row):
    """The values of ``ranks`` (ascending) of ``x[:n]`` (rearranged, no NaN) into ``out_row``."""
    lo = 0
    for k in range(ranks.shape[0]):
        if k > 0 and ranks[k] == ranks[k - 1]:
            out_row[k] = out_row[k - 1]
            continue
        _nth(x, lo, n - 1, ranks[k])
        out_row[k] = x[ranks[k]]
        lo = ranks[k] + 1


def _select(a, ranks, lo_frac, hi_frac, out, nan):
    """The values of the ``ranks`` (ascending, 0-based) of every row of ``a`` (m, n) into ``out`` (m, len(ranks));
    ``nan[i]`` set where row ``i`` holds a NaN (its ``out`` row is then left as it is). ``lo_frac``/``hi_frac``
    bracket each rank as fractions of a row's sorted strided sample; ranks whose brackets overlap share one
    window."""
    m, n = a.shape
    r = ranks.shape[0]
    group = np.empty(r, dtype=np.int64)
    g_lo = np.empty(r, dtype=np.float64)
    g_hi = np.empty(r, dtype=np.float64)
    n_groups = 0
    for k in range(r):
        if n_groups > 0 and lo_frac[k] <= g_hi[n_groups - 1]:
            g_hi[n_groups - 1] = max(g_hi[n_groups - 1], hi_frac[k])
        else:
            g_lo[n_groups] = lo_frac[k]
            g_hi[n_groups] = hi_frac[k]
            n_groups += 1
        group[k] = n_groups - 1
    buf = np.empty((n_groups, n), dtype=np.float64)
    row = np.empty(n, dtype=np.float64)
    below = np.zeros(n_groups, dtype=np.int64)
    count = np.zeros(n_groups, dtype=np.int64)
    lo = np.empty(n_groups, dtype=np.float64)
    hi = np.empty(n_groups, dtype=np.float64)
    step = max(n // SAMPLE, 1)
    n_s = (n + step - 1) // step
    sample = np.empty(n_s, dtype=np.float64)
    # the sample positions bracketing each group, ascending (for the selection in the sample)
    pos = np.empty(2 * n_groups, dtype=np.int64)
    for g in range(n_groups):
        pos[2 * g] = min(max(int(np.floor(g_lo[g] * (n_s - 1))), 0), n_s - 1)
        pos[2 * g + 1] = min(max(int(np.ceil(g_hi[g] * (n_s - 1))), 0), n_s - 1)
    for u in range(1, 2 * n_groups):  # insertion sort (a few values)
        v, w = pos[u], u - 1
        while w >= 0 and pos[w] > v:
            pos[w + 1] = pos[w]
            w -= 1
        pos[w + 1] = v
    pos_val = np.empty(2 * n_groups, dtype=np.float64)
    rel = np.empty(r, dtype=np.int64)
    for i in range(m):
        n_nan = 0
        for j in range(n):
            v = a[i, j]
            row[j] = v
            n_nan += v != v
        nan[i] = n_nan > 0
        if n_nan > 0:
            continue
        if n <= SHORT:
            _ranks_of(row, n, ranks, out[i])
            continue
        for j in range(n_s):
            sample[j] = row[j * step]
        _ranks_of(sample, n_s, pos, pos_val)
        for g in range(n_groups):
            il = int(np.floor(g_lo[g] * (n_s - 1)))
            ih = int(np.ceil(g_hi[g] * (n_s - 1)))
            lo[g] = -np.inf
            hi[g] = np.inf
            for u in range(2 * n_groups):
                if il >= 0 and pos[u] == il:
                    lo[g] = pos_val[u]
                if ih < n_s and pos[u] == ih:
                    hi[g] = pos_val[u]
        for g in range(n_groups):  # branch-free: a value below lo and one above hi are equally likely
            lo_g, hi_g, b, c = lo[g], hi[g], 0, 0
            for j in range(n):
                v = row[j]
                b += v < lo_g
                buf[g, c] = v
                c += (v >= lo_g) & (v <= hi_g)
            below[g], count[g] = b, c
        missed = False
        for k in range(r):
            g = group[k]
            if ranks[k] < below[g] or ranks[k] >= below[g] + count[g]:
                missed = True
        if missed:  # a bracket missed its ranks (rare): select in the whole row, exact either way
            _ranks_of(row, n, ranks, out[i])
            continue
        for g in range(n_groups):
            k0, k1 = -1, -1
            for k in range(r):
                if group[k] == g:
                    if k0 < 0:
                        k0 = k
                    k1 = k
            for k in range(k0, k1 + 1):
                rel[k] = ranks[k] - below[g]
            _ranks_of(buf[g], count[g], rel[k0 : k1 + 1], out[i, k0 : k1 + 1])


#: one specialisation for every layout of the rows (C-contiguous or a strided view)
_SIGNATURE = "void(float64[:, :], int64[:], float64[:], float64[:], float64[:, :], boolean[:])"


@once
def _build():
    jit_in(globals(), ("_nth", "_ranks_of"))  # the helpers the kernel calls, compiled into it
    return jit(_select, _SIGNATURE)


def _kernel():
    """The compiled :func:`_select` (numba, cached; built once, thread-safe), or None without numba."""
    return _build() if available() else None


def _layout(n: int, q):
    """numpy's ``linear`` method for rows of ``n`` values: the virtual indexes, the previous and next ranks
    (numpy's ``-1`` for the last value kept as a positive rank) and the weights."""
    qs = np.true_divide(q, 100)
    v = np.atleast_1d((n - 1) * qs)
    prev = np.floor(v)
    nxt = prev + 1
    above = v >= n - 1
    prev[above] = -1
    nxt[above] = -1
    prev, nxt = prev.astype(np.intp), nxt.astype(np.intp)
    gamma = np.asanyarray(v - prev, dtype=v.dtype)
    return np.where(prev < 0, n - 1, prev), np.where(nxt < 0, n - 1, nxt), gamma


def _lerp(a, b, t):
    """numpy's ``_lerp`` for method ``linear`` (``numpy.lib._function_base_impl``), operation for operation."""
    diff_b_a = b - a
    out = np.add(a, diff_b_a * t)
    np.subtract(b, diff_b_a * (1 - t), out=out, where=t >= 0.5, casting="unsafe", dtype=type(out.dtype))
    return out


def percentile_rows(a, q, *, compiled=None):
    """``np.percentile(a, q, axis=-1)`` (bit for bit, with the module docstring's caveats).

    ``q``: a percentile or a sequence of them, in [0, 100]. The result has
    ``np.percentile``'s shape: ``a.shape[:-1]`` for a scalar ``q``, else
    ``(len(q),) + a.shape[:-1]``. ``compiled``: None (auto:
    :func:`kinsens.mechanisms.compiled.enabled`), True or False (numpy).
    """
    a = np.asarray(a)
    qa = np.asarray(q)
    scalar = qa.ndim == 0
    if (a.dtype != np.float64 or a.ndim == 0 or a.size == 0 or not a.flags.writeable or qa.ndim > 1
            or qa.dtype.kind not in "iuf" or (qa.dtype.kind == "f" and qa.dtype != np.float64)
            or not use_compiled(compiled)):
        # numpy's: other dtypes (numpy divides q by 100 in q's own dtype), q of two or more dimensions, read-only
        # rows (the kernel's signature takes writable ones)
        return np.percentile(a, q, axis=-1)
    qs = np.asarray(q, dtype=float).ravel()
    if not ((qs >= 0) & (qs <= 100)).all():
        raise ValueError("Percentiles must be in the range [0, 100]")
    kernel = _kernel()
    n = a.shape[-1]
    prev, nxt, gamma = _layout(n, qs)
    ranks = np.unique(np.concatenate((prev, nxt))).astype(np.int64)
    f = ranks / max(n - 1, 1)
    half = MARGIN * np.sqrt(SAMPLE * f * (1 - f)) / SAMPLE + 3.0 / SAMPLE  # fraction of the sample
    rows = a.reshape(-1, n)
    vals = np.zeros((rows.shape[0], len(ranks)))  # a row with a NaN keeps its zeros (no spurious warning)
    nan = np.zeros(rows.shape[0], dtype=np.bool_)
    kernel(rows, ranks, f - half, f + half, vals, nan)
    where = {int(k): j for j, k in enumerate(ranks)}
    lower = vals[:, [where[int(k)] for k in prev]].T  # (len(q), rows)
    upper = vals[:, [where[int(k)] for k in nxt]].T
    res = _lerp(lower, upper, gamma[:, None])
    res[:, nan] = np.nan
    res = res.reshape((len(qs),) + a.shape[:-1])
    return res[0] if scalar else res
