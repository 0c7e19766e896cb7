"""Gough–Stewart hexapod: Jacobians, IK round trips, an independent FK, symmetry, outcomes."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from kinsens.mechanisms import MECHANISMS, SingularPoseError, UnreachableError
from kinsens.mechanisms.gough_stewart import DEFAULT_GEOMETRY, GoughStewart

M = np.diag([1.0, -1.0, 1.0])  # the mirror y -> -y of the default layout


@pytest.fixture(scope="module")
def hexa():
    return GoughStewart()


def poses(mech, n, seed=3, dxyz=20.0, ddeg=5.0):
    rng = np.random.default_rng(seed)
    pts = np.tile(mech.home_pose, (n, 1))
    pts[:, :3] += rng.uniform(-dxyz, dxyz, (n, 3))
    pts[:, 3:] += np.radians(rng.uniform(-ddeg, ddeg, (n, 3)))
    return pts


def fd_jacobian(mech, q, h=1e-4):
    E = np.eye(mech.n_sources) * h
    ep, okp = mech.error("closed-loop", q, E)
    em, okm = mech.error("closed-loop", q, -E)
    assert okp.all() and okm.all()
    return ((ep - em) / (2 * h)).transpose(1, 0, 2)


def test_registered_with_closed_loop_only(hexa):
    assert MECHANISMS["gough-stewart"] is GoughStewart
    assert GoughStewart.models == ("closed-loop",)
    assert hexa.outputs == ("x", "y", "z", "rx", "ry", "rz")
    assert [g.name for g in hexa.output_groups] == ["position", "orientation"]
    assert hexa.n_sources == 42 and set(hexa.groups) == {"linear"}
    assert hexa.source_names[:7] == ("b1x", "b1y", "b1z", "p1x", "p1y", "p1z", "l1")
    with pytest.raises(ValueError, match="chain-sum model is not defined for gough-stewart"):
        hexa.jacobian("chain-sum", hexa.example_poses())


@pytest.mark.parametrize("tool", [(0.0, 0.0, 0.0), (10.0, -20.0, 60.0)])
def test_jacobian_equals_central_differences(tool):
    mech = GoughStewart(tool=tool)
    q = mech.inverse(poses(mech, 5))
    J = mech.jacobian("closed-loop", q)
    Jfd = fd_jacobian(mech, q)
    # FD truncation ~ h^2 |e'''| ~ 1e-8 / 276 mm, solver floor ~1e-13 / 1e-4
    scale = np.abs(J).max()
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-7 * scale)


def test_ik_round_trip(hexa):
    pts = poses(hexa, 20, seed=5, dxyz=25.0, ddeg=8.0)
    q = hexa.inverse(pts)
    # the legs of q are the distances between the joint centres
    R = Rotation.from_rotvec(pts[:, 3:]).as_matrix()
    legs = np.linalg.norm(pts[:, None, :3] + np.einsum("nij,kj->nki", R, hexa.platform_joints)
                          - hexa.base_joints[None], axis=-1)
    np.testing.assert_allclose(q[:, :6], legs, rtol=0, atol=1e-11)
    back, ok = hexa.forward_legs(q[:, :6])
    assert ok.all()
    # FK from the home pose lands on the same assembly mode; positions to ~1e-10 mm
    np.testing.assert_allclose(back[:, :3], pts[:, :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(back[:, 3:], pts[:, 3:], rtol=0, atol=1e-11)
    np.testing.assert_array_equal(hexa.forward(q), pts[:, :3])


def _independent_fk(mech, q_row, dp_row, tool):
    """Perturbed FK by scipy least_squares on the leg equations, written from scratch."""
    d = dp_row.reshape(6, 7)
    b = mech.base_joints + d[:, 0:3]
    p = mech.platform_joints + d[:, 3:6]
    L = q_row[:6] + d[:, 6]
    pose0 = q_row[6:]

    def platform(v):
        R = Rotation.from_rotvec(v[3:]).as_matrix()
        return v[:3] - R @ tool, R

    def resid(v):
        o, R = platform(v)
        return np.linalg.norm(o + p @ R.T - b, axis=1) - L

    sol = least_squares(resid, pose0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    Rn = Rotation.from_rotvec(pose0[3:])
    rot = (Rotation.from_rotvec(sol.x[3:]) * Rn.inv()).as_rotvec()
    return sol.x[:3], rot, np.abs(resid(sol.x)).max()


def test_exact_fk_equals_independent_least_squares():
    tool = np.array([5.0, 8.0, 40.0])
    mech = GoughStewart(tool=tool)
    q = mech.inverse(poses(mech, 3, seed=8))
    rng = np.random.default_rng(2)
    dp = rng.normal(0.0, 0.2, (4, 42))
    pos, ok = mech.perturbed_position("closed-loop", q, dp)
    assert ok.all()
    for k in range(len(q)):
        for s in range(len(dp)):
            t, rot, res = _independent_fk(mech, q[k], dp[s], tool)
            assert res < 1e-10
            np.testing.assert_allclose(pos[:3, k, s], t, rtol=0, atol=1e-8)
            np.testing.assert_allclose(pos[3:, k, s], rot, rtol=0, atol=1e-10)


def test_linearisation_error_shrinks_quadratically(hexa):
    q = hexa.inverse(poses(hexa, 4, seed=9))
    J = hexa.jacobian("closed-loop", q)
    rng = np.random.default_rng(4)
    X = rng.normal(size=(64, 42))
    rem = []
    for s in (0.1, 0.01, 0.001):  # mm; remainders ~ s^2 / 300 mm, far above the 1e-13 floor
        e, ok = hexa.error("closed-loop", q, s * X)
        assert ok.all()
        lin = np.einsum("pks,ns->kpn", J, s * X)
        rem.append([np.abs(e[:3] - lin[:3]).max(), np.abs(e[3:] - lin[3:]).max()])
    rem = np.array(rem)
    ratios = rem[:-1] / rem[1:]
    # second order: a factor 10 in the tolerances gives a factor 100 (third-order terms: a few %)
    assert np.all((ratios > 80) & (ratios < 125)), ratios


def test_uniform_leg_extension_lifts_along_z_only(hexa):
    q = hexa.inverse(hexa.home_pose)
    J = hexa.jacobian("closed-loop", q)[0]
    lcols = [7 * i + 6 for i in range(6)]
    lift = J[:, lcols].sum(axis=1)
    # textbook: every leg has the same inclination u_z = home_z / L at home, so δz = δl / u_z
    L = q[0, 0]
    np.testing.assert_allclose(lift, [0, 0, L / DEFAULT_GEOMETRY["home_z"], 0, 0, 0], rtol=1e-12, atol=1e-13)
    # and the exact machine agrees: x, y and the rotation stay (numerically) zero
    e, ok = hexa.error("closed-loop", q, np.where(np.isin(np.arange(42), lcols), 0.5, 0.0)[None])
    assert ok.all()
    np.testing.assert_allclose(e[[0, 1, 3, 4, 5], 0, 0], 0.0, atol=1e-12)
    assert 0.5 * L / 250.0 * 0.999 < e[2, 0, 0] < 0.5 * L / 250.0 * 1.001


@pytest.mark.parametrize("pose", [None, (12.0, 0.0, 240.0, 0.0, 0.06, 0.0)])
def test_mirrored_sources_give_mirrored_columns(hexa, pose):
    pose = hexa.home_pose if pose is None else np.array(pose)
    J = hexa.jacobian("closed-loop", hexa.inverse(pose))[0]
    names = hexa.source_names
    col = {n: J[:, k] for k, n in enumerate(names)}
    sign = {"x": 1.0, "y": -1.0, "z": 1.0}
    for i, j in ((1, 6), (2, 5), (3, 4)):
        for kind in "bp":
            for c in "xyz":
                a, b = col[f"{kind}{i}{c}"], col[f"{kind}{j}{c}"]
                # position is a polar vector (mirrored), the rotation vector an axial one (−mirrored)
                np.testing.assert_allclose(b[:3], sign[c] * M @ a[:3], atol=1e-12)
                np.testing.assert_allclose(b[3:], -sign[c] * M @ a[3:], atol=1e-14)
        np.testing.assert_allclose(col[f"l{j}"][:3], M @ col[f"l{i}"][:3], atol=1e-12)
        np.testing.assert_allclose(col[f"l{j}"][3:], -M @ col[f"l{i}"][3:], atol=1e-14)


def test_explicit_joints_equal_radii_and_degrees(hexa):
    b, p = hexa.base_joints, hexa.platform_joints
    ang = np.degrees(np.arctan2(b[:, 1], b[:, 0])) % 360
    np.testing.assert_allclose(ang, DEFAULT_GEOMETRY["base_angles"], atol=1e-12)
    explicit = GoughStewart(base_joints=b, platform_joints=p, home_z=250.0)
    pts = poses(hexa, 3)
    np.testing.assert_allclose(explicit.inverse(pts), hexa.inverse(pts), rtol=0, atol=1e-12)
    np.testing.assert_allclose(explicit.jacobian("closed-loop", explicit.inverse(pts)),
                               hexa.jacobian("closed-loop", hexa.inverse(pts)), rtol=0, atol=1e-12)
    # without home_z the joints are their home positions and the platform frame sits at their centroid
    lifted = GoughStewart(base_joints=b, platform_joints=p + [0.0, 0.0, 250.0])
    np.testing.assert_allclose(lifted.home_pose, hexa.home_pose, rtol=0, atol=1e-12)
    assert lifted.geometry()["platform_centroid_z"] == 250.0
    np.testing.assert_allclose(lifted.inverse(pts), hexa.inverse(pts), rtol=0, atol=1e-11)
    shifted = GoughStewart(base_joints=b, platform_joints=p + [5.0, -3.0, 240.0])
    np.testing.assert_allclose(shifted.home_pose, [5.0, -3.0, 240.0, 0, 0, 0], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="not both"):
        GoughStewart(base_joints=b, platform_joints=p, base_radius=100.0)
    with pytest.raises(ValueError, match="6 finite"):
        GoughStewart(base_joints=b[:5], platform_joints=p)


def test_unreachable_pose_is_refused_with_its_name(hexa):
    pts = np.array([hexa.home_pose, hexa.home_pose + [0, 0, 200.0, 0, 0, 0]])
    with pytest.raises(UnreachableError, match=r"z=450 mm.*outside the stroke.*1 of 2 poses"):
        hexa.inverse(pts)


def test_singular_nominal_pose_is_refused_and_counted():
    # the classic singularity of a semi-regular 6-6 hexapod: platform turned 90° about z
    mech = GoughStewart(leg_limits=(1.0, 1000.0))
    q = mech.inverse([[0, 0, 250.0, 0, 0, np.pi / 2], mech.home_pose])
    with pytest.raises(SingularPoseError, match=r"singular at pose 0.*rz=90 deg.*1 of 2 poses"):
        mech.jacobian("closed-loop", q)
    rng = np.random.default_rng(0)
    pos, ok = mech.perturbed_position("closed-loop", q, rng.normal(0, 0.05, (16, 42)))
    assert not ok[0].any() and ok[1].all()
    assert np.isnan(pos[:, 0]).all() and np.isfinite(pos[:, 1]).all()
    assert sum(mech.last_status.values()) == 32 and mech.last_status["assembled"] == 16


def test_unassemblable_samples_are_flagged_and_counted(hexa):
    q = hexa.inverse(poses(hexa, 2))
    dp = np.zeros((5, 42))
    dp[1, 6] = 2000.0  # leg 1 two metres longer: the other five legs cannot follow
    dp[2, 6] = -250.0  # leg 1 nearly zero
    dp[3] = np.random.default_rng(1).normal(0, 0.1, 42)
    dp[4, 6] = 60.0  # 60 mm: closes, but far beyond any credible error (another mode / jump)
    pos, ok = hexa.perturbed_position("closed-loop", q, dp)
    assert ok[:, [0, 3]].all() and not ok[:, [1, 2, 4]].any()
    assert np.isnan(pos[:, ~ok]).all() and np.isfinite(pos[:, ok]).all()
    st = hexa.last_status
    assert st["assembled"] == 4 and sum(st.values()) == 10


def test_block_size_does_not_change_a_bit(hexa):
    q = hexa.inverse(poses(hexa, 7))
    dp = np.random.default_rng(6).normal(0, 0.05, (300, 42))
    a, oka = hexa.perturbed_position("closed-loop", q, dp, compiled=False)
    b, okb = hexa.perturbed_position("closed-loop", q, dp, block=64, compiled=False)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(oka, okb)


def test_throughput_is_reported(hexa, capsys):
    q = hexa.inverse(poses(hexa, 20))
    dp = np.random.default_rng(7).normal(0, 0.02, (1024, 42))
    hexa.perturbed_position("closed-loop", q[:1], dp[:8])
    t = time.perf_counter()
    _, ok = hexa.perturbed_position("closed-loop", q, dp)
    dt = time.perf_counter() - t
    assert ok.all()
    with capsys.disabled():
        print(f"\n[gough-stewart] exact FK: {q.shape[0] * dp.shape[0] / dt:,.0f} evaluations/s "
              f"({q.shape[0]} poses x {dp.shape[0]} samples in {dt:.3f} s)")


def test_orientation_rows_are_base_rotation_error(hexa):
    """The direct small-angle log used for speed equals base.rotation_error on perturbed machines."""
    from kinsens.mechanisms.base import rotation_error
    from kinsens.mechanisms.closure import so3_exp, so3_log

    w = np.random.default_rng(9).normal(size=(200, 3)) * np.logspace(-9, -1, 200)[:, None]
    Rn = so3_exp(np.random.default_rng(10).normal(size=(200, 3)))
    Rp = np.einsum("nij,njk->nik", so3_exp(w), Rn)
    np.testing.assert_allclose(so3_log(so3_exp(w)), w, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(so3_log(np.einsum("nij,nkj->nik", Rp, Rn)), rotation_error(Rp, Rn),
                               rtol=0, atol=2e-16)
    np.testing.assert_array_equal(so3_log(np.eye(3)), np.zeros(3))
