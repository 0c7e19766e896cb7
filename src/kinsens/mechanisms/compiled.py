"""Compiled (numba) kernels of the exact forward kinematics: PAR2's circle intersection and chain sum, and the
hexapod's closure.

Each kernel is a per-element loop that does, element by element, the same
floating-point operations in the same order as the numpy path it replaces
(:meth:`kinsens.mechanisms.par2.PAR2._closed_loop_position` and ``_chain_sum_position``, and
:func:`kinsens.mechanisms.closure.solve_closure` with the hexapod's problem),
so that the results are equal to the numpy path except where a library
routine differs:

* **PAR2** — only ``sin``/``cos`` (libm's here, numpy's own SIMD routines
  there; both within 1 ulp, not always the same ulp). ``sqrt`` and the four
  operations are correctly rounded in both; ``fastmath`` is off, so no
  reassociation or fused multiply-add.
* **hexapod** — also ``sin``/``cos``/``arccos``/``arctan2``, the order of the
  three- and six-term dot products (numpy's ``einsum``), and the 6×6 solve
  and determinant of the damped-Newton stage (an LU with partial pivoting
  written here, LAPACK's there). Newton converges to the same root, so the
  results differ by rounding, and the outcome flags are the same unless a
  residual or a check lands within rounding of its threshold.

The tolerances are stated and tested in ``tests/test_compiled.py``.

Use
---
:func:`enabled` says whether the compiled kernels are used: numba importable
and the environment variable ``KINSENS_NO_NUMBA`` unset (or ``0``/empty).
The numpy paths stay and are used otherwise; the mechanisms take
``compiled=None`` (auto), ``True`` or ``False`` on their kernel methods.

Compilation and cache: the kernels compile on first use (a few seconds) and
are cached by numba next to this file (``__pycache__``), or in numba's
user-wide cache directory where that is read-only; where no cache location
is writable at all they compile uncached in every process (see
:func:`jit`). Worker processes load the cached machine code.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
import threading
from functools import cache, wraps

import numpy as np

__all__ = ["available", "enabled", "expected", "numpy_paths", "hexapod_closure", "jit", "par2_chain_sum",
           "par2_chain_sum_samples", "par2_closed_loop", "par2_closed_loop_samples", "use_compiled"]


@cache
def available() -> bool:
    """Whether numba can be imported."""
    try:
        import numba  # noqa: F401
    except Exception:  # ImportError, or a numba that refuses this numpy
        return False
    return True


_NUMPY_ONLY = contextvars.ContextVar("kinsens_numpy_only", default=False)


def enabled() -> bool:
    """Whether the compiled kernels are used: numba available, ``KINSENS_NO_NUMBA`` not set, and not inside
    :func:`numpy_paths`."""
    if _NUMPY_ONLY.get():
        return False
    return _not_refused() and available()


def _not_refused() -> bool:
    """``KINSENS_NO_NUMBA`` unset (or ``0``/``false``/``no``/empty)."""
    return os.environ.get("KINSENS_NO_NUMBA", "").strip().lower() in ("", "0", "false", "no")


def expected() -> bool:
    """What :func:`enabled` says outside :func:`numpy_paths`, without importing numba (~0.6 s): whether
    numba is installed and ``KINSENS_NO_NUMBA`` unset (for the memory estimate)."""
    import importlib.util

    return _not_refused() and importlib.util.find_spec("numba") is not None


@contextlib.contextmanager
def numpy_paths():
    """Within this context (this thread), ``compiled=None`` selects the numpy paths.

    For work too small to repay loading numba into a process: importing numba
    and loading a cached kernel cost ~0.8 s per process, the numpy path of
    PAR2 evaluates ~1e7 machines per second. The pipeline runs the precision
    design (a few 10^5 evaluations, always in the parent process) this way, so
    a parent whose Monte-Carlo runs in workers never loads numba.
    """
    token = _NUMPY_ONLY.set(True)
    try:
        yield
    finally:
        _NUMPY_ONLY.reset(token)


def use_compiled(compiled) -> bool:
    """Resolve a kernel method's ``compiled`` argument (None = :func:`enabled`)."""
    if compiled is None:
        return enabled()
    if compiled and not available():
        raise RuntimeError("compiled=True needs numba, which cannot be imported here (pip install numba).")
    return bool(compiled)


