"""Tolerance allocation: the cheapest tolerances that meet the spec (docs/allocation.md).

The problem, per source ``j`` with half-width ``t_j`` in its file unit (mm or
deg)::

    minimise   Σ_j (a_j + b_j / t_j)                       (reciprocal cost)
    subject to the target at every workspace pose, lo_j ≤ t_j ≤ hi_j

Target ``yield``: at every pose at least a share ``y`` of the machines meet
``spec_mm`` (their position error norm is at most the spec); target ``p95``:
the P95 of the error norm is at most ``spec_mm`` at every pose.

1. **Linearised model.** The error of a machine at pose ``p`` is ``J_p δP``
   with independent source errors of standard deviation ``σ_j = c_j t_j``
   (``c_j`` from the distribution: 1/√3 uniform, 1/k normal, ...), so its
   covariance is ``C_p = J_p diag(σ²) J_pᵀ`` and ``tr C_p = Σ_j A_pj t_j²``
   with ``A_pj = Σ_k J_pkj² c_j²``. The level-``y`` quantile of ``‖J_p δP‖``
   is approximated as ``z_p √tr C_p``, where ``z_p`` treats the error as
   normal and ``‖e‖²`` as a scaled χ² with the same mean and variance
   (Patnaik's approximation; exact for one direction and for an isotropic
   error). With ``z_p`` held at the current tolerances, the constraint
   ``z_p² Σ_j A_pj t_j² ≤ L²`` is linear in ``t_j²`` and the cost convex in
   ``t_j²``: one convex problem, solved by ``scipy.optimize.minimize``
   (SLSQP). With one pose and no active bound its solution is the closed form
   ``t_j ∝ (b_j / A_j)^{1/3}``.
2. **Exact model.** The allocated tolerances are verified by Monte-Carlo
   through the exact kinematics (:func:`kinsens.indices.design.exact_position_norm`),
   on machines drawn once from the study seed and scaled to each set of
   tolerances (every distribution is a scale family, so scaling is exact).
3. **Iteration.** The linear limit ``L`` starts at ``spec_mm`` and is rescaled
   by ``(1 - BAND/2) spec / q`` where ``q`` is the exact level-``y`` quantile
   (the largest over the poses), until the verification holds with ``q``
   within ``BAND`` below the spec, or ``max_iterations``. The cheapest
   verified set is the result; if none holds the output says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from kinsens.compare.capability import clopper_pearson
from kinsens.compare.worst import worst_index
from kinsens.indices.design import exact_position_norm

__all__ = ["COST_MODELS", "TARGETS", "BAND", "AllocationSettings", "Verification", "AllocationResult",
           "norm_quantile_factor", "linear_allocation", "verify", "allocate"]

COST_MODELS = ("reciprocal",)
TARGETS = ("yield", "p95")
#: the iteration stops when the verification holds and the exact quantile is within this share below the spec
BAND = 0.01
#: poses per exact evaluation (bounded memory)
CHUNK_POSES = 16


def norm_quantile_factor(C: np.ndarray, level: float) -> np.ndarray:
    """``z`` with ``quantile_level(‖e‖) ≈ z √tr C`` for ``e ~ N(0, C)``, per leading index.

    ``‖e‖² = Σ λ_i χ²_1`` (``λ`` the eigenvalues of ``C``) is approximated by
    ``g χ²_h`` with the same mean and variance: ``h = (Σλ)² / Σλ²``, so
    ``z = √(χ²_h⁻¹(level) / h)``. Exact when the non-zero eigenvalues are equal.
    """
    from scipy.stats import chi2

    lam = np.clip(np.linalg.eigvalsh(np.asarray(C, dtype=float)), 0.0, None)
    s1, s2 = lam.sum(axis=-1), (lam * lam).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(s2 > 0, s1 * s1 / np.where(s2 > 0, s2, 1.0), 1.0)
    return np.sqrt(chi2.ppf(level, h) / h)


def linear_allocation(A, R, b, lo, hi, t_start=None) -> tuple[np.ndarray, str]:
    """Minimise ``Σ b_j / t_j`` subject to ``Σ_j A_pj t_j² ≤ R_p`` (every row ``p``) and ``lo ≤ t ≤ hi``.

    Parameters
    ----------
    A : ndarray (n_rows, n) >= 0
    R : ndarray (n_rows,) > 0
    b : ndarray (n,) > 0
    lo, hi : ndarray (n,), 0 < lo <= hi
    t_start : ndarray (n,), optional
        The variable scale (default ``√(lo hi)``).

    Returns
    -------
    t : ndarray (n,)
    status : str
        ``"optimal"``, ``"infeasible"`` (even ``t = lo`` violates a row; ``t = lo``
        is returned) or the optimiser's message.
    """
    from scipy.optimize import minimize

    A, R, b = np.asarray(A, float), np.asarray(R, float), np.asarray(b, float)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = b.size
    if A.ndim != 2 or A.shape[1] != n or R.shape != (A.shape[0],):
        raise ValueError(f"The 'A' parameter of linear_allocation must have shape (n_rows, {n}) and 'R' "
                         f"(n_rows,). Got {A.shape} and {R.shape} instead.")
    if (A < 0).any() or (R <= 0).any() or (b <= 0).any() or (lo <= 0).any() or (hi < lo).any():
        raise ValueError("linear_allocation needs A >= 0, R > 0, b > 0 and 0 < lo <= hi.")
    ref = np.sqrt(lo * hi) if t_start is None else np.asarray(t_start, float)
    M = A * ref ** 2 / R[:, None]  # rows <= 1 in x = (t / ref)²
    t = hi.copy()  # a source that moves no constrained output: as loose as allowed
    free = M.max(axis=0, initial=0.0) > 0
    if not free.any():
        return t, "optimal"
    M, c = M[:, free], b[free] / ref[free]
    xlo, xhi = (lo[free] / ref[free]) ** 2, (hi[free] / ref[free]) ** 2
    if (M @ xlo).max() > 1.0 + 1e-12:
        t[free] = lo[free]
        return t, "infeasible"
    keep = (M @ xhi) > 1.0  # rows that the upper bounds alone cannot violate are never active
    if not keep.any():
        t[free] = hi[free]
        return t, "optimal"
    M = M[keep]
    f0 = float(c.sum())
    x0 = np.clip(np.full(c.size, 1.0 / (M.sum(axis=1).max())), xlo, xhi)
    res = minimize(lambda x: float(c @ x ** -0.5) / f0, x0, jac=lambda x: -0.5 * c * x ** -1.5 / f0,
                   method="SLSQP", bounds=list(zip(xlo, xhi)),
                   constraints=[{"type": "ineq", "fun": lambda x: 1.0 - M @ x, "jac": lambda x: -M}],
                   options={"ftol": 1e-15, "maxiter": 1000})
    x = np.clip(res.x, xlo, xhi)
    over = (M @ x).max()
    if over > 1.0:  # SLSQP's tolerance: scale back onto the feasible side
        x = np.clip(x / over, xlo, xhi)
    t[free] = ref[free] * np.sqrt(x)
    return t, "optimal" if res.success else f"optimiser: {res.message}"


@dataclass(frozen=True)
class AllocationSettings:
    """The validated ``[allocation]`` table in arrays over the mechanism's sources (file units)."""

    spec_mm: float
    target: str = "yield"
    level: float = 0.99  # the yield, or 0.95 for the p95 target
    a: np.ndarray = field(default=None, repr=False)
    b: np.ndarray = field(default=None, repr=False)
    min_factor: np.ndarray = field(default=None, repr=False)
    max_factor: np.ndarray = field(default=None, repr=False)
    mc_samples: int = 4096
    max_iterations: int = 8
    whatif_factor: float = 2.0
    whatif_k: int = 5
    conf_level: float = 0.95


