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
* ``mu_star_conf``, two paths (``compiled=`` of :func:`morris_indices`):

  - the numba kernel (the default for int seeds when
    :func:`kinsens.mechanisms.compiled.enabled`): SALib's arithmetic in SALib's
    order. It derives numpy's ``SeedSequence`` and ``PCG64`` state from the
    seed and draws numpy's ``Generator.integers`` stream itself (checked
    against numpy once per process, else the numpy path is taken), gathers
    each resample's ``|ee|`` and sums them in the order of numpy's pairwise
    summation (``np.average``), then takes the standard deviation of the
    resampled means as ``np.std(ddof=1)`` does (pairwise sum / ``R``, squared
    deviations, pairwise sum / ``(R - 1)``, square root). Every operation is
    an IEEE double addition, multiplication, division or square root in the
    same order, without fast-math or fused multiply-add (each correctly
    rounded), so the result is bit-for-bit SALib's: asserted on the tested
    machine, and on another CPU it depends only on numpy keeping this
    summation order. The tests elsewhere require ``1e-12`` of ``mu_star``: a
    numpy with another summation order would move the last bits (``~T eps``
    relative, ``~1e-14``).
  - the numpy path (``compiled=False``, ``KINSENS_NO_NUMBA``, a stateful
    seed): the resampled means ``mean(|ee[idx_b]|)`` are
    ``sum_t c_bt |ee_t| / T`` with ``c_bt`` the number of times trajectory
    ``t`` occurs in resample ``b``: one matrix product per input for a block
    of outputs, instead of SALib's gather and pairwise sum of
    ``num_resamples x T`` values per input and output. Rounding differs in the
    last bits (relative ``~1e-15`` of ``mu_star``; the tests require
    ``1e-12``).