#: numba options of every kernel: no fast-math (no reassociation, no fused multiply-add), IEEE division and
#: sqrt (inf/NaN as numpy, no ZeroDivisionError), no GIL held
_OPTIONS = {"fastmath": False, "error_model": "numpy", "nogil": True}


def jit(fn, signature=None):
    """``numba.njit(cache=True, fastmath=False)``, falling back to an uncached ``njit``.

    ``signature`` (a numba signature string, optional) compiles one specialisation now instead of one per
    argument layout on first use (``float64[:, :]`` takes C-contiguous and strided writable arrays alike; a
    read-only array is another type).

    numba raises at decoration time when no cache location is writable (the
    package directory read-only and no user-wide cache directory): the
    kernel then compiles in every process instead of failing.
    """
    import numba

    args = () if signature is None else (signature,)
    try:
        return numba.njit(*args, cache=True, **_OPTIONS)(fn)
    except RuntimeError:
        return numba.njit(*args, cache=False, **_OPTIONS)(fn)


_BUILD_LOCK = threading.RLock()


def once(builder):
    """``functools.cache`` for a zero-argument kernel builder, but built once under a lock: two threads that need
    a kernel at the same moment (the threading backend, a dask worker's threads) compile or load it once, and a
    builder that raised is run again on the next call (``.cache_clear()`` forgets the kernel)."""
    built = []

    @wraps(builder)
    def get():
        if not built:
            with _BUILD_LOCK:
                if not built:
                    built.append(builder())
        return built[0]

    get.cache_clear = built.clear
    return get


def jit_in(namespace: dict, names) -> None:
    """Compile the helper functions ``names`` of a module's ``namespace`` in place, where a kernel's compilation
    finds them; a helper already compiled is left as it is (numba refuses to compile a dispatcher again)."""
    for name in names:
        if not hasattr(namespace[name], "py_func"):
            namespace[name] = jit(namespace[name])


# --------------------------------------------------------------------------- #
# PAR2: circle intersection of the perturbed closed loop
# --------------------------------------------------------------------------- #
def _par2_kernel(cq1, sq1, cq2, sq2, ce1, se1, ce2, se2, D1, La1, d1, nLa1, nD2, La2, d2, nLa2, Lbd, Lb1sq, side,
                 out, ok):
    P = cq1.shape[0]
    n = ce1.shape[0]
    for p in range(P):
        sp = side[p]
        for j in range(n):
            # cos/sin of (commanded + offset) by the angle-addition formulas: no trigonometry per element
            c11 = cq1[p] * ce1[j] - sq1[p] * se1[j]
            s11 = sq1[p] * ce1[j] + cq1[p] * se1[j]
            c12 = cq2[p] * ce2[j] - sq2[p] * se2[j]
            s12 = sq2[p] * ce2[j] + cq2[p] * se2[j]
            k1x = (D1[j] + La1[j] * c11) - d1[j]
            k1z = nLa1[j] * s11
            k2x = (nD2[j] - La2[j] * c12) + d2[j]
            k2z = nLa2[j] * s12
            ex = k2x - k1x
            ez = k2z - k1z
            L2 = ex * ex + ez * ez
            L = math.sqrt(L2)
            a = (Lbd[j] + L2) / (2.0 * L)
            h2 = Lb1sq[j] - a * a
            good = h2 >= 0.0
            ok[p, j] = good
            h = math.sqrt(h2) * sp  # NaN where h2 < 0 (IEEE: error_model="numpy")
            out[0, p, j] = k1x + (a * ex - h * ez) / L
            out[1, p, j] = k1z + (a * ez + h * ex) / L


@once
def _par2():
    return jit(_par2_kernel)


def par2_closed_loop_samples(e1, e2, D1, La1, d1, nLa1, nD2, La2, d2, nLa2, Lbd, Lb1sq) -> tuple:
    """The per-sample inputs of :func:`par2_closed_loop` (arguments as prepared by ``PAR2._closed_loop_samples``):
    cos/sin of the encoder offsets and contiguous float64 copies of the per-sample geometry (n,)."""
    return _offset_trig_and(e1, e2, (D1, La1, d1, nLa1, nD2, La2, d2, nLa2, Lbd, Lb1sq))


