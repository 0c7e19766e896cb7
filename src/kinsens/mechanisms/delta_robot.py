"""Delta: Clavel's three-leg translational parallel robot (outputs x, y, z).

Frames and conventions
----------------------
::

            base (z up), motor axes tangent to the circle of radius rb
      ───────M_i──────────────────────────────────
              \\  arm, length La, angle θ_i below the horizontal
               E_i (elbow)
               ║║  forearm parallelogram, rods of length Lb
               ║║
            ───P_i───  platform joint, rp from the platform point T
                 T (tool point, the output)

The base frame has its origin at the centre of the motor circle, ``z`` up;
the platform hangs below (``z < 0``). Leg ``i`` sits at angular position
``α_i`` (nominal 0°, 120°, 240°) with the radial unit vector
``e_i = (cos α_i, sin α_i, 0)``; its motor axis is tangent to the circle of
radius ``rb`` at ``rb e_i``. The arm turns about that axis: ``θ_i = 0`` is
horizontal and pointing outwards, positive downwards, so the elbow is

    E_i = (rb_i + La_i cos θ_i) e_i − La_i sin θ_i ẑ.

The platform point ``T`` carries leg ``i``'s joint at ``T + rp_i ê_i``
(``ê_i`` the *nominal* radial direction, fixed to the platform), at distance
``Lb_i`` from ``E_i``. So ``T`` lies on the sphere of centre
``C_i = E_i − rp_i ê_i`` and radius ``Lb_i`` of every leg: the forward
kinematics is the intersection of three spheres (closed form), on the side of
the plane of the centres where the nominal machine has its platform (below).

Modelling assumption (parallelograms): each forearm is an ideal
parallelogram — two equal rods with spherical joints at both ends — so the
platform keeps the base's orientation and only translates. Errors *inside* a
parallelogram (unequal rods, joint spacing) tilt the platform and are not
modelled; ``Lb{i}`` is the error common to both rods of leg ``i``, and the
platform orientation is exactly nominal (no orientation outputs).

Pose coordinates ``q``: the motor angles ``theta1, theta2, theta3`` (rad).

Error sources (18), per leg ``i = 1..3`` in this order:

``rb{i}`` (mm)
    Base radius of leg ``i``: distance of its motor axis from the base centre.
``rp{i}`` (mm)
    Platform radius of leg ``i``: distance of its (mid-parallelogram) joint
    from the tool point.
``La{i}`` (mm), ``Lb{i}`` (mm)
    Arm (upper link) and forearm (parallelogram rods) lengths.
``theta{i}`` (rad)
    Motor zero offset: the arm sits at commanded + offset.
``alpha{i}`` (rad)
    Angular position of leg ``i`` on the base (the motor axis rotated about
    ``z``); the platform joint directions stay nominal.

Only the ``"closed-loop"`` model: the paper's chain-sum model is not defined
here (the passive joints of the legs are not sources).

Default geometry
----------------
A small Delta in the proportions of the worked example of M. Zavatsky's
widely reproduced tutorial "Delta robot kinematics" (Trossen Robotics
community, 2008): base triangle side 457.3 mm (``rb = 457.3 / (2√3) ≈ 132.0``
mm), effector triangle side 115 mm (``rp ≈ 33.2`` mm), arm 112 mm, forearm
232 mm. Representative numbers, not a vendor's machine
(``geometry_inferred = True``).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from kinsens._validation import check_positive

from .base import ErrorSource, Mechanism, UnreachableError, check_model, register
from .closure import ift_jacobian

__all__ = ["DEFAULT_GEOMETRY", "Delta"]

DEFAULT_GEOMETRY = {
    "base_radius": 457.3 / (2.0 * np.sqrt(3.0)),
    "platform_radius": 115.0 / (2.0 * np.sqrt(3.0)),
    "arm": 112.0,
    "forearm": 232.0,
}
_PER_LEG = ("rb", "rp", "La", "Lb", "theta", "alpha")
_RB, _RP, _LA, _LB, _TH, _AL = range(6)

_SOURCES = []
for _i in (1, 2, 3):
    _SOURCES += [
        ErrorSource(f"rb{_i}", "linear", f"base radius of leg {_i} (motor axis to base centre)", "base radius"),
        ErrorSource(f"rp{_i}", "linear", f"platform radius of leg {_i} (joint to tool point)", "platform radius"),
        ErrorSource(f"La{_i}", "linear", f"arm length of leg {_i}", "arm length"),
        ErrorSource(f"Lb{_i}", "linear", f"forearm (parallelogram rod) length of leg {_i}",
                    "common length of both rods"),
        ErrorSource(f"theta{_i}", "angular", f"motor {_i} angle", "encoder zero offset of motor"),
        ErrorSource(f"alpha{_i}", "angular", f"angular position of leg {_i} on the base",
                    "motor axis rotated about z"),
    ]


def _three_spheres(c1, c2, c3, r1, r2, r3, side):
    """Intersection of three spheres, the one on ``side`` (+1/−1) of ``ez``.

    Centres (..., 3), radii (...); returns (points (..., 3), z², ez (..., 3))
    where ``z² < 0`` means no intersection (points NaN there).
    """
    d21 = c2 - c1
    d31 = c3 - c1
    d = np.sqrt(np.einsum("...i,...i->...", d21, d21))
    ex = d21 / d[..., None]
    i = np.einsum("...i,...i->...", ex, d31)
    ey = d31 - i[..., None] * ex
    j = np.sqrt(np.einsum("...i,...i->...", ey, ey))
    ey = ey / j[..., None]
    ez = np.cross(ex, ey)
    x = (r1 * r1 - r2 * r2 + d * d) / (2.0 * d)
    y = (r1 * r1 - r3 * r3 + i * i + j * j) / (2.0 * j) - (i / j) * x
    z2 = r1 * r1 - x * x - y * y
    with np.errstate(invalid="ignore"):
        z = side * np.sqrt(z2)
    p = c1 + x[..., None] * ex + y[..., None] * ey + z[..., None] * ez
    return p, z2, ez


@register
class Delta(Mechanism):
    """Clavel's Delta robot (three legs, parallelogram forearms, translational platform).

    Parameters
    ----------
    base_radius, platform_radius, arm, forearm : float, optional
        Nominal geometry, mm (default :data:`DEFAULT_GEOMETRY`, see the module doc).
    leg_angles : sequence of 3 float, optional
        Angular positions of the legs on the base, **degrees** (default 0, 120, 240).
    """

    name: ClassVar[str] = "delta"
    outputs: ClassVar[tuple[str, ...]] = ("x", "y", "z")
    models: ClassVar[tuple[str, ...]] = ("closed-loop",)
    geometry_inferred: ClassVar[bool] = True
    task_space: ClassVar[bool] = True

    def __init__(self, *, base_radius=None, platform_radius=None, arm=None, forearm=None,
                 leg_angles=(0.0, 120.0, 240.0)):
        owner = "Delta"
        g = dict(DEFAULT_GEOMETRY)
        for k, v in (("base_radius", base_radius), ("platform_radius", platform_radius), ("arm", arm),
                     ("forearm", forearm)):
            if v is not None:
                g[k] = v
        g = {k: check_positive(v, k, owner) for k, v in g.items()}
        ang = np.asarray(leg_angles, dtype=float)
        if ang.shape != (3,) or not np.all(np.isfinite(ang)):
            raise ValueError(f"The 'leg_angles' parameter of Delta must be 3 finite angles (deg). "
                             f"Got {leg_angles!r} instead.")
        self._g = g
        self._alpha = np.radians(ang)
        self._g.update({f"leg_angle{i + 1}_deg": float(a) for i, a in enumerate(ang)})
        # nominal per-leg parameters (rb, rp, La, Lb, theta offset 0, alpha)
        self._leg = np.array([[g["base_radius"], g["platform_radius"], g["arm"], g["forearm"], 0.0, a]
                              for a in self._alpha])

    # ------------------------------------------------------------------ meta
    @property
    def task_units(self):
        return ("mm", "mm", "mm")

    def home_task(self) -> dict:
        """Task coordinates of the home pose (mm, rad): what a workspace holds fixed when not given."""
        return dict(zip(self.task_coordinates, map(float, self.home_point)))
    @property
    def sources(self):
        return tuple(_SOURCES)

    @property
    def joint_names(self):
        return ("theta1", "theta2", "theta3")

    def geometry(self):
        return dict(self._g)

    def describe(self):
        g = self._g
        angles = [g[f"leg_angle{i + 1}_deg"] for i in range(3)]
        legs = "" if angles == [0.0, 120.0, 240.0] else f", leg_angles=[{', '.join(f'{a:g}' for a in angles)}]"
        return (f"delta(base_radius={g['base_radius']:.4g}, platform_radius={g['platform_radius']:.4g}, "
                f"arm={g['arm']:g}, forearm={g['forearm']:g}{legs})")

    @property
    def home_point(self) -> np.ndarray:
        """A central point of the workspace: where all three arms are 30° down (below the base
        centre for the symmetric layout; x, y rounding below 1e-9 mm snapped to 0)."""
        p = self.forward(np.full((1, 3), np.radians(30.0)))[0]
        p[:2][np.abs(p[:2]) < 1e-9] = 0.0
        return p

    # ------------------------------------------------------------ kinematics
    def _centres(self, theta, par):
        """Sphere centres C_i (..., 3, 3) and radii (..., 3) from angles (..., 3) and parameters.

        ``par``: (..., 3, 6) per-leg (rb, rp, La, Lb, dtheta, alpha), broadcastable.
        """
        rb, rp, La, Lb = par[..., _RB], par[..., _RP], par[..., _LA], par[..., _LB]
        th = theta + par[..., _TH]
        al = par[..., _AL]
        reach = rb + La * np.cos(th)
        a0 = self._alpha
        cx = reach * np.cos(al) - rp * np.cos(a0)
        cy = reach * np.sin(al) - rp * np.sin(a0)
        cz = -La * np.sin(th)
        return np.stack(np.broadcast_arrays(cx, cy, cz), -1), Lb

    def _solve(self, theta, par, side):
        C, Lb = self._centres(theta, par)
        Lb = np.broadcast_to(Lb, C.shape[:-1])
        return _three_spheres(C[..., 0, :], C[..., 1, :], C[..., 2, :], Lb[..., 0], Lb[..., 1], Lb[..., 2], side)

    def _side(self, q):
        """The nominal assembly mode: the side of the centres' plane with the platform below it."""
        _, _, ez = self._solve(q, self._leg, 1.0)
        return np.where(ez[..., 2] > 0, -1.0, 1.0)

    def forward(self, q):
        """Nominal tool point (n_poses, 3), mm: the platform below the plane of the sphere centres."""
        q = self._check_q(q)
        return self._solve(q, self._leg, self._side(q))[0]

    def inverse(self, points):
        """Motor angles (rad) for tool points (x, y, z) (mm), elbows outwards.

        Raises :class:`UnreachableError` naming the first point that a leg
        cannot reach.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"The 'points' parameter of Delta.inverse must have shape (n, 3). Got {pts.shape} instead.")
        q = np.empty((len(pts), 3))
        rb, rp, La, Lb = self._leg[0, :4]
        for i, a in enumerate(self._alpha):
            # the point in the leg's frame (x' radial, y' tangential, z up)
            xl = pts[:, 0] * np.cos(a) + pts[:, 1] * np.sin(a)
            yl = -pts[:, 0] * np.sin(a) + pts[:, 1] * np.cos(a)
            zl = pts[:, 2]
            u = xl - (rb - rp)
            # (u − La cos θ)² + y'² + (z + La sin θ)² = Lb²  ->  A cos θ + B sin θ = C
            A = -2.0 * La * u
            B = 2.0 * La * zl
            Cc = Lb * Lb - La * La - u * u - yl * yl - zl * zl
            rho = np.hypot(A, B)
            with np.errstate(invalid="ignore", divide="ignore"):
                c = Cc / rho
            bad = ~(np.abs(c) <= 1.0)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise UnreachableError(
                    f"Point (x={pts[k, 0]:g} mm, y={pts[k, 1]:g} mm, z={pts[k, 2]:g} mm) is unreachable by leg "
                    f"{i + 1} of {self.describe()} ({int(bad.sum())} of {len(pts)} points unreachable by that leg)."
                )
            phi = np.arctan2(B, A)
            t1, t2 = phi + np.arccos(c), phi - np.arccos(c)
            # elbow outwards: the solution with the larger radial reach cos θ
            q[:, i] = np.where(np.cos(t1) >= np.cos(t2), t1, t2)
        return np.arctan2(np.sin(q), np.cos(q))

    def example_poses(self):
        """Six generic points: |x|, |y| <= 50 mm, 40 mm above to 40 mm below the home point."""
        rng = np.random.default_rng(11)
        h = self.home_point
        pts = h + np.column_stack([rng.uniform(-50, 50, 6), rng.uniform(-50, 50, 6), rng.uniform(-40, 40, 6)])
        return self.inverse(pts)

    # ----------------------------------------------------- perturbed machines
    def perturbed_position(self, model, q, dp):
        """Exact tool point of perturbed machines (three-sphere intersection).

        Returns ``(pos (3, n_poses, n_samples), ok (n_poses, n_samples))``;
        ok is False (pos NaN) where the three forearm spheres do not meet.
        """
        check_model(model, "Delta.perturbed_position")
        self._only_closed_loop(model, "perturbed_position")
        q, dp = self._check_q(q), self._check_dp(dp)
        par = self._leg[None, None] + dp.reshape(1, -1, 3, 6)  # (1, n, 3, 6)
        side = self._side(q)[:, None]
        p, z2, _ = self._solve(q[:, None, :], par, side)
        ok = z2 >= 0.0
        p[~ok] = np.nan
        return np.ascontiguousarray(p.transpose(2, 0, 1)), ok

    def _only_closed_loop(self, model, what):
        if model != "closed-loop":
            raise ValueError(f"The 'model' parameter of Delta.{what} must be 'closed-loop' "
                             f"(the chain-sum model is not defined for delta). Got {model!r} instead.")

    # ------------------------------------------------------------- Jacobians
    def jacobian(self, model, q):
        """Closed-loop error Jacobian (P, 3, 18) by the implicit function theorem.

        Closure ``|T + rp_i ê_i − E_i| = Lb_i``; with ``v_i`` the unit forearm
        vector, ``v_i · δT = v_i · (δE_i − δrp_i ê_i) + δLb_i``. Raises
        :class:`SingularPoseError` where the three forearms are coplanar
        (the Jacobian ``[v_1; v_2; v_3]`` loses rank).
        """
        check_model(model, "Delta.jacobian")
        self._only_closed_loop(model, "jacobian")
        q = self._check_q(q)
        P = q.shape[0]
        T = self.forward(q)
        rb, rp, La = (self._leg[:, k] for k in range(3))
        a0 = self._alpha
        e = np.stack([np.cos(a0), np.sin(a0), np.zeros(3)], -1)  # (3, 3) radial
        t = np.stack([-np.sin(a0), np.cos(a0), np.zeros(3)], -1)  # tangential = de/dα
        zh = np.array([0.0, 0.0, 1.0])
        c, s = np.cos(q), np.sin(q)  # (P, 3)
        E = (rb + La * c)[..., None] * e - (La * s)[..., None] * zh
        w = T[:, None, :] + rp[:, None] * e - E
        v = w / np.linalg.norm(w, axis=-1, keepdims=True)  # (P, 3, 3)
        dot = lambda a: np.einsum("pki,pki->pk", v, np.broadcast_to(a, v.shape))
        Phi_p = np.zeros((P, 3, 3, 6))
        k = np.arange(3)
        Phi_p[:, k, k, _RB] = -dot(e)
        Phi_p[:, k, k, _RP] = dot(e)
        Phi_p[:, k, k, _LA] = -dot(c[..., None] * e - s[..., None] * zh)
        Phi_p[:, k, k, _LB] = -1.0
        Phi_p[:, k, k, _TH] = -dot(La[:, None] * (-s[..., None] * e - c[..., None] * zh))
        Phi_p[:, k, k, _AL] = -dot((rb + La * c)[..., None] * t)
        labels = [f"theta=({', '.join(f'{np.degrees(a):.4g}' for a in row)}) deg" for row in q]
        return ift_jacobian(v, Phi_p.reshape(P, 3, 18), owner=self.describe(), labels=labels)
