"""PAR2: the planar two-degree-of-freedom parallel manipulator of the paper (§3).

Conventions (paper eq. 25, docs/theory.md §3): planar in the x-z plane, z pointing
*down* (positive depth below the base), lengths in mm, angles in rad. For chain
``i`` the platform point is::

    OC = D_i h_i + La_i u_i + Lb_i v_i + d_i g_i                      (eq. 25)

with ``h1=(1,0)``, ``h2=(-1,0)``, ``u1=(cos φ11, -sin φ11)``,
``u2=(-cos φ12, -sin φ12)``, ``v1=(-cos φ21, -sin φ21)``,
``v2=(cos φ22, -sin φ22)``, ``g1=(-1,0)``, ``g2=(1,0)``. Chain 1 is the right
chain (motor at ``x = +D1``), chain 2 its mirror image.

Error sources, in eq. 31 order: ``La1, Lb1, D1, d1, phi11, phi21, La2, Lb2,
D2, d2, phi12, phi22``.

What each source perturbs:

* ``La_i, Lb_i, D_i, d_i`` — a length error of the proximal arm, distal arm,
  base half-width and platform half-width; the same in both models.
* ``phi1i`` (actuated) — chain-sum: the angle of the proximal arm of chain
  ``i`` in the open chain; closed-loop: the encoder zero offset of motor ``i``
  (the arm sits at commanded + offset).
* ``phi2i`` (passive) — chain-sum: the angle of the distal arm of chain ``i``
  in the open chain (paper eq. 26); closed-loop: the zero offset of a passive
  joint, which no sensor reads and no actuator holds. The closure of the
  perturbed machine determines the passive angles, so this source cannot move
  the platform: its closed-loop column is identically zero. The paper's two
  vital angular errors are of this kind — the closed-loop model says plainly
  that they do not exist on the physical machine.

Joint limits (eq. 32): ``19π/12 <= φ1i <= 2π`` and an elbow interior angle in
``[π/6, 11π/12]``. The inverse kinematics picks, per chain, the circle
intersection with the smaller joint-limit violation (the knee-outward branch
throughout the reference workspace); the closed-loop forward kinematics picks
the assembly mode continuous with the nominal pose.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from kinsens._validation import check_positive

from .base import ErrorSource, Mechanism, SingularPoseError, UnreachableError, check_model, per_sample, register
from .compiled import par2_chain_sum, par2_chain_sum_samples, par2_closed_loop, par2_closed_loop_samples, use_compiled

__all__ = ["PAR2"]

TWO_PI = 2.0 * np.pi
PHI1_MIN, PHI1_MAX = 19.0 * np.pi / 12.0, TWO_PI
ELBOW_MIN, ELBOW_MAX = np.pi / 6.0, 11.0 * np.pi / 12.0
#: elements per block of the closed-loop forward kinematics
_BLOCK = 2**14

_SOURCES = []
for _i in (1, 2):
    _SOURCES += [
        ErrorSource(f"La{_i}", "linear", f"length of proximal arm P{_i}A{_i}", "arm length"),
        ErrorSource(f"Lb{_i}", "linear", f"length of distal arm A{_i}B{_i}", "arm length"),
        ErrorSource(f"D{_i}", "linear", f"distance O-P{_i} on the base", "base half-width"),
        ErrorSource(f"d{_i}", "linear", f"distance B{_i}-C on the platform", "platform half-width"),
        ErrorSource(
            f"phi1{_i}", "angular", f"actuated joint angle φ1{_i} (motor {_i})", "encoder zero offset of motor"
        ),
        ErrorSource(
            f"phi2{_i}",
            "angular",
            f"passive joint angle φ2{_i} (elbow {_i})",
            "passive-joint zero offset: no effect (closure output), zero column",
        ),
    ]

# column indices, eq. 31 order
_LA, _LB, _D, _d, _P1, _P2 = range(6)


def _wrap_phi1(phi):
    """Wrap actuated angles into (19π/12 - π, 19π/12 + π] so limits are an interval."""
    lo = PHI1_MIN - np.pi
    return lo + np.mod(phi - lo, TWO_PI)


def _elbow(phi1, phi2):
    """Interior elbow angle, in [0, π]: the angle between A->P and A->B."""
    a = np.mod(phi1 + phi2, TWO_PI)
    return np.where(a > np.pi, TWO_PI - a, a)


@register
class PAR2(Mechanism):
    """The PAR2 parallel kinematic manipulator (planar, x-z, z down).

    Parameters
    ----------
    La, Lb, D, d : float, optional
        Nominal geometry of both chains, mm. The defaults are the inferred
        reference geometry of docs/theory.md §3 (the paper publishes none).
    La1, La2, Lb1, Lb2, D1, D2, d1, d2 : float, optional
        Per-chain values, mm; each overrides the shared value.
    """

    name: ClassVar[str] = "par2"
    outputs: ClassVar[tuple[str, ...]] = ("x", "z")
    geometry_inferred: ClassVar[bool] = True
    geometry_note: ClassVar[str] = ("The paper publishes no dimensions; this geometry is inferred from its "
                                    "verification figures (docs/theory.md §3).")
    task_space: ClassVar[bool] = True

    @classmethod
    def examples(cls) -> list["PAR2"]:
        """The reference geometry (used by the registry contract tests and ``kinsens list``)."""
        return [cls()]

    def __init__(self, *, La=400.0, Lb=600.0, D=150.0, d=25.0, La1=None, La2=None,
                 Lb1=None, Lb2=None, D1=None, D2=None, d1=None, d2=None):
        vals = {}
        for base, shared, per in (("La", La, (La1, La2)), ("Lb", Lb, (Lb1, Lb2)),
                                  ("D", D, (D1, D2)), ("d", d, (d1, d2))):
            for i, v in zip((1, 2), per):
                key = f"{base}{i}"
                vals[key] = check_positive(shared if v is None else v, key, "PAR2")
        self._g = vals
        # per-chain nominal parameter vectors (La, Lb, D, d)
        self._chain = np.array([[vals[f"{b}{i}"] for b in ("La", "Lb", "D", "d")] for i in (1, 2)])

    # ------------------------------------------------------------------ meta
    @property
    def sources(self):
        return tuple(_SOURCES)

    @property
    def joint_names(self):
        return ("phi11", "phi21", "phi12", "phi22")

    def geometry(self):
        return dict(self._g)

    # ------------------------------------------------------------ kinematics
    @staticmethod
    def _unit_vectors(phi11, phi21, phi12, phi22):
        c, s = np.cos, np.sin
        u = ((c(phi11), -s(phi11)), (-c(phi12), -s(phi12)))
        v = ((-c(phi21), -s(phi21)), (c(phi22), -s(phi22)))
        return u, v

    def _chain_position(self, i, La, Lb, D, d, phi1, phi2):
        """Eq. 25 for chain i (0 or 1): the open-chain position of C, (x, z)."""
        c, s = np.cos, np.sin
        if i == 0:
            x = D + La * c(phi1) - Lb * c(phi2) - d
        else:
            x = -D - La * c(phi1) + Lb * c(phi2) + d
        z = -La * s(phi1) - Lb * s(phi2)
        return x, z

    def forward(self, q):
        q = self._check_q(q)
        La, Lb, D, d = self._chain[0]
        x, z = self._chain_position(0, La, Lb, D, d, q[:, 0], q[:, 1])
        return np.stack([x, z], axis=-1)

    def example_poses(self) -> np.ndarray:
        """Six generic poses in the reference workspace (|x| <= 150 mm, 500 <= z <= 620 mm)."""
        rng = np.random.default_rng(11)
        return self.inverse(np.column_stack([rng.uniform(-150, 150, 6), rng.uniform(500, 620, 6)]))

    def inverse(self, points, *, check_limits: bool = False):
        """Joint angles ``(φ11, φ21, φ12, φ22)`` for points ``(x, z)``, mm.

        Parameters
        ----------
        points : array_like, shape (n_poses, 2)
            Platform positions, mm.
        check_limits : bool
            Raise :class:`UnreachableError` for a pose that violates the joint
            limits instead of only reporting it via :meth:`limit_violations`.

        Returns
        -------
        q : ndarray, shape (n_poses, 4)
            rad; ``φ1i`` wrapped into ``(7π/12, 31π/12]`` (so that the limit
            ``[19π/12, 2π]`` is an interval), ``φ2i`` into ``[0, 2π)``.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"The 'points' parameter of PAR2.inverse must have shape (n, 2). Got {pts.shape} instead.")
        x, z = pts[:, 0], pts[:, 1]
        q = np.empty((len(pts), 4))
        for i, sgn in ((0, 1.0), (1, -1.0)):
            La, Lb, D, d = self._chain[i]
            Px = sgn * D
            Bx, Bz = x + sgn * d, z  # B_i = C - d_i g_i
            rx, rz = Bx - Px, Bz
            L = np.hypot(rx, rz)
            bad = (L > La + Lb) | (L < abs(La - Lb)) | (L == 0)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise UnreachableError(
                    f"Point (x={x[k]:g} mm, z={z[k]:g} mm) is unreachable by chain {i + 1} of "
                    f"{self.describe()}: |P{i + 1}B{i + 1}| = {L[k]:.3f} mm is outside "
                    f"[{abs(La - Lb):g}, {La + Lb:g}] mm."
                )
            a = (La**2 - Lb**2 + L**2) / (2 * L)
            h = np.sqrt(np.maximum(La**2 - a**2, 0.0))
            best = None
            for branch in (1.0, -1.0):
                Ax = Px + a * rx / L - branch * h * rz / L
                Az = a * rz / L + branch * h * rx / L
                ux, uz = (Ax - Px) / La, Az / La
                vx, vz = (Bx - Ax) / Lb, (Bz - Az) / Lb
                if i == 0:
                    phi1 = np.arctan2(-uz, ux)
                    phi2 = np.arctan2(-vz, -vx)
                else:
                    phi1 = np.arctan2(-uz, -ux)
                    phi2 = np.arctan2(-vz, vx)
                phi1 = _wrap_phi1(phi1)
                phi2 = np.mod(phi2, TWO_PI)
                viol = self._violation(phi1, phi2)
                if best is None:
                    best = (phi1, phi2, viol)
                else:
                    take = viol < best[2]
                    best = (np.where(take, phi1, best[0]), np.where(take, phi2, best[1]),
                            np.minimum(viol, best[2]))
            q[:, 2 * i] = best[0]
            q[:, 2 * i + 1] = best[1]
        if check_limits:
            for k, msg in enumerate(self.limit_violations(q)):
                if msg:
                    raise UnreachableError(
                        f"Point (x={x[k]:g} mm, z={z[k]:g} mm) violates the joint limits of "
                        f"{self.describe()}: {msg}."
                    )
        return q

    @staticmethod
    def _violation(phi1, phi2):
        """Total joint-limit violation, rad (0 inside the limits)."""
        el = _elbow(phi1, phi2)
        return (np.maximum(PHI1_MIN - phi1, 0) + np.maximum(phi1 - PHI1_MAX, 0)
                + np.maximum(ELBOW_MIN - el, 0) + np.maximum(el - ELBOW_MAX, 0))

    def limit_violations(self, q):
        """For each pose, '' or a description of the joint limits it violates."""
        q = self._check_q(q)
        out = []
        for row in q:
            msgs = []
            for i in (0, 1):
                p1, p2 = row[2 * i], row[2 * i + 1]
                if not PHI1_MIN - 1e-12 <= p1 <= PHI1_MAX + 1e-12:
                    over = np.degrees(p1 - PHI1_MAX if p1 > PHI1_MAX else PHI1_MIN - p1)
                    msgs.append(f"phi1{i + 1} = {np.degrees(p1):.2f} deg is {over:.2f} deg outside [285, 360] deg")
                el = float(_elbow(p1, p2))
                if not ELBOW_MIN - 1e-12 <= el <= ELBOW_MAX + 1e-12:
                    msgs.append(f"elbow {i + 1} interior angle {np.degrees(el):.2f} deg outside [30, 165] deg")
            out.append("; ".join(msgs))
        return out

    # ----------------------------------------------------- perturbed machines
    def _perturbed_chain(self, i, q, dp):
        """Perturbed parameters of chain i, each broadcast to (n_poses, n_samples)."""
        off = 6 * i
        La, Lb, D, d = self._chain[i]
        col = lambda j: dp[None, :, off + j]  # noqa: E731
        return (La + col(_LA), Lb + col(_LB), D + col(_D), d + col(_d),
                q[:, 2 * i, None] + col(_P1), q[:, 2 * i + 1, None] + col(_P2))

    def perturbed_position(self, model, q, dp):
        check_model(model, "PAR2.perturbed_position")
        q, dp = self._check_q(q), self._check_dp(dp)
        if model == "chain-sum":
            return self._chain_sum_position(q, dp)
        return self._closed_loop_position(q, dp)

    def kept_floats(self, model: str) -> int:
        """Per sample row: closed loop the offsets' cos/sin and ten perturbed lengths (:func:`par2_closed_loop_samples`),
        chain sum the offsets' cos/sin and four lengths, each of both chains (:func:`par2_chain_sum_samples`)."""
        return {"closed-loop": 14, "chain-sum": 16}[check_model(model, self.name)]

    def _chain_sum_position(self, q, dp, compiled=None):
        """Paper model, exact per chain: C0 + Σ_i [C_i(p + δp_i) - C_i(p)].

        ``compiled``: use the numba kernel (:func:`kinsens.mechanisms.compiled.par2_chain_sum`, the same
        operations per element but cos/sin of (commanded + offset) by angle addition); None = when
        :func:`kinsens.mechanisms.compiled.enabled`.
        """
        if use_compiled(compiled):
            def samples():
                par = [[c + dp[:, 6 * i + j] for i, c in enumerate(col)] for j, col in
                       enumerate(zip(*self._chain))]  # La, Lb, D, d: (2, n) each
                return par2_chain_sum_samples(dp[:, [_P1, 6 + _P1]].T, dp[:, [_P2, 6 + _P2]].T, *par)

            nom = [self._chain_position(i, *self._chain[i], q[:, 2 * i], q[:, 2 * i + 1]) for i in (0, 1)]
            out = par2_chain_sum(q, per_sample(dp, ("par2 chain-sum", self._chain.tobytes()), samples),
                                 [nom[0][0], nom[1][0]], [nom[0][1], nom[1][1]], self.forward(q))
            return out, np.ones(out.shape[1:], dtype=bool)
        x = np.zeros((q.shape[0], dp.shape[0]))
        z = np.zeros_like(x)
        for i in (0, 1):
            La, Lb, D, d, phi1, phi2 = self._perturbed_chain(i, q, dp)
            xi, zi = self._chain_position(i, La, Lb, D, d, phi1, phi2)
            x0, z0 = self._chain_position(i, *self._chain[i], q[:, 2 * i, None], q[:, 2 * i + 1, None])
            x += xi - x0
            z += zi - z0
        c0 = self.forward(q)
        x += c0[:, 0, None]
        z += c0[:, 1, None]
        return np.stack([x, z]), np.ones(x.shape, dtype=bool)

    def _closed_loop_position(self, q, dp, block: int = _BLOCK, compiled=None):
        """Exact forward kinematics of the perturbed closed loop (circle intersection).

        Motors at commanded angle + encoder offset; C lies on the circle of
        centre ``K_i = P_i + La_i u_i + d_i g_i`` and radius ``Lb_i`` of each
        chain, on the side of ``K1 -> K2`` where the nominal pose has it.

        The work runs in cache-sized blocks of about ``block`` elements (a
        pose slice × a sample slice): the same floating-point operations in
        the same order per element, so the result does not depend on
        ``block``, but the ~20 temporaries stay in cache (about 2× faster than
        whole-array numpy at a study's shapes).

        ``compiled``: use the numba kernel
        (:func:`kinsens.mechanisms.compiled.par2_closed_loop`, the same
        operations per element; only its sin/cos may differ in the last bit);
        None = when :func:`kinsens.mechanisms.compiled.enabled`.
        """
        side = self._nominal_side(q)
        if use_compiled(compiled):
            samples = per_sample(dp, ("par2 closed-loop", self._chain.tobytes()),
                                 lambda: par2_closed_loop_samples(*self._closed_loop_samples(dp)))
            return par2_closed_loop(q[:, 0], q[:, 2], samples, side)
        c, s = np.cos, np.sin
        e11, e12, D1, La1, d1, nLa1, nD2, La2, d2, nLa2, Lbd, Lb1sq = self._closed_loop_samples(dp)
        P, n = q.shape[0], dp.shape[0]
        out = np.empty((2, P, n))
        ok = np.empty((P, n), dtype=bool)
        cb = min(n, block)
        rb = max(1, block // cb)
        for c0 in range(0, n, cb):
            cs = slice(c0, min(n, c0 + cb))
            for p0 in range(0, P, rb):
                ps = slice(p0, min(P, p0 + rb))
                p11 = q[ps, 0, None] + e11[cs]
                p12 = q[ps, 2, None] + e12[cs]
                k1x = D1[cs] + La1[cs] * c(p11)
                k1x -= d1[cs]
                k1z = nLa1[cs] * s(p11)
                k2x = nD2[cs] - La2[cs] * c(p12)
                k2x += d2[cs]
                k2z = nLa2[cs] * s(p12)
                ex = k2x - k1x
                ez = k2z - k1z
                L2 = ex * ex
                L2 += ez * ez
                L = np.sqrt(L2)
                a = Lbd[cs] + L2
                a /= 2.0 * L
                h2 = Lb1sq[cs] - a * a
                okb = np.greater_equal(h2, 0.0, out=ok[ps, cs])
                h = np.full(h2.shape, np.nan)
                np.sqrt(h2, out=h, where=okb)
                h *= side[ps, None]
                x = a * ex
                x -= h * ez
                x /= L
                np.add(k1x, x, out=out[0, ps, cs])
                z = a * ez
                z += h * ex
                z /= L
                np.add(k1z, z, out=out[1, ps, cs])
        return out, ok

    def _closed_loop_samples(self, dp):
        """The per-sample parameters (n,) of the closed loop, as in _perturbed_chain: the offsets of φ11 and φ12,
        then D1, La1, d1, -La1, -D2, La2, d2, -La2, Lb1² - Lb2² and Lb1²."""
        (La1n, Lb1n, D1n, d1n), (La2n, Lb2n, D2n, d2n) = self._chain
        La1, Lb1, D1, d1 = La1n + dp[:, 0], Lb1n + dp[:, 1], D1n + dp[:, 2], d1n + dp[:, 3]
        La2, Lb2, D2, d2 = La2n + dp[:, 6], Lb2n + dp[:, 7], D2n + dp[:, 8], d2n + dp[:, 9]
        Lb1sq = Lb1 * Lb1
        return dp[:, 4], dp[:, 10], D1, La1, d1, -La1, -D2, La2, d2, -La2, Lb1sq - Lb2 * Lb2, Lb1sq

    def _nominal_side(self, q):
        """+1/-1: the sign of cross(K2-K1, C-K1) at the nominal pose."""
        c, s = np.cos, np.sin
        (La1, _, D1, d1), (La2, _, D2, d2) = self._chain
        k1x, k1z = D1 + La1 * c(q[:, 0]) - d1, -La1 * s(q[:, 0])
        k2x, k2z = -D2 - La2 * c(q[:, 2]) + d2, -La2 * s(q[:, 2])
        C = self.forward(q)
        cross = (k2x - k1x) * (C[:, 1] - k1z) - (k2z - k1z) * (C[:, 0] - k1x)
        return np.where(cross >= 0, 1.0, -1.0)

    # ------------------------------------------------------------- Jacobians
    def jacobian(self, model, q):
        """Error Jacobian ``δC = J δP``, shape (n_poses, 2, 12).

        ``"chain-sum"`` is eq. 26/29 with the unit vectors of eq. 25 and
        ``E_1i, E_2i`` of eq. 27-28 (i.e. ``E u = du/dφ``). The transcription of
        eq. 30 has sign slips (second row, chain-2 angular columns); this
        follows eq. 25/26, checked against central differences.

        ``"closed-loop"`` is the implicit-function linearisation of the closure
        ``|C - K_i| = Lb_i``: ``v_i · δC = v_i · δK_i + δLb_i`` (``C - K_i = Lb_i v_i``),
        solved for ``δC``; singular where the distal arms are parallel.
        """
        check_model(model, "PAR2.jacobian")
        q = self._check_q(q)
        n = q.shape[0]
        (u1, u2), (v1, v2) = self._unit_vectors(*q.T)
        u = [np.stack(u1, -1), np.stack(u2, -1)]
        v = [np.stack(v1, -1), np.stack(v2, -1)]
        h = [np.array([1.0, 0.0]), np.array([-1.0, 0.0])]
        g = [-h[0], -h[1]]
        # du/dφ and dv/dφ: (x, z) -> E applied, eq. 27-28
        # E11 u1 = (u1z, -u1x); E12 u2 = (-u2z, u2x); E21 v1 = (-v1z, v1x); E22 v2 = (v2z, -v2x)
        du = [np.stack([u1[1], -u1[0]], -1), np.stack([-u2[1], u2[0]], -1)]
        dv = [np.stack([-v1[1], v1[0]], -1), np.stack([v2[1], -v2[0]], -1)]
        J = np.zeros((n, 2, 12))
        for i in (0, 1):
            La, Lb, _, _ = self._chain[i]
            o = 6 * i
            cols = {
                _LA: u[i], _LB: v[i], _D: np.broadcast_to(h[i], (n, 2)), _d: np.broadcast_to(g[i], (n, 2)),
                _P1: La * du[i], _P2: Lb * dv[i],
            }
            if model == "chain-sum":
                for j, col in cols.items():
                    J[:, :, o + j] = col
        if model == "chain-sum":
            return J
        # closed loop: M δC = r,  M = [v1; v2],  r_i = v_i·δK_i + δLb_i
        M = np.stack([v[0], v[1]], axis=1)  # (n, 2, 2)
        R = np.zeros((n, 2, 12))
        for i in (0, 1):
            La = self._chain[i][0]
            o = 6 * i
            dK = {_LA: u[i], _D: np.broadcast_to(h[i], (n, 2)), _d: np.broadcast_to(g[i], (n, 2)),
                  _P1: La * du[i]}
            for j, col in dK.items():
                R[:, i, o + j] = np.einsum("nk,nk->n", v[i], col)
            R[:, i, o + _LB] = 1.0
        det = np.linalg.det(M)
        if np.any(np.abs(det) < 1e-12):
            k = int(np.flatnonzero(np.abs(det) < 1e-12)[0])
            raise SingularPoseError(
                f"The closed-loop Jacobian of {self.describe()} is singular at pose {k} "
                f"(distal arms parallel)."
            )
        return np.linalg.solve(M, R)