def _offset_trig_and(e1, e2, rest) -> tuple:
    """cos e1, sin e1, cos e2, sin e2 of the contiguous offsets, then contiguous float64 copies of ``rest``: the
    per-sample inputs of both PAR2 kernels."""
    e1, e2 = (np.ascontiguousarray(a, dtype=float) for a in (e1, e2))
    return (np.cos(e1), np.sin(e1), np.cos(e2), np.sin(e2), *(np.ascontiguousarray(a, dtype=float) for a in rest))


def par2_closed_loop(q1, q2, samples, side):
    """The compiled PAR2 closed-loop forward kinematics.

    ``q1, q2`` (P,) the commanded motor angles, ``samples`` the per-sample
    inputs (:func:`par2_closed_loop_samples`: the encoder offsets' cos/sin and
    the perturbed geometry) and ``side`` (P,) the nominal side. The numpy path
    takes ``cos(q + e)``; this kernel takes ``cos q cos e − sin q sin e`` (and
    the sine likewise) from P + n trigonometric evaluations instead of P × n:
    equal to ~1 ulp of the cosine (the rounding of ``q + e`` itself is of that
    size). Returns ``(out (2, P, n), ok (P, n))``.
    """
    P, n = len(q1), len(samples[0])
    out = np.empty((2, P, n))
    ok = np.empty((P, n), dtype=np.bool_)
    cq1, sq1, cq2, sq2 = (f(np.ascontiguousarray(a, dtype=float)) for a in (q1, q2) for f in (np.cos, np.sin))
    with np.errstate(all="ignore"):
        _par2()(cq1, sq1, cq2, sq2, *samples, np.ascontiguousarray(side, dtype=float), out, ok)
    return out, ok


# --------------------------------------------------------------------------- #
# PAR2: the paper's chain-sum model, exact per chain
# --------------------------------------------------------------------------- #
def _par2_sum_kernel(c1, s1, c2, s2, ce1, se1, ce2, se2, La, Lb, D, d, x0, z0, c0x, c0z, out):
    # chains i = 0, 1: arrays (2, P) of cos/sin of the commanded angles, (2, n) of the offsets' and of the
    # perturbed parameters, (2, P) of the nominal chain positions x0, z0; c0 (P,) the nominal forward position
    P = c1.shape[1]
    n = ce1.shape[1]
    for p in range(P):
        for j in range(n):
            x = 0.0
            z = 0.0
            for i in range(2):
                # cos/sin of (commanded + offset) by the angle-addition formulas
                cp1 = c1[i, p] * ce1[i, j] - s1[i, p] * se1[i, j]
                sp1 = s1[i, p] * ce1[i, j] + c1[i, p] * se1[i, j]
                cp2 = c2[i, p] * ce2[i, j] - s2[i, p] * se2[i, j]
                sp2 = s2[i, p] * ce2[i, j] + c2[i, p] * se2[i, j]
                if i == 0:
                    xi = ((D[i, j] + La[i, j] * cp1) - Lb[i, j] * cp2) - d[i, j]
                else:
                    xi = ((-D[i, j] - La[i, j] * cp1) + Lb[i, j] * cp2) + d[i, j]
                zi = -La[i, j] * sp1 - Lb[i, j] * sp2
                x += xi - x0[i, p]
                z += zi - z0[i, p]
            out[0, p, j] = x + c0x[p]
            out[1, p, j] = z + c0z[p]


@once
def _par2_sum():
    return jit(_par2_sum_kernel)


def par2_chain_sum_samples(e1, e2, La, Lb, D, d) -> tuple:
    """The per-sample inputs of :func:`par2_chain_sum`: cos/sin of the offsets ``e1, e2`` (2, n) of φ1i and φ2i and
    contiguous (2, n) float64 copies of the perturbed lengths ``La, Lb, D, d`` per chain."""
    return _offset_trig_and(e1, e2, (La, Lb, D, d))