@dataclass(frozen=True)
class Verification:
    """The exact Monte-Carlo evaluation of one set of tolerances at every workspace pose."""

    t: np.ndarray  # file units
    p_meet: np.ndarray  # (P,)
    p95: np.ndarray  # (P,) mm
    q: np.ndarray  # (P,) the target's statistic: level quantile (yield) or P95, mm
    all_meet: float  # share of machines meeting the spec at every pose
    n: int
    met: bool
    worst: int  # kinsens.compare.worst: largest P95 (of these machines)
    binding: int  # the pose of the largest q (where the target is decided; the rescaling uses its q)
    labels: tuple = ()

    @property
    def yield_min(self) -> float:
        """The smallest share of machines meeting the spec over the poses."""
        return float(np.min(self.p_meet))

    def yield_bounds(self, conf: float) -> tuple[float, float]:
        return clopper_pearson(round(self.yield_min * self.n), self.n, conf)


def _level_stat(norm: np.ndarray, spec: float, target: str, level: float) -> np.ndarray:
    """Per pose: the level-``level`` order statistic (yield: p_meet >= level iff it is <= spec) or the P95."""
    if target == "p95":
        return np.nanpercentile(norm, 95, axis=1)
    n = norm.shape[1]
    k = max(1, math.ceil(level * n - 1e-9 * n))  # p_meet >= level  <=>  the k-th smallest norm <= spec
    return np.sort(np.where(np.isnan(norm), np.inf, norm), axis=1)[:, k - 1]


