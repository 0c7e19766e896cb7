"""Gough–Stewart platform: the 6-UPS hexapod, position and orientation errors.

Frames and conventions
----------------------
::

              platform frame {P} (origin O_P, axes R)
                 p_1 ... p_6   platform joint centres (S joints), in {P}
                /  \\   /  \\
          leg i: prismatic actuator of length l_i from b_i to p_i
              /      \\/      \\
         b_1 ... b_6   base joint centres (U joints), in the base frame {B}
        ───────────────────────────────────────────  base, z up

The base frame ``{B}`` has ``z`` up, the platform above the base. A pose is
the tool point ``t = O_P + R c`` (``c`` the tool offset in ``{P}``, default 0)
in ``{B}`` (``x, y, z``, mm) and the platform orientation ``R = exp([r]×)``
given by its rotation vector ``r = (rx, ry, rz)`` (rad inside; axis times
angle, base frame). Leg ``i`` is the vector ``O_P + R p_i − b_i`` and its
length is the actuated joint.

Pose coordinates ``q`` (columns :attr:`GoughStewart.joint_names`): the six
nominal leg lengths ``l1..l6`` (mm) followed by the nominal pose
``x, y, z, rx, ry, rz`` they were computed from by :meth:`inverse`. The pose
columns are redundant with the legs (they are their forward kinematics) and
are kept so that the perturbed forward kinematics starts from the nominal
pose without a nominal solve.

Error sources (42, all linear, mm), per leg ``i = 1..6`` in this order:

``b{i}x, b{i}y, b{i}z``
    Position error of the base joint centre ``b_i``, base frame.
``p{i}x, p{i}y, p{i}z``
    Position error of the platform joint centre ``p_i``, platform frame.
``l{i}``
    Leg length offset: the actuated leg is at its nominal inverse-kinematics
    length plus ``l{i}`` (an actuator zero / leg length calibration error).

Outputs: ``x, y, z`` (mm, the tool point's error) and ``rx, ry, rz`` (rad, the
rotation vector of ``R_perturbed R_nominalᵀ``, base frame), in two output
groups. Only the ``"closed-loop"`` model exists: the paper's chain-sum model
needs every chain to end at the end-effector point with its own sources,
which the six UPS legs do not (their passive joints are not sources).

Closed-loop model: the six actuated lengths are held at their commanded
(nominal IK) values plus ``l{i}``, the joint centres are perturbed, and the
platform pose is the solution of the six leg equations
``|O_P + R (p_i + δp_i) − (b_i + δb_i)| − (l_i + δl_i) = 0`` continuous with
the nominal pose (:func:`kinsens.mechanisms.closure.solve_closure`). The
error Jacobian is the implicit-function-theorem linearisation of the same
equations. The U and S joints are ideal (no joint errors other than their
centres); legs are straight lines between the joint centres.

Default geometry
----------------
A semi-regular 6-6 hexapod of the size class of commercial precision 6-axis
positioners (base about 350 mm across; no particular product): base
joints on a 175 mm radius in pairs at 0°, 120°, 240° ± 10°, platform joints on
a 100 mm radius in pairs at 60°, 180°, 300° ± 10°, home height 250 mm (leg
length ≈ 276 mm at home). These are representative numbers chosen for this
framework, *not* a vendor's drawing (``geometry_inferred = True``). The
layout is symmetric under the mirror ``y -> −y`` (legs 1↔6, 2↔5, 3↔4) and
under rotations of 120° about ``z``. Default stroke: the home leg length
−20 % / +20 %.

Singularities and outcomes
--------------------------
The classic singularity of this layout is the platform turned by ±90° about
``z`` (the scaled closure Jacobian's reciprocal condition number is 0.31 at
home, 0.06 at 80°, 0.006 at 89° and 0 at 90°); :meth:`GoughStewart.jacobian`
refuses such a nominal pose with :class:`~kinsens.mechanisms.SingularPoseError`.
A perturbed machine that does not close, jumps to another assembly mode or
lands past a singularity is ``ok = False`` (NaN), and the counts of each
outcome of the last :meth:`~GoughStewart.perturbed_position` call are in
``last_status``. At the symmetric home pose the orientation rows of the
Jacobian sum to zero over the sources (≈1e-18 rad/mm): the paper's ``Se`` is
undefined there for the orientation group.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from kinsens._validation import check_positive

from .base import (
    ErrorSource,
    Mechanism,
    UnreachableError,
    check_model,
    orientation_group,
    position_group,
    register,
)
from .compiled import hexapod_closure, use_compiled
from .closure import (
    count_status,
    ift_jacobian,
    so3_exp,
    so3_log,
    solve_closure,
)

__all__ = ["DEFAULT_GEOMETRY", "GoughStewart"]

DEFAULT_GEOMETRY = {
    "base_radius": 175.0,
    "platform_radius": 100.0,
    "base_angles": (10.0, 110.0, 130.0, 230.0, 250.0, 350.0),
    "platform_angles": (50.0, 70.0, 170.0, 190.0, 290.0, 310.0),
    "home_z": 250.0,
}
#: entries (poses x samples) per solver block: keeps the ~30 temporaries in cache
_BLOCK = 2**13

_SOURCES = []
for _i in range(1, 7):
    for _c in "xyz":
        _SOURCES.append(ErrorSource(f"b{_i}{_c}", "linear", f"{_c} of base joint centre b{_i} (base frame)",
                                    "base joint centre position"))
    for _c in "xyz":
        _SOURCES.append(ErrorSource(f"p{_i}{_c}", "linear", f"{_c} of platform joint centre p{_i} (platform frame)",
                                    "platform joint centre position"))
    _SOURCES.append(ErrorSource(f"l{_i}", "linear", f"length offset of leg {_i}",
                                "actuated leg at nominal IK length + offset"))


def _matvec_rows(R, V):
    """``R @ v`` for every row v of V: R (b, 3, 3), V (b, 6, 3) -> (b, 6, 3), written out."""
    out = np.empty(V.shape)
    for i in range(3):
        out[..., i] = R[:, None, i, 0] * V[..., 0] + R[:, None, i, 1] * V[..., 1] + R[:, None, i, 2] * V[..., 2]
    return out


def _matmul(A, B):
    """(b, 3, 3) @ (b, 3, 3), written out (bit-identical whatever the batch)."""
    out = np.empty(np.broadcast_shapes(A.shape, B.shape))
    for i in range(3):
        for k in range(3):
            out[..., i, k] = A[..., i, 0] * B[..., 0, k] + A[..., i, 1] * B[..., 1, k] + A[..., i, 2] * B[..., 2, k]
    return out


def _legs(p, RQ, A):
    """Leg vectors and lengths: ``(p + RQ) − A`` per leg; p (b, 3), RQ and A (b, 6, 3)."""
    r = (p[:, None, :] + RQ) - A
    n = np.sqrt(r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1] + r[..., 2] * r[..., 2])
    return r, n


class _HexapodProblem:
    """The six leg equations over a flat batch; state = (O_P (3), R_delta (9)), R = R_delta R_nom."""

    def __init__(self, Q, A, L, x0):
        self.Q, self.A, self.L, self.x0 = Q, A, L, x0

    def residual(self, x, rows, jac):
        sl = slice(None) if rows is None else rows
        p = x[:, :3]
        Rd = x[:, 3:].reshape(-1, 3, 3)
        RQ = _matvec_rows(Rd, self.Q[sl])
        r, n = _legs(p, RQ, self.A[sl])
        phi = n - self.L[sl]
        if not jac:
            return phi
        u = r / n[..., None]
        return phi, np.concatenate([u, np.cross(RQ, u)], axis=-1)

    def retract(self, x, dx):
        out = np.empty_like(x)
        out[:, :3] = x[:, :3] + dx[:, :3]
        out[:, 3:] = _matmul(so3_exp(dx[:, 3:]), x[:, 3:].reshape(-1, 3, 3)).reshape(-1, 9)
        return out

    def displacement(self, x, rows):
        d = x[:, :3] - self.x0[rows, :3]
        Rd = x[:, 3:].reshape(-1, 3, 3)
        cos = np.clip(0.5 * (Rd[:, 0, 0] + Rd[:, 1, 1] + Rd[:, 2, 2] - 1.0), -1.0, 1.0)
        return np.sqrt(np.einsum("bi,bi->b", d, d)), np.arccos(cos)


def _as_joints(v, name):
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (6, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"The '{name}' parameter of GoughStewart must be 6 finite [x, y, z] triples (mm). "
                         f"Got {v!r} instead.")
    return arr


def _as_angles(v, name):
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"The '{name}' parameter of GoughStewart must be 6 finite angles (deg). "
                         f"Got {v!r} instead.")
    return arr


@register
class GoughStewart(Mechanism):
    """The 6-UPS Gough–Stewart platform (hexapod); see the module doc for frames and sources.

    Parameters
    ----------
    base_radius, platform_radius : float, optional
        Radii of the circles of base and platform joint centres, mm.
    base_angles, platform_angles : sequence of 6 float, optional
        Angular positions of the joint centres on those circles, **degrees**
        (the unit of study files), measured from the base / platform x axis
        about z; leg ``i`` joins ``base_angles[i]`` to ``platform_angles[i]``.
        The base joints lie in the plane z = 0 of the base frame, the
        platform joints in the plane z = 0 of the platform frame.
    home_z : float, optional
        Height of the platform frame above the base frame at the home pose
        (mm; the tool point's z at home with a zero tool offset).
    base_joints, platform_joints : array_like, shape (6, 3), optional
        Explicit joint centres instead of radii and angles: ``base_joints`` in
        the base frame, ``platform_joints`` in the platform frame, mm. Give
        both or neither. With ``home_z`` the platform frame is at
        ``(0, 0, home_z)`` at the home pose. Without it, ``platform_joints``
        are read as the *home positions* of the platform joint centres in the
        base frame: the platform frame is put at their centroid (axes parallel
        to the base frame), so the home pose is the centroid — its z the
        centroid height — and the joints are stored relative to it.
    tool : sequence of 3 float, optional
        Tool point in the platform frame, mm (default the platform origin).
    leg_limits : (float, float), optional
        Actuator stroke ``(l_min, l_max)``, mm; default the home leg lengths
        −20 % / +20 % (shortest / longest home leg). Poses outside it are
        unreachable.

    Defaults: the geometry of :data:`DEFAULT_GEOMETRY` (module doc).
    """

    name: ClassVar[str] = "gough-stewart"
    outputs: ClassVar[tuple[str, ...]] = ("x", "y", "z", "rx", "ry", "rz")
    models: ClassVar[tuple[str, ...]] = ("closed-loop",)
    geometry_inferred: ClassVar[bool] = True
    task_space: ClassVar[bool] = True

    def __init__(self, *, base_radius=None, platform_radius=None, base_angles=None, platform_angles=None,
                 home_z=None, base_joints=None, platform_joints=None, tool=(0.0, 0.0, 0.0), leg_limits=None):
        owner = "GoughStewart"
        explicit = base_joints is not None or platform_joints is not None
        if explicit:
            if base_joints is None or platform_joints is None:
                raise ValueError("GoughStewart needs both 'base_joints' and 'platform_joints' (or neither).")
            given = [k for k, v in (("base_radius", base_radius), ("platform_radius", platform_radius),
                                    ("base_angles", base_angles), ("platform_angles", platform_angles))
                     if v is not None]
            if given:
                raise ValueError(f"GoughStewart takes either explicit joints or radii and angles, not both "
                                 f"(got explicit joints and {', '.join(given)}).")
            self._b = _as_joints(base_joints, "base_joints")
            self._p = _as_joints(platform_joints, "platform_joints")
            if home_z is None:
                centroid = self._p.mean(axis=0)
                self._p = self._p - centroid
                self._home_o = centroid
            else:
                self._home_o = np.array([0.0, 0.0, float(home_z)])
            self._g = {}
        else:
            g = dict(DEFAULT_GEOMETRY)
            for k, v in (("base_radius", base_radius), ("platform_radius", platform_radius),
                         ("base_angles", base_angles), ("platform_angles", platform_angles), ("home_z", home_z)):
                if v is not None:
                    g[k] = v
            rb = check_positive(g["base_radius"], "base_radius", owner)
            rp = check_positive(g["platform_radius"], "platform_radius", owner)
            ab = np.radians(_as_angles(g["base_angles"], "base_angles"))
            ap = np.radians(_as_angles(g["platform_angles"], "platform_angles"))
            self._home_o = np.array([0.0, 0.0, check_positive(g["home_z"], "home_z", owner)])
            self._b = np.column_stack([rb * np.cos(ab), rb * np.sin(ab), np.zeros(6)])
            self._p = np.column_stack([rp * np.cos(ap), rp * np.sin(ap), np.zeros(6)])
            self._g = {"base_radius": rb, "platform_radius": rp}
            self._g.update({f"base_angle{i + 1}_deg": float(a) for i, a in enumerate(np.asarray(g["base_angles"], float))})
            self._g.update({f"platform_angle{i + 1}_deg": float(a)
                            for i, a in enumerate(np.asarray(g["platform_angles"], float))})
        tool = np.asarray(tool, dtype=float)
        if tool.shape != (3,) or not np.all(np.isfinite(tool)):
            raise ValueError(f"The 'tool' parameter of GoughStewart must be 3 finite numbers (mm). Got {tool!r} instead.")
        self._tool = tool
        # characteristic platform size: lever arm of rotations (for conditioning tests)
        self._rp = float(np.max(np.linalg.norm(self._p[:, :2] - self._p[:, :2].mean(0), axis=1)))
        if self._rp <= 0:
            raise ValueError("The platform joints of GoughStewart must not all coincide.")
        home_legs = self._leg_lengths(self._home_platform()[None])[0]
        if np.any(home_legs <= 0):
            raise ValueError("GoughStewart: a leg has zero length at the home pose.")
        if leg_limits is None:
            leg_limits = (0.8 * home_legs.min(), 1.2 * home_legs.max())
        lo, hi = (float(v) for v in leg_limits)
        if not 0 <= lo < hi:
            raise ValueError(f"The 'leg_limits' parameter of GoughStewart must be (lo, hi) with 0 <= lo < hi (mm). "
                             f"Got {leg_limits!r} instead.")
        self._limits = (lo, hi)
        self._g.update({"tool_x": tool[0], "tool_y": tool[1], "tool_z": tool[2], "leg_min": lo, "leg_max": hi})
        self._g.update({"home_x": float(self._home_o[0]), "home_y": float(self._home_o[1]),
                        "home_z": float(self._home_o[2]),
                        "platform_centroid_z": float(self._home_o[2] + self._p[:, 2].mean())})
        self.last_status: dict[str, int] = {}

    # ------------------------------------------------------------------ meta
    @classmethod
    def examples(cls):
        return [cls()]

    @property
    def output_groups(self):
        return (position_group(("x", "y", "z")), orientation_group(("rx", "ry", "rz")))

    @property
    def task_coordinates(self):
        return ("x", "y", "z", "rx", "ry", "rz")

    @property
    def task_units(self):
        """Internal unit of each task coordinate (study files give the angles in degrees)."""
        return ("mm", "mm", "mm", "rad", "rad", "rad")

    def home_task(self) -> dict:
        """Task coordinates of the home pose (mm, rad): what a workspace holds fixed when not given."""
        return dict(zip(self.task_coordinates, map(float, self.home_pose)))
    @property
    def sources(self):
        return tuple(_SOURCES)

    @property
    def joint_names(self):
        return tuple(f"l{i}" for i in range(1, 7)) + ("x", "y", "z", "rx", "ry", "rz")

    def geometry(self):
        g = dict(self._g)
        for i in range(6):
            for c, k in zip("xyz", range(3)):
                g[f"b{i + 1}{c}"] = float(self._b[i, k])
                g[f"p{i + 1}{c}"] = float(self._p[i, k])
        return g

    def describe(self):
        if "base_radius" in self._g:
            return (f"gough-stewart(base_radius={self._g['base_radius']:g}, platform_radius="
                    f"{self._g['platform_radius']:g}, home_z={self._home_o[2]:g})")
        return f"gough-stewart(explicit joints, home platform origin {np.round(self._home_o, 6).tolist()})"

    @property
    def base_joints(self):
        return self._b.copy()

    @property
    def platform_joints(self):
        return self._p.copy()

    @property
    def leg_limits(self):
        return self._limits

    @property
    def home_pose(self) -> np.ndarray:
        """The home pose ``(x, y, z, rx, ry, rz)`` of the tool point (mm, rad)."""
        return np.concatenate([self._home_o + self._tool, np.zeros(3)])

    # ------------------------------------------------------------ kinematics
    def _home_platform(self):
        return np.concatenate([self._home_o, np.zeros(3)])

    def _platform_frames(self, pose):
        """Tool poses (n, 6) -> platform origins (n, 3) and rotations (n, 3, 3)."""
        R = so3_exp(pose[:, 3:])
        o = pose[:, :3] - R @ self._tool
        return o, R

    def _nominal_parts(self, pose):
        o, R = self._platform_frames(pose)
        RQ = np.stack([R @ self._p[i] for i in range(6)], axis=1)
        return o, R, RQ

    def _leg_lengths(self, platform_pose):
        """Leg lengths of platform-origin poses (n, 6) (no tool offset)."""
        R = so3_exp(platform_pose[:, 3:])
        RQ = np.stack([R @ self._p[i] for i in range(6)], axis=1)
        _, n = _legs(platform_pose[:, :3], RQ, np.broadcast_to(self._b, RQ.shape))
        return n

    def _ik(self, pose):
        o, R = self._platform_frames(pose)
        Q = np.einsum("nij,kj->nki", R, self._p)
        eye = np.broadcast_to(np.eye(3), R.shape)
        # through the solver's own arithmetic, so that dp = 0 closes exactly
        r, n = _legs(o, _matvec_rows(eye, Q), np.broadcast_to(self._b, Q.shape))
        return n, r, o, R, Q

    def inverse(self, points):
        """``q = (l1..l6, x, y, z, rx, ry, rz)`` for poses ``(x, y, z, rx, ry, rz)`` (mm, rad).

        Raises :class:`UnreachableError` naming the first pose whose legs are
        outside the stroke :attr:`leg_limits`.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 6:
            raise ValueError(f"The 'points' parameter of GoughStewart.inverse must have shape (n, 6) "
                             f"(x, y, z mm, rx, ry, rz rad). Got {pts.shape} instead.")
        if not np.all(np.isfinite(pts)):
            raise ValueError("The 'points' parameter of GoughStewart.inverse must be finite.")
        L = self._ik(pts)[0]
        lo, hi = self._limits
        bad = (L < lo) | (L > hi)
        if bad.any():
            k, leg = (int(v) for v in np.argwhere(bad)[0])
            x, y, z = pts[k, :3]
            rx, ry, rz = np.degrees(pts[k, 3:])
            raise UnreachableError(
                f"Pose (x={x:g} mm, y={y:g} mm, z={z:g} mm, rx={rx:g} deg, ry={ry:g} deg, rz={rz:g} deg) is "
                f"unreachable by {self.describe()}: leg {leg + 1} would be {L[k, leg]:.3f} mm, outside the "
                f"stroke [{lo:g}, {hi:g}] mm ({int(bad.any(axis=1).sum())} of {len(pts)} poses unreachable)."
            )
        return np.concatenate([L, pts], axis=1)

    def forward(self, q):
        """Nominal tool point (n_poses, 3), mm (the pose columns of ``q``)."""
        q = self._check_q(q)
        return q[:, 6:9].copy()

    def forward_legs(self, legs, start=None, **solver_kw):
        """Nominal forward kinematics from leg lengths by the closure solver.

        Parameters
        ----------
        legs : array_like, shape (n, 6)
            Leg lengths, mm.
        start : array_like, shape (n, 6) or (6,), optional
            Initial guess of the tool pose (default the home pose): the
            solution is the assembly mode reached from it.

        Returns
        -------
        pose : ndarray, shape (n, 6)
            ``(x, y, z, rx, ry, rz)`` (NaN where the solver failed).
        ok : ndarray of bool, shape (n,)
        """
        legs = np.atleast_2d(np.asarray(legs, dtype=float))
        n = len(legs)
        start = self.home_pose if start is None else np.asarray(start, dtype=float)
        start = np.broadcast_to(start, (n, 6)).copy()
        _, _, o, R, Q = self._ik(start)
        x0 = np.concatenate([o, np.broadcast_to(np.eye(3).ravel(), (n, 9))], axis=1)
        prob = _HexapodProblem(Q, np.broadcast_to(self._b, Q.shape), legs, x0)
        _, J0 = prob.residual(x0, None, True)
        kw = {"max_position": np.inf, "max_rotation": np.inf, "check_singular": False, "newton_iter": 60}
        kw.update(solver_kw)
        res = solve_closure(prob, x0, J0, **kw)
        Rd = res.x[:, 3:].reshape(-1, 3, 3)
        Rfin = np.einsum("nij,njk->nik", Rd, R)
        from scipy.spatial.transform import Rotation

        pose = np.full((n, 6), np.nan)
        okr = res.ok
        if okr.any():
            pose[okr, :3] = res.x[okr, :3] + Rfin[okr] @ self._tool
            pose[okr, 3:] = Rotation.from_matrix(Rfin[okr]).as_rotvec()
        return pose, okr

    def limit_violations(self, q):
        q = self._check_q(q)
        lo, hi = self._limits
        out = []
        for row in q:
            msgs = [f"leg {i + 1} = {v:.3f} mm outside the stroke [{lo:g}, {hi:g}] mm"
                    for i, v in enumerate(row[:6]) if not lo - 1e-9 <= v <= hi + 1e-9]
            out.append("; ".join(msgs))
        return out

    def example_poses(self):
        """Six generic poses around home: ±20 mm in x, y, z and ±5° about each axis."""
        rng = np.random.default_rng(11)
        pts = np.tile(self.home_pose, (6, 1))
        pts[:, :3] += rng.uniform(-20, 20, (6, 3))
        pts[:, 3:] += np.radians(rng.uniform(-5, 5, (6, 3)))
        return self.inverse(pts)

    # ----------------------------------------------------- perturbed machines
    def _split_dp(self, dp):
        d = dp.reshape(-1, 6, 7)
        return d[:, :, 0:3], d[:, :, 3:6], d[:, :, 6]

    def perturbed_position(self, model, q, dp, *, block: int = _BLOCK, compiled=None):
        """Tool point (mm) and rotation vector of ``R_perturbed R_nominalᵀ`` (rad) of perturbed machines.

        Returns ``(pos, ok)``: ``pos`` (6, n_poses, n_samples), ``ok``
        (n_poses, n_samples). A sample is not ok when the perturbed legs do
        not close, when the solution jumps more than 10 % of the shortest
        home leg or 0.1 rad from the nominal pose (another assembly mode), or
        when it lies past a singularity (``det Φ_x`` changes sign); the
        outcome counts of the last call are in :attr:`last_status`.

        ``compiled``: solve with the numba kernel
        (:func:`kinsens.mechanisms.compiled.hexapod_closure`: the same chord
        and damped Newton stages and checks per entry) instead of
        :func:`~kinsens.mechanisms.closure.solve_closure` over numpy blocks;
        None = when :func:`kinsens.mechanisms.compiled.enabled`. ``block``
        applies to the numpy path only.
        """
        check_model(model, "GoughStewart.perturbed_position")
        if model != "closed-loop":
            raise ValueError(f"The 'model' parameter of GoughStewart.perturbed_position must be 'closed-loop' "
                             f"(the chain-sum model is not defined for gough-stewart). Got {model!r} instead.")
        q, dp = self._check_q(q), self._check_dp(dp)
        P, n = q.shape[0], dp.shape[0]
        db, dpl, dl = self._split_dp(dp)
        _, _, o, R, _ = self._ik(q[:, 6:])
        Ln = q[:, :6]  # commanded leg lengths (the nominal IK)
        Pp = self._p[None] + dpl  # (n, 6, 3) perturbed platform joints, platform frame
        Ab = self._b[None] + db  # (n, 6, 3) perturbed base joints
        _, J0 = _HexapodProblem(
            np.einsum("nij,kj->nki", R, self._p), np.broadcast_to(self._b, (P, 6, 3)), Ln,
            None).residual(np.concatenate([o, np.broadcast_to(np.eye(3).ravel(), (P, 9))], 1), None, True)
        jump_p = 0.1 * float(self._leg_lengths(self._home_platform()[None]).min())
        if use_compiled(compiled):
            det0 = np.linalg.det(J0)
            with np.errstate(all="ignore"):  # as solve_closure: the chord matrix of each pose
                J0inv = np.linalg.inv(np.where((det0 != 0)[:, None, None], J0, np.eye(6)))
            out, st = hexapod_closure(R, Pp, Ab, Ln, dl, o, J0inv, det0, self._tool, max_position=jump_p,
                                      max_rotation=0.1)
            self.last_status = count_status(st.ravel())
            return out, st == 0
        out = np.empty((6, P, n))
        ok = np.empty((P, n), dtype=bool)
        status = np.zeros(5, dtype=np.int64)
        cb = min(n, block)
        rb = max(1, block // cb)
        eye9 = np.eye(3).ravel()
        for c0 in range(0, n, cb):
            cs = slice(c0, min(n, c0 + cb))
            nc = cs.stop - cs.start
            for p0 in range(0, P, rb):
                ps = slice(p0, min(P, p0 + rb))
                pc = ps.stop - ps.start
                Rb = R[ps]
                # per entry (pose-major): R_nom (p + dp), b + db, l + dl
                Q = np.empty((pc, nc, 6, 3))
                for i in range(3):
                    Q[..., i] = (Rb[:, None, None, i, 0] * Pp[None, cs, :, 0] + Rb[:, None, None, i, 1] * Pp[None, cs, :, 1]
                                 + Rb[:, None, None, i, 2] * Pp[None, cs, :, 2])
                A = np.broadcast_to(Ab[None, cs], (pc, nc, 6, 3)).reshape(-1, 6, 3)
                L = (Ln[ps, None, :] + dl[None, cs, :]).reshape(-1, 6)
                x0 = np.empty((pc * nc, 12))
                x0[:, :3] = np.repeat(o[ps], nc, axis=0)
                x0[:, 3:] = eye9
                prob = _HexapodProblem(Q.reshape(-1, 6, 3), A, L, x0)
                res = solve_closure(prob, x0, J0[ps], np.repeat(np.arange(pc), nc), max_position=jump_p,
                                    max_rotation=0.1)
                status += np.bincount(res.status, minlength=5)
                x = res.x
                Rd = x[:, 3:].reshape(-1, 3, 3)
                Rt = np.repeat(R[ps], nc, axis=0)
                Rfull = _matmul(Rd, Rt)
                t = x[:, :3] + Rfull @ self._tool
                out[0:3, ps, cs] = t.reshape(pc, nc, 3).transpose(2, 0, 1)
                # rotation vector of R_pert R_nomᵀ = R_delta (|angle| <= 0.1 rad by the jump check, so the
                # direct log is exact to rounding; equal to base.rotation_error, see the tests)
                rot = so3_log(Rd)
                out[3:6, ps, cs] = rot.reshape(pc, nc, 3).transpose(2, 0, 1)
                ok[ps, cs] = res.ok.reshape(pc, nc)
        self.last_status = count_status(np.repeat(np.arange(5), status))
        return out, ok

    # ------------------------------------------------------------- Jacobians
    def closure_jacobians(self, q):
        """``(Φ_x, Φ_p)`` of the nominal machine at poses ``q``: (P, 6, 6) and (P, 6, 42).

        Twist coordinates of the platform frame origin (δO_P mm, δw rad).
        """
        q = self._check_q(q)
        P = q.shape[0]
        _, r, _, R, Q = self._ik(q[:, 6:])
        u = r / np.linalg.norm(r, axis=-1, keepdims=True)
        Phi_x = np.concatenate([u, np.cross(Q, u)], axis=-1)
        Phi_p = np.zeros((P, 6, 6, 7))
        idx = np.arange(6)
        Phi_p[:, idx, idx, 0:3] = -u
        Phi_p[:, idx, idx, 3:6] = np.einsum("pki,pij->pkj", u, R)
        Phi_p[:, idx, idx, 6] = -1.0
        return Phi_x, Phi_p.reshape(P, 6, 42)

    def jacobian(self, model, q):
        """Closed-loop error Jacobian (P, 6, 42): rows x, y, z (mm/mm), rx, ry, rz (rad/mm).

        ``J = −Φ_x⁻¹ Φ_p`` in twist coordinates of the platform origin, then
        the tool point row ``δt = δO_P − [R c]× δw``. Raises
        :class:`SingularPoseError` at a singular nominal pose.
        """
        check_model(model, "GoughStewart.jacobian")
        if model != "closed-loop":
            raise ValueError(f"The 'model' parameter of GoughStewart.jacobian must be 'closed-loop' "
                             f"(the chain-sum model is not defined for gough-stewart). Got {model!r} instead.")
        q = self._check_q(q)
        Phi_x, Phi_p = self.closure_jacobians(q)
        J = ift_jacobian(Phi_x, Phi_p, owner=self.describe(), col_scale=[1, 1, 1] + [1.0 / self._rp] * 3,
                         labels=[self._pose_label(row) for row in q[:, 6:]])
        R = so3_exp(q[:, 9:])
        c = R @ self._tool
        # δt = δo + δw × c = δo − c × δw
        J[:, 0:3] -= np.cross(c[:, :, None], J[:, 3:6], axis=1)
        return J

    @staticmethod
    def _pose_label(pose):
        x, y, z = pose[:3]
        rx, ry, rz = np.degrees(pose[3:])
        return f"x={x:g} mm, y={y:g} mm, z={z:g} mm, rx={rx:.4g} deg, ry={ry:.4g} deg, rz={rz:.4g} deg"