def par2_chain_sum(q, samples, x0, z0, c0):
    """The compiled PAR2 chain-sum position; arguments as prepared by ``PAR2._chain_sum_position``.

    ``q`` (P, 4) the commanded angles, ``samples`` the per-sample inputs
    (:func:`par2_chain_sum_samples`), ``x0, z0`` (2, P) the nominal chain
    positions and ``c0`` (P, 2) the nominal forward position. The same
    operations per element as the numpy path, except ``cos(q + e)`` taken by
    angle addition (as :func:`par2_closed_loop`). Returns ``out (2, P, n)``.
    """
    P, n = q.shape[0], samples[0].shape[1]
    out = np.empty((2, P, n))
    qa = np.ascontiguousarray(q[:, [0, 2]].T, dtype=float)  # φ1i, (2, P)
    qb = np.ascontiguousarray(q[:, [1, 3]].T, dtype=float)  # φ2i
    rest = [np.ascontiguousarray(a, dtype=float) for a in (x0, z0, c0[:, 0], c0[:, 1])]
    with np.errstate(all="ignore"):
        _par2_sum()(np.cos(qa), np.sin(qa), np.cos(qb), np.sin(qb), *samples, *rest, out)
    return out


# --------------------------------------------------------------------------- #
# hexapod: chord Newton, damped Newton and the checks of solve_closure, per entry
# --------------------------------------------------------------------------- #
def _hx_residual(x, Q, A, L, phi, RQ, jac, Jm):
    """Leg residuals ``|p + Rd Q_k − A_k| − L_k`` (and their twist Jacobian rows when ``jac``)."""
    for k in range(6):
        for i in range(3):
            RQ[k, i] = x[3 + 3 * i] * Q[k, 0] + x[4 + 3 * i] * Q[k, 1] + x[5 + 3 * i] * Q[k, 2]
        r0 = (x[0] + RQ[k, 0]) - A[k, 0]
        r1 = (x[1] + RQ[k, 1]) - A[k, 1]
        r2 = (x[2] + RQ[k, 2]) - A[k, 2]
        nn = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        phi[k] = nn - L[k]
        if jac:
            u0, u1, u2 = r0 / nn, r1 / nn, r2 / nn
            Jm[k, 0] = u0
            Jm[k, 1] = u1
            Jm[k, 2] = u2
            Jm[k, 3] = RQ[k, 1] * u2 - RQ[k, 2] * u1
            Jm[k, 4] = RQ[k, 2] * u0 - RQ[k, 0] * u2
            Jm[k, 5] = RQ[k, 0] * u1 - RQ[k, 1] * u0


def _hx_retract(x, dx, lam, xt, E):
    """``xt = retract(x, lam * dx)``: position + step, ``exp([w]×) Rd``."""
    w0, w1, w2 = lam * dx[3], lam * dx[4], lam * dx[5]
    for i in range(3):
        xt[i] = x[i] + lam * dx[i]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    if t2 < 1e-8:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    bx, by, bz = b * w0, b * w1, b * w2
    E[0, 0] = 1.0 - (by * w1 + bz * w2)
    E[1, 1] = 1.0 - (bx * w0 + bz * w2)
    E[2, 2] = 1.0 - (bx * w0 + by * w1)
    E[0, 1] = bx * w1 - a * w2
    E[1, 0] = bx * w1 + a * w2
    E[0, 2] = bx * w2 + a * w1
    E[2, 0] = bx * w2 - a * w1
    E[1, 2] = by * w2 - a * w0
    E[2, 1] = by * w2 + a * w0
    for i in range(3):
        for k in range(3):
            xt[3 + 3 * i + k] = E[i, 0] * x[3 + k] + E[i, 1] * x[6 + k] + E[i, 2] * x[9 + k]


def _lu_solve(M, b, out, W):
    """``out = M⁻¹ b`` (6×6) by LU with partial pivoting; returns the determinant (0: out is NaN)."""
    m = 6
    for i in range(m):
        for k in range(m):
            W[i, k] = M[i, k]
        out[i] = b[i]
    det = 1.0
    for c in range(m):
        piv = c
        big = abs(W[c, c])
        for i in range(c + 1, m):
            if abs(W[i, c]) > big:
                big = abs(W[i, c])
                piv = i
        if big == 0.0 or big != big:
            for i in range(m):
                out[i] = math.nan
            return 0.0 if big == 0.0 else math.nan
        if piv != c:
            det = -det
            for k in range(m):
                W[c, k], W[piv, k] = W[piv, k], W[c, k]
            out[c], out[piv] = out[piv], out[c]
        det *= W[c, c]
        for i in range(c + 1, m):
            f = W[i, c] / W[c, c]
            for k in range(c + 1, m):
                W[i, k] -= f * W[c, k]
            out[i] -= f * out[c]
    for i in range(m - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, m):
            s -= W[i, k] * out[k]
        out[i] = s / W[i, i]
    return det