def _norms(mech, model, q, X, n_jobs, backend="loky"):
    """Exact position error norms (n_poses, n), in chunks of poses (in order: the same numbers for any n_jobs)."""
    chunks = [slice(a, min(a + CHUNK_POSES, len(q))) for a in range(0, len(q), CHUNK_POSES)]
    if n_jobs == 1 or len(chunks) == 1:
        parts = [exact_position_norm(mech, model, q[c], X)[0] for c in chunks]
    else:
        from joblib import Parallel, delayed

        parts = Parallel(n_jobs=n_jobs, backend=backend)(
            delayed(exact_position_norm)(mech, model, q[c], X) for c in chunks)
        parts = [p[0] for p in parts]
    return np.concatenate(parts, axis=0)


def verify(mech, model, q, labels, X0, t0, t, settings: AllocationSettings, n_jobs: int = 1,
           backend: str = "loky") -> Verification:
    """Evaluate the tolerances ``t`` (file units) on the exact model with the machines ``X0`` drawn at ``t0``."""
    t, t0 = np.asarray(t, float), np.asarray(t0, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(t0 > 0, t / np.where(t0 > 0, t0, 1.0), 0.0)
    norm = _norms(mech, model, q, X0 * f, n_jobs, backend)
    meets = norm <= settings.spec_mm  # NaN (cannot assemble) never meets
    p_meet = meets.mean(axis=1)
    p95 = np.nanpercentile(norm, 95, axis=1)
    stat = _level_stat(norm, settings.spec_mm, settings.target, settings.level)
    met = bool(np.all(p_meet >= settings.level - 1e-12)) if settings.target == "yield" \
        else bool(np.all(stat <= settings.spec_mm))
    binding = int(np.lexsort((np.asarray([str(x) for x in labels]), p_meet, -stat))[0])
    return Verification(t.copy(), p_meet, p95, stat, float(meets.all(axis=0).mean()), norm.shape[1], met,
                        worst_index(p95, p_meet, labels), binding, tuple(str(x) for x in labels))


@dataclass
class AllocationResult:
    """Frames of the allocation: ``allocation``, ``allocation_whatif``, ``allocation_iterations``."""

    model: str
    status: str
    initial: Verification
    allocated: Verification
    cost_before: float
    cost_after: float
    frames: dict


def _cost(t, a, b, active) -> np.ndarray:
    out = np.zeros(t.size)
    out[active] = a[active] + b[active] / t[active]
    return out


def _contribution(J, sigma, pose) -> np.ndarray:
    """Linearised variance share of every source at ``pose``: Σ_k J²σ² / Σ_kj J²σ²."""
    part = (J[pose] ** 2 * sigma ** 2).sum(axis=0)
    tot = part.sum()
    return part / tot if tot > 0 else np.zeros_like(part)


def allocate(mech, model, q, labels, J, tolerances, settings: AllocationSettings, seed, n_jobs: int = 1,
             backend: str = "loky") -> AllocationResult:
    """The cheapest tolerances meeting the target, verified on the exact model (see the module docstring).

    Parameters
    ----------
    J : ndarray (n_poses, n_outputs, n_sources)
        Jacobian of ``model`` at the poses ``q`` (every output; the position rows are used).
    tolerances : ToleranceSet
        The initial tolerances (their distributions are kept).
    seed : SeedSequence, Generator or int
        The machines of every verification (drawn once).
    n_jobs, backend : joblib settings of the exact evaluations (chunks of poses; the same numbers for any).
    """
    from kinsens.seeds import as_generator

    s = settings
    conv = np.array([tl.to_internal for tl in tolerances.items])  # file unit -> internal
    t0_int = tolerances.t
    active = t0_int > 0
    t0 = t0_int / conv
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(active, tolerances.std / np.where(active, t0_int, 1.0), 0.0)  # σ / t
    Jp = np.asarray(J, float)[:, mech.group_rows()[0][1], :]
    A = (Jp ** 2).sum(axis=1) * (c * conv) ** 2  # (P, n): tr C_p = A_p · t²  (t in file units)
    lo, hi = t0 * s.min_factor, t0 * s.max_factor
    X0 = tolerances.sample(s.mc_samples, as_generator(seed))

    def check(t):
        return verify(mech, model, q, labels, X0, t0, t, s, n_jobs, backend)

    def factors(t):  # z_p at the tolerances t
        sig = c * conv * t
        C = np.einsum("pkj,pmj->pkm", Jp * sig, Jp * sig)
        return norm_quantile_factor(C, s.level)

    init = check(t0)
    act = np.flatnonzero(active)
    cost0 = float(_cost(t0, s.a, s.b, active).sum())
    limit, t, rows, best = s.spec_mm, t0.copy(), [], None
    status = "not met"
    for it in range(1, s.max_iterations + 1):
        z = factors(t)
        R = (limit / np.where(z > 0, z, 1.0)) ** 2
        sub, lin_status = linear_allocation(A[:, act], R, s.b[act], lo[act], hi[act], t_start=t0[act])
        t = t0.copy()
        t[act] = sub
        v = check(t)
        cost = float(_cost(t, s.a, s.b, active).sum())
        lo_y, hi_y = v.yield_bounds(s.conf_level)
        rows.append({"model": model, "iteration": it, "linear_limit_mm": limit, "cost": cost,
                     "yield": v.yield_min, "yield_lo": lo_y, "yield_hi": hi_y, "yield_all_poses": v.all_meet,
                     "p95_max_mm": float(np.nanmax(v.p95)), "target_stat_mm": float(v.q[v.binding]),
                     "met": v.met, "linear_status": lin_status})
        if v.met and (best is None or cost < best[1]):
            best = (v, cost)
        if lin_status == "infeasible" and not v.met:
            status = "not met: even the lower tolerance bounds miss the linearised target"
            break
        if v.met and v.q[v.binding] >= (1.0 - BAND) * s.spec_mm:
            break
        if not np.isfinite(v.q[v.binding]):
            status = "not met: too many machines cannot assemble (their error is undefined)"
            break
        if v.q[v.binding] <= 0:  # no error at all: nothing to rescale
            break
        limit *= (1.0 - BAND / 2) * s.spec_mm / float(v.q[v.binding])
    if best is not None:
        final, cost1 = best
        status = "met" if final.q[final.binding] >= (1.0 - BAND) * s.spec_mm else \
            "met (cheapest verified set; the iteration ended before the band)"
        if np.allclose(final.t[act], hi[act]):
            status = "met at the upper bounds (max_factor)"
    else:
        final, cost1 = v, cost
        if status == "not met":
            status = f"not met after {s.max_iterations} iterations"
    frames = {
        "allocation": _allocation_frame(model, tolerances, t0, final.t, lo, hi, s, active, Jp, c * conv, init,
                                        final),
        "allocation_whatif": _whatif(model, tolerances.names, check, init, final, t0, lo, hi, active, Jp,
                                     c * conv, s),
        "allocation_iterations": pd.DataFrame(rows),
    }
    return AllocationResult(model, status, init, final, cost0, cost1, frames)


def _allocation_frame(model, tolerances, t0, t1, lo, hi, s, active, Jp, cs, init, final) -> pd.DataFrame:
    cb, ca = _cost(t0, s.a, s.b, active), _cost(t1, s.a, s.b, active)
    before, after = _contribution(Jp, cs * t0, init.worst), _contribution(Jp, cs * t1, final.worst)
    rel = 1e-6
    bound = np.where(~active, "fixed", np.where(t1 <= lo * (1 + rel), "lower",
                                                np.where(t1 >= hi * (1 - rel), "upper", "free")))
    return pd.DataFrame({
        "model": model, "source": list(tolerances.names), "group": [tl.group for tl in tolerances.items],
        "unit": [tl.unit for tl in tolerances.items], "tolerance_before": t0, "tolerance_after": t1,
        "factor": np.where(active, t1 / np.where(active, t0, 1.0), np.nan), "bound": bound,
        "a": np.where(active, s.a, np.nan), "b": np.where(active, s.b, np.nan),
        "cost_before": cb, "cost_after": ca, "cost_share_before": cb / cb.sum(), "cost_share_after": ca / ca.sum(),
        "contribution_before": before, "contribution_after": after,
        "worst_pose_before": init.labels[init.worst], "worst_pose_after": final.labels[final.worst]})


def _whatif(model, names, check, init, final, t0, lo, hi, active, Jp, cs, s) -> pd.DataFrame:
    """Scenarios on the same machines: initial, the top-k contributors tightened, uniform scaling, allocated."""
    rows = []

    def row(scenario, k, srcs, factor, v):
        lo_y, hi_y = v.yield_bounds(s.conf_level)
        cost = float(_cost(v.t, s.a, s.b, active).sum())
        rows.append({"model": model, "scenario": scenario, "k": k, "sources": srcs, "factor": factor,
                     "cost": cost, "yield": v.yield_min, "yield_lo": lo_y, "yield_hi": hi_y,
                     "yield_all_poses": v.all_meet, "p95_max_mm": float(np.nanmax(v.p95)), "met": v.met})

    row("initial", 0, "", 1.0, init)
    contrib = _contribution(Jp, cs * t0, init.worst)
    order = sorted(np.flatnonzero(active), key=lambda j: (-contrib[j], names[j]))
    for k in range(1, min(s.whatif_k, len(order)) + 1):
        t = t0.copy()
        t[order[:k]] /= s.whatif_factor
        row("top_k", k, " ".join(names[j] for j in order[:k]), 1.0 / s.whatif_factor, check(t))
    # the cheapest uniform scaling of the initial tolerances that meets the target (same update rule)
    f_lo = float(np.max(lo[active] / t0[active]))
    f_hi = float(np.min(hi[active] / t0[active]))
    f, v, best = 1.0, init, None
    for _ in range(s.max_iterations + 1):
        if v.met and (best is None or f > best[0]):
            best = (f, v)
        if v.met and v.q[v.binding] >= (1.0 - BAND) * s.spec_mm:
            break
        nf = min(max(f * (1.0 - BAND / 2) * s.spec_mm / float(v.q[v.binding]), f_lo), f_hi) \
            if np.isfinite(v.q[v.binding]) and v.q[v.binding] > 0 else f
        if nf == f:
            break
        f, v = nf, check(t0 * nf)
    f, v = best if best is not None else (f, v)
    row("uniform", 0, "all", f, v)
    row("allocated", 0, "", np.nan, final)
    return pd.DataFrame(rows)