Non-finite outputs: a trajectory with a non-finite output has ``NaN`` effects
for every input (SALib's ``0 * inf``), so ``mu``, ``mu_star``, ``sigma`` are
``NaN``, and ``mu_star_conf`` is ``NaN`` as soon as one resample contains the
trajectory, as in SALib. A constant output has all four statistics 0, as in
SALib.

Batch invariance
----------------
The elementary effects and their statistics are element-wise operations and
numpy reductions over a fixed axis. The kernel computes each output's
half-widths from its own effects and its seed's draws alone; the numpy path
issues its bootstrap products on blocks of exactly :data:`_BLOCK` outputs (the
last one zero-padded) with single-threaded BLAS. So an output's result is
bit-for-bit the same alone or in a batch of any size or leading shape, and in
a worker or in the parent (for either path).

Cost
----
Per distinct seed: the ``D * num_resamples * T`` bootstrap draws (the same
number SALib makes per *output*). The kernel then gathers and sums
``num_resamples x T`` values per input and output (what SALib does, without
its temporary arrays). The numpy path takes the draws for an int seed from the
raw PCG64 stream (:func:`_pcg64_integers_raw`: numpy's own algorithm, checked
against ``Generator.integers`` once per process, falling back to it on any
mismatch or on a rejection), counts them and issues one small product per
block and input. Per output: the elementary effects (one gather) and numpy
reductions. So the speed-up over one SALib call per output grows with the
number of outputs that share a seed: with a seed per pose and 3 outputs per
pose (the flagship) the draws dominate.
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
# compiled bootstrap (numba): numpy's SeedSequence and PCG64 stream, SALib's gather, numpy's summation order
# --------------------------------------------------------------------------- #
# The helpers below are plain functions until _jitted() replaces them, in this module, by their numba
# dispatchers (and _umulhi by an LLVM intrinsic): numba resolves a kernel's globals when it compiles it.
# No helper is recursive (numba's cache does not reload recursive functions reliably).
_M32 = np.uint64(0xFFFFFFFF)
_U0, _U1, _U2, _U3, _U4, _U5, _U6, _U7, _U8 = (np.uint64(v) for v in range(9))
_S16, _S32, _S58, _S63, _S64 = (np.uint64(v) for v in (16, 32, 58, 63, 64))
_TWO32 = np.uint64(2**32)
#: numpy's SeedSequence constants (``INIT_A``, ``MULT_A``, ``INIT_B``, ``MULT_B``, ``MIX_MULT_L``, ``MIX_MULT_R``)
_SS_INIT_A, _SS_MULT_A, _SS_INIT_B, _SS_MULT_B, _SS_MIX_L, _SS_MIX_R = (
    np.uint64(v) for v in (0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED, 0xCA01F9DD, 0x4973F715))
#: PCG64's 128-bit LCG multiplier (``PCG_DEFAULT_MULTIPLIER_128``): its high and low 64-bit words
_MUL_HI, _MUL_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
#: numpy's pairwise summation: blocks of at most this many values, summed with 8 accumulators
_PW_BLOCK = 128


def _ss_hashmix(value, h):
    """SeedSequence's ``hashmix`` on 32-bit values held in uint64: ``(value, new hash constant)``."""
    value ^= h
    h = (h * _SS_MULT_A) & _M32
    value = (value * h) & _M32
    return value ^ (value >> _S16), h


def _ss_mix(x, y):
    """SeedSequence's ``mix``."""
    r = (_SS_MIX_L * x - _SS_MIX_R * y) & _M32
    return r ^ (r >> _S16)


def _ss_pcg64_words(ent, n_ent, pool):
    """``SeedSequence(entropy).generate_state(4, uint64)``, ``entropy`` the 32-bit words ``ent[:n_ent]``.

    ``pool`` is a scratch array of 4 uint64. The words of an int are its
    little-endian 32-bit digits (one word, 0, for 0), as numpy's
    ``_int_to_uint32_array``.
    """
    h = _SS_INIT_A
    for i in range(4):
        pool[i], h = _ss_hashmix(ent[i] if i < n_ent else _U0, h)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                v, h = _ss_hashmix(pool[i_src], h)
                pool[i_dst] = _ss_mix(pool[i_dst], v)
    for i_src in range(4, n_ent):
        for i_dst in range(4):
            v, h = _ss_hashmix(ent[i_src], h)
            pool[i_dst] = _ss_mix(pool[i_dst], v)
    h = _SS_INIT_B
    w = _U0
    w0 = w1 = w2 = _U0
    for i in range(8):  # 8 32-bit words, cycling over the pool; uint64 k = words 2k (low) and 2k + 1 (high)
        d = pool[i % 4] ^ h
        h = (h * _SS_MULT_B) & _M32
        d = (d * h) & _M32
        d ^= d >> _S16
        if i % 2 == 0:
            w = d
        else:
            w |= d << _S32
            if i == 1:
                w0 = w
            elif i == 3:
                w1 = w
            elif i == 5:
                w2 = w
    return w0, w1, w2, w


def _umulhi(a, b):
    """The high 64-bit word of the 128-bit product of two uint64 (an LLVM ``i128`` multiply once compiled)."""
    return np.uint64((int(a) * int(b)) >> 64)


def _umulhi_intrinsic():
    """:func:`_umulhi` as a numba intrinsic: ``zext`` both to ``i128``, multiply, shift, truncate."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def umulhi(typingctx, a, b):
        if a != types.uint64 or b != types.uint64:
            return None

        def codegen(context, builder, signature, args):
            i128 = ir.IntType(128)
            p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
            return builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), ir.IntType(64))

        return types.uint64(types.uint64, types.uint64), codegen

    return umulhi


def _pcg_step(hi, lo, ihi, ilo):
    """One step of PCG64's LCG, ``state * MUL + inc`` modulo ``2**128``, on 64-bit words."""
    mulhi = _umulhi(lo, _MUL_LO)
    nlo = lo * _MUL_LO + ilo
    carry = _U1 if nlo < ilo else _U0
    return mulhi + lo * _MUL_HI + hi * _MUL_LO + ihi + carry, nlo


def _pcg_seed(ent, n_ent, pool):
    """numpy's ``PCG64(entropy)``: ``(hi, lo, inc_hi, inc_lo)`` (``pcg64_set_seed``, ``pcg_setseq_128_srandom_r``)."""
    w0, w1, w2, w3 = _ss_pcg64_words(ent, n_ent, pool)  # initstate = (w0, w1), initseq = (w2, w3), high first
    ihi, ilo = (w2 << _U1) | (w3 >> _S63), (w3 << _U1) | _U1
    hi, lo = _pcg_step(_U0, _U0, ihi, ilo)
    lo2 = lo + w1
    hi, lo = _pcg_step(hi + w0 + (_U1 if lo2 < w1 else _U0), lo2, ihi, ilo)
    return hi, lo, ihi, ilo


def _pcg_fill(hi, lo, ihi, ilo, buf, have, Tu, thr, out):
    """``out[:] = rng.integers(T, size=out.size)`` from PCG64's state: the new ``(hi, lo, buf, have)``.

    numpy's ``buffered_bounded_lemire_uint32`` on PCG64's ``next_uint32``:
    the 32-bit values are the low, then the high half of each 64-bit output
    (a half left over, ``have``, is kept in ``buf`` for the next call, as the
    bit generator keeps it between calls), and value ``x`` gives the draw
    ``(x * T) >> 32`` unless ``(x * T) mod 2**32 < (2**32 - T) mod T``
    (``thr``; then it is skipped).
    """
    n = np.uint64(out.size)
    i = _U0  # unsigned: no negative-index wraparound on the stores
    if have and n:
        m = buf * Tu
        if (m & _M32) >= thr:
            out[i] = m >> _S32
            i = _U1
        have = _U0
    while i < n:
        hi, lo = _pcg_step(hi, lo, ihi, ilo)
        v = hi ^ lo  # XSL-RR output of the new state
        r = hi >> _S58
        v = (v >> r) | (v << ((_S64 - r) & _S63))
        m = (v & _M32) * Tu
        if (m & _M32) >= thr:
            out[i] = m >> _S32
            i += _U1
        if i == n:
            buf, have = v >> _S32, _U1
            break
        m = (v >> _S32) * Tu
        if (m & _M32) >= thr:
            out[i] = m >> _S32
            i += _U1
    return hi, lo, buf, have


def _pairwise_block(v, i0, n):
    """numpy's pairwise sum of ``v[i0:i0 + n]`` for ``n <= 128`` (one block of ``DOUBLE_pairwise_sum``)."""
    if n < 8:
        s = -0.0
        for i in range(i0, i0 + n):
            s += v[i]
        return s
    r0, r1, r2, r3 = v[i0], v[i0 + 1], v[i0 + 2], v[i0 + 3]
    r4, r5, r6, r7 = v[i0 + 4], v[i0 + 5], v[i0 + 6], v[i0 + 7]
    i, end = i0 + 8, i0 + n - n % 8
    while i < end:
        r0 += v[i]
        r1 += v[i + 1]
        r2 += v[i + 2]
        r3 += v[i + 3]
        r4 += v[i + 4]
        r5 += v[i + 5]
        r6 += v[i + 6]
        r7 += v[i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < i0 + n:
        s += v[i]
        i += 1
    return s


def _pairwise_sum(v, i0, n):
    """numpy's pairwise sum of ``v[i0:i0 + n]`` (``DOUBLE_pairwise_sum``): the same additions in the same order.

    numpy recurses, ``pw(a[:n2]) + pw(a[n2:])`` with ``n2 = n // 2 - (n // 2) % 8``
    down to blocks of at most 128 values; here the same tree is walked with an
    explicit stack.
    """
    if n <= _PW_BLOCK:
        return _pairwise_block(v, i0, n)
    lo = np.empty(64, dtype=np.int64)  # frames: first value, count, children pushed (1) or not (0)
    cnt = np.empty(64, dtype=np.int64)
    state = np.empty(64, dtype=np.int64)
    part = np.empty(64)  # the sums of the evaluated subtrees, left to right
    top, nv = 0, 0
    lo[0], cnt[0], state[0] = i0, n, 0
    while top >= 0:
        m = cnt[top]
        if m <= _PW_BLOCK:
            part[nv] = _pairwise_block(v, lo[top], m)
            nv += 1
            top -= 1
        elif state[top] == 0:  # push the right half, then the left one (evaluated first)
            state[top] = 1
            n2 = m // 2
            n2 -= n2 % 8
            lo[top + 1], cnt[top + 1], state[top + 1] = lo[top] + n2, m - n2, 0
            lo[top + 2], cnt[top + 2], state[top + 2] = lo[top], n2, 0
            top += 2
        else:  # both halves evaluated: left + right
            part[nv - 2] = part[nv - 2] + part[nv - 1]
            nv -= 1
            top -= 1
    return part[0]


def _draws_kernel(ent, n_ent, T, out):
    """``out[s] = default_rng(entropy_s).integers(T, size=out.shape[1])`` (the self-check of the stream)."""
    Tu = np.uint64(T)
    thr = (_TWO32 - Tu) % Tu
    pool = np.empty(4, dtype=np.uint64)
    for s in range(ent.shape[0]):
        hi, lo, ihi, ilo = _pcg_seed(ent[s], n_ent[s], pool)
        _pcg_fill(hi, lo, ihi, ilo, _U0, _U0, Tu, thr, out[s])


def _conf_kernel(a, ent, n_ent, order, starts, R, z, out):
    """SALib's half-widths ``out[o, j]`` from the absolute effects ``a`` ``(n, D, T)``, seed by seed.

    Seed ``s`` (its int's 32-bit words ``ent[s, :n_ent[s]]``) serves the
    outputs ``order[starts[s]:starts[s + 1]]``. For each input ``j`` in turn
    the ``R x T`` trajectories of the resamples are drawn as SALib's
    ``rng.integers(T, size=(R, T))``; per output, each resample's values are
    gathered and summed in numpy's pairwise order and divided by ``T``
    (``np.average``), and the ``R`` means give ``z * std(ddof=1)`` in numpy's
    order (pairwise sum / R, squared deviations, pairwise sum / (R - 1),
    square root). Non-finite effects propagate as in SALib.
    """
    _, D, T = a.shape
    Tu = np.uint64(T)
    T8 = np.uint64(T - T % 8)
    thr = (_TWO32 - Tu) % Tu
    idx = np.empty(R * T, dtype=np.uint64)
    vals = np.empty(T)
    means = np.empty(R)
    dev = np.empty(R)
    pool = np.empty(4, dtype=np.uint64)
    for s in range(ent.shape[0]):
        g0 = starts[s]
        k = starts[s + 1] - g0
        if k == 0:
            continue
        hi, lo, ihi, ilo = _pcg_seed(ent[s], n_ent[s], pool)
        buf = have = _U0
        for j in range(D):
            hi, lo, buf, have = _pcg_fill(hi, lo, ihi, ilo, buf, have, Tu, thr, idx)  # SALib's draws for input j
            for m in range(k):
                o = order[g0 + m]
                v = a[o, j]
                for b in range(R):
                    p = np.uint64(b) * Tu  # unsigned positions: no negative-index wraparound in the loop
                    if T < 8:
                        acc = -0.0
                        for t in range(T):
                            acc += v[idx[p + np.uint64(t)]]
                    elif T <= _PW_BLOCK:  # numpy's pairwise block on the gathered values, not forming them
                        r0, r1, r2, r3 = v[idx[p]], v[idx[p + _U1]], v[idx[p + _U2]], v[idx[p + _U3]]
                        r4, r5, r6, r7 = v[idx[p + _U4]], v[idx[p + _U5]], v[idx[p + _U6]], v[idx[p + _U7]]
                        q, stop = p + _U8, p + T8
                        while q < stop:
                            r0 += v[idx[q]]
                            r1 += v[idx[q + _U1]]
                            r2 += v[idx[q + _U2]]
                            r3 += v[idx[q + _U3]]
                            r4 += v[idx[q + _U4]]
                            r5 += v[idx[q + _U5]]
                            r6 += v[idx[q + _U6]]
                            r7 += v[idx[q + _U7]]
                            q += _U8
                        acc = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
                        while q < p + Tu:
                            acc += v[idx[q]]
                            q += _U1
                    else:
                        for t in range(T):
                            vals[t] = v[idx[p + np.uint64(t)]]
                        acc = _pairwise_sum(vals, 0, T)
                    means[b] = acc / T
                mean = (_pairwise_block(means, 0, R) if R <= _PW_BLOCK else _pairwise_sum(means, 0, R)) / R
                for b in range(R):
                    d = means[b] - mean
                    dev[b] = d * d
                ss = _pairwise_block(dev, 0, R) if R <= _PW_BLOCK else _pairwise_sum(dev, 0, R)
                out[o, j] = z * np.sqrt(ss / (R - 1))


_HELPERS = ("_ss_hashmix", "_ss_mix", "_ss_pcg64_words", "_pcg_step", "_pcg_seed", "_pcg_fill", "_pairwise_block",
            "_pairwise_sum")


def _entropy_words(seeds):
    """``(ent, n_ent)``: the little-endian 32-bit words of each non-negative int seed (``[0]`` for 0)."""
    words = []
    for s in seeds:
        s, w = int(s), []
        while s:
            w.append(s & 0xFFFFFFFF)
            s >>= 32
        words.append(w or [0])
    ent = np.zeros((len(words), max(map(len, words), default=1)), dtype=np.uint64)
    for i, w in enumerate(words):
        ent[i, :len(w)] = w
    return ent, np.array([len(w) for w in words], dtype=np.int64)


@functools.lru_cache(maxsize=1)
def _jitted():
    """The numba dispatchers ``(draws, conf)`` of :func:`_draws_kernel` and :func:`_conf_kernel` (compiled on first use)."""
    from kinsens.mechanisms.compiled import jit, jit_in

    g = globals()
    if not hasattr(g["_umulhi"], "_defn"):
        g["_umulhi"] = _umulhi_intrinsic()
    jit_in(g, _HELPERS)
    return jit(_draws_kernel), jit(_conf_kernel)


@functools.lru_cache(maxsize=1)
def _compiled():
    """The compiled ``_conf_kernel``, or ``None`` if numba is missing or its draws are not numpy's (checked once).

    The check: half-widths of random values for seeds of one to four 32-bit
    words against ``default_rng(seed).integers`` and numpy's mean and std (an
    odd number of draws per input, so the spare half carries over); a changed
    numpy stream moves them by far more than the ``1e-12`` allowed. One kernel
    is loaded (~25 ms in a process where numba is loaded).
    """
    from kinsens.mechanisms.compiled import available

    if sys.byteorder != "little" or not available():
        return None
    _, kernel = _jitted()
    seeds, D, T, R = (0, 2**32 - 1, 2**64 - 1, 2**100 + 7), 2, 7, 5
    a = np.random.default_rng(0).random((len(seeds), D, T))
    ent, n_ent = _entropy_words(seeds)
    got = np.empty((len(seeds), D))
    kernel(a, ent, n_ent, np.arange(len(seeds)), np.arange(len(seeds) + 1), R, 1.0, got)
    ref = np.empty_like(got)
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        for j in range(D):
            ref[i, j] = np.average(a[i, j][rng.integers(T, size=(R, T))], axis=1).std(ddof=1)
    if not np.allclose(got, ref, rtol=1e-12, atol=0):  # pragma: no cover - a numpy whose stream changed
        return None
    return kernel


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


def _use_kernel(compiled, seeds, T):
    """The compiled bootstrap kernel if it is to be used for these seeds, else ``None``."""
    from kinsens.mechanisms.compiled import use_compiled

    if not use_compiled(compiled) or T >= 2**31:
        return None
    if not all(isinstance(s, Integral) and not isinstance(s, bool) for s in seeds):
        return None  # a stateful seed: numpy draws its indices once
    return _compiled()


# --------------------------------------------------------------------------- #
# public
# --------------------------------------------------------------------------- #
def morris_indices(X, Y, num_levels=4, num_resamples=100, conf_level=0.95, seed=None,
                   compiled=None) -> MorrisEstimate:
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
    compiled : bool or None, default None
        The bootstrap of ``mu_star_conf`` for int seeds in the numba kernel
        (``True``), in numpy (``False``) or in the kernel when
        :func:`kinsens.mechanisms.compiled.enabled` (``None``). Stateful seeds
        (``None``, a generator) always take the numpy path. Both paths draw
        SALib's resamples; see the module docstring for their precision.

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
    kernel = _use_kernel(compiled, seeds, n_rows // (D + 1))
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
        if kernel is not None:
            ent, n_ent = _entropy_words(seeds)
            order = np.argsort(inverse, kind="stable")
            starts = np.searchsorted(inverse[order], np.arange(len(seeds) + 1))
            kernel(np.ascontiguousarray(a.transpose(0, 2, 1)), ent, n_ent, order, starts, num_resamples, z, conf)
        else:
            with single_thread_blas():
                conf = _mu_star_conf(a, seeds, inverse, num_resamples, z)

    shape = lead + (D,)
    return MorrisEstimate(mu=mu.reshape(shape), mu_star=mu_star.reshape(shape), sigma=sigma.reshape(shape),
                          mu_star_conf=conf.reshape(shape), num_levels=num_levels, num_resamples=num_resamples,
                          conf_level=conf_level)