def _rnorm(phi):
    """max |phi| (NaN if any is NaN, as numpy's max)."""
    m = 0.0
    for k in range(6):
        a = abs(phi[k])
        if a != a:
            return math.nan
        if a > m:
            m = a
    return m


def _norm2(phi):
    s = 0.0
    for k in range(6):
        s += phi[k] * phi[k]
    return math.sqrt(s)


def _hexapod_kernel(R, Pp, Ab, Ln, dl, o, J0inv, det0, tool, ftol, chord_iter, newton_iter, max_position,
                    max_rotation, det_ratio, check_singular, certify, out, status):
    P = R.shape[0]
    n = Pp.shape[0]
    Q = np.empty((6, 3))
    A = np.empty((6, 3))
    L = np.empty(6)
    x = np.empty(12)
    xt = np.empty(12)
    phi = np.empty(6)
    pt = np.empty(6)
    step = np.empty(6)
    RQ = np.empty((6, 3))
    Jm = np.empty((6, 6))
    Jt = np.empty((6, 6))
    W = np.empty((6, 6))
    E = np.empty((3, 3))
    Rf = np.empty((3, 3))
    for p in range(P):
        for j in range(n):
            for k in range(6):
                for i in range(3):
                    Q[k, i] = R[p, i, 0] * Pp[j, k, 0] + R[p, i, 1] * Pp[j, k, 1] + R[p, i, 2] * Pp[j, k, 2]
                    A[k, i] = Ab[j, k, i]
                L[k] = Ln[p, k] + dl[j, k]
            for i in range(3):
                x[i] = o[p, i]
            for i in range(9):
                x[3 + i] = 1.0 if i % 4 == 0 else 0.0
            # ---- stage 1: chord iterations with the nominal Jacobian
            done = False
            prev = math.inf
            worst = 0.0
            chord_left = False
            for _ in range(chord_iter):
                _hx_residual(x, Q, A, L, phi, RQ, False, Jm)
                r = _rnorm(phi)
                conv = r <= ftol
                ratio = r / prev if prev < math.inf else 0.0
                if ratio != ratio:
                    ratio = math.inf
                if ratio > worst:
                    worst = ratio
                bad = (not conv) and not (r < 0.5 * prev)
                prev = r
                if conv:
                    done = True
                    break
                if bad:
                    chord_left = True
                    break
                for i in range(6):
                    s = 0.0
                    for k in range(6):
                        s += J0inv[p, i, k] * phi[k]
                    step[i] = -s
                _hx_retract(x, step, 1.0, xt, E)
                for i in range(12):
                    x[i] = xt[i]
            certified = done and worst < certify
            # ---- stage 2: damped full Newton for the rest
            if not done:
                _hx_residual(x, Q, A, L, phi, RQ, True, Jm)
                r = _norm2(phi)
                exhausted = True
                for _ in range(newton_iter):
                    if _rnorm(phi) <= ftol:
                        done = True
                        exhausted = False
                        break
                    if not (r == r and abs(r) < math.inf):
                        exhausted = False
                        break
                    _lu_solve(Jm, phi, step, W)
                    for i in range(6):
                        step[i] = -step[i]
                    lam = 1.0
                    accepted = False
                    for _ls in range(12):
                        _hx_retract(x, step, lam, xt, E)
                        _hx_residual(xt, Q, A, L, pt, RQ, True, Jt)
                        rt = _norm2(pt)
                        if rt < r or _rnorm(pt) <= ftol:
                            accepted = True
                            break
                        lam *= 0.5
                    if not accepted:
                        exhausted = False
                        break
                    for i in range(12):
                        x[i] = xt[i]
                    for k in range(6):
                        phi[k] = pt[k]
                        for i in range(6):
                            Jm[k, i] = Jt[k, i]
                    r = rt
                if exhausted and _rnorm(phi) <= ftol:
                    done = True
            # ---- stage 3: checks (codes of closure.STATUS)
            st = 0
            if not done:
                st = 1
            else:
                for i in range(12):
                    if not abs(x[i]) < math.inf:
                        st = 4
                        break
            if st == 0:
                d0, d1, d2 = x[0] - o[p, 0], x[1] - o[p, 1], x[2] - o[p, 2]
                d_pos = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                c = min(max(0.5 * (x[3] + x[7] + x[11] - 1.0), -1.0), 1.0)
                d_rot = math.acos(c)
                if not (d_pos <= max_position and d_rot <= max_rotation):
                    st = 2
            if st == 0 and check_singular and not certified:
                _hx_residual(x, Q, A, L, pt, RQ, True, Jt)
                for k in range(6):
                    step[k] = 0.0
                det = _lu_solve(Jt, step, xt, W)
                if not (det / det0[p] >= det_ratio):
                    st = 3
            status[p, j] = st
            if st != 0:
                for i in range(6):
                    out[i, p, j] = math.nan
                continue
            # ---- outputs: tool point of R_delta R_nom, and the rotation vector of R_delta
            for i in range(3):
                for k in range(3):
                    Rf[i, k] = x[3 + 3 * i] * R[p, 0, k] + x[4 + 3 * i] * R[p, 1, k] + x[5 + 3 * i] * R[p, 2, k]
            for i in range(3):
                out[i, p, j] = x[i] + (Rf[i, 0] * tool[0] + Rf[i, 1] * tool[1] + Rf[i, 2] * tool[2])
            v0 = 0.5 * (x[10] - x[8])
            v1 = 0.5 * (x[5] - x[9])
            v2 = 0.5 * (x[6] - x[4])
            s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            c = 0.5 * (x[3] + x[7] + x[11] - 1.0)
            t = math.atan2(s, c)
            f = 1.0 + t * t / 6.0 if s < 1e-6 else t / s
            out[3, p, j] = v0 * f
            out[4, p, j] = v1 * f
            out[5, p, j] = v2 * f


@once
def _hexapod():
    # the helpers are compiled first and bound in this module's globals, where the kernel's compilation finds them
    jit_in(globals(), ("_hx_residual", "_hx_retract", "_lu_solve", "_rnorm", "_norm2"))
    return jit(_hexapod_kernel)


def hexapod_closure(R, Pp, Ab, Ln, dl, o, J0inv, det0, tool, *, ftol=1e-11, chord_iter=12, newton_iter=40,
                    max_position=np.inf, max_rotation=np.inf, det_ratio=1e-6, check_singular=True, certify=0.05):
    """The compiled hexapod forward kinematics of ``GoughStewart.perturbed_position``.

    Parameters as prepared there: nominal rotations ``R`` (P, 3, 3), perturbed
    platform and base joints ``Pp``, ``Ab`` (n, 6, 3), commanded legs ``Ln``
    (P, 6), leg offsets ``dl`` (n, 6), nominal platform origins ``o`` (P, 3),
    the inverse and determinant of the nominal closure Jacobian (P, 6, 6),
    (P,), the tool offset (3,); solver settings as :func:`~kinsens.mechanisms.closure.solve_closure`.

    Returns ``(out (6, P, n), status (P, n) int8)``: tool point (mm) and
    rotation vector (rad), NaN where ``status != 0``.
    """
    R, Pp, Ab, Ln, dl, o, J0inv, det0, tool = (np.ascontiguousarray(a, dtype=float)
                                                for a in (R, Pp, Ab, Ln, dl, o, J0inv, det0, tool))
    P, n = R.shape[0], Pp.shape[0]
    out = np.empty((6, P, n))
    status = np.empty((P, n), dtype=np.int8)
    _hexapod()(R, Pp, Ab, Ln, dl, o, J0inv, det0, tool, float(ftol), int(chord_iter), int(newton_iter),
               float(max_position), float(max_rotation), float(det_ratio), bool(check_singular), float(certify),
               out, status)
    return out, status
