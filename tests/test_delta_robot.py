"""Delta robot: closed-form FK, IK round trips, independent FK, IFT Jacobian, symmetry, outcomes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from kinsens.mechanisms import MECHANISMS, SingularPoseError, UnreachableError
from kinsens.mechanisms.closure import solve_closure
from kinsens.mechanisms.delta_robot import Delta

M = np.diag([1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def delta():
    return Delta()


def points(mech, n, seed=1, r=60.0, dz=50.0):
    rng = np.random.default_rng(seed)
    return mech.home_point + np.column_stack([rng.uniform(-r, r, n), rng.uniform(-r, r, n), rng.uniform(-dz, dz, n)])


def scales(mech):
    """Typical tolerance per source: 0.1 mm for lengths, 0.1 mrad for angles."""
    return np.where(mech.groups == "linear", 0.1, 1e-4)


def test_registered_with_closed_loop_only(delta):
    assert MECHANISMS["delta"] is Delta
    assert Delta.models == ("closed-loop",)
    assert delta.outputs == ("x", "y", "z") and delta.n_sources == 18
    assert delta.source_names[:6] == ("rb1", "rp1", "La1", "Lb1", "theta1", "alpha1")
    with pytest.raises(ValueError, match="chain-sum model is not defined for delta"):
        delta.perturbed_position("chain-sum", delta.example_poses(), np.zeros((1, 18)))


def test_describe_names_every_dimension(delta):
    """The mechanism line of the report: leg angles named where they are not the symmetric default."""
    assert "leg_angles" not in delta.describe()
    d = Delta(leg_angles=(5.0, 118.0, 244.0)).describe()
    assert d.endswith("leg_angles=[5, 118, 244])")


@pytest.mark.parametrize("kw", [{}, {"base_radius": 200.0, "platform_radius": 45.0, "arm": 180.0,
                                      "forearm": 420.0, "leg_angles": (5.0, 118.0, 244.0)}])
def test_jacobian_equals_central_differences(kw):
    mech = Delta(**kw)
    q = mech.inverse(points(mech, 8))
    J = mech.jacobian("closed-loop", q)
    h = np.where(mech.groups == "linear", 1e-4, 1e-6)
    ep, okp = mech.error("closed-loop", q, np.diag(h))
    em, okm = mech.error("closed-loop", q, -np.diag(h))
    assert okp.all() and okm.all()
    Jfd = ((ep - em) / (2 * h)).transpose(1, 0, 2)
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-7 * np.abs(J).max())


def test_ik_round_trip(delta):
    pts = points(delta, 50, seed=2)
    q = delta.inverse(pts)
    # coordinates ~200 mm: closed forms agree to a few hundred ulps
    np.testing.assert_allclose(delta.forward(q), pts, rtol=0, atol=1e-10)
    np.testing.assert_allclose(delta.inverse(delta.forward(q)), q, rtol=0, atol=1e-12)
    # elbows outwards: every elbow is farther from the axis than its motor
    assert np.all(np.cos(q) > 0)


def _independent_fk(mech, theta, dp_row, start):
    """The perturbed closure solved by least_squares, written from the sketch, not the module."""
    g = mech.geometry()
    T0 = start
    rows = dp_row.reshape(3, 6)

    def resid(T):
        out = []
        for i in range(3):
            drb, drp, dLa, dLb, dth, dal = rows[i]
            a0 = np.radians(g[f"leg_angle{i + 1}_deg"])
            a = a0 + dal
            La = g["arm"] + dLa
            th = theta[i] + dth
            elbow = np.array([(g["base_radius"] + drb + La * np.cos(th)) * np.cos(a),
                              (g["base_radius"] + drb + La * np.cos(th)) * np.sin(a),
                              -La * np.sin(th)])
            joint = T + (g["platform_radius"] + drp) * np.array([np.cos(a0), np.sin(a0), 0.0])
            out.append(np.linalg.norm(joint - elbow) - (g["forearm"] + dLb))
        return np.array(out)

    sol = least_squares(resid, T0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    return sol.x, np.abs(resid(sol.x)).max()


def test_closed_form_equals_independent_least_squares(delta):
    q = delta.inverse(points(delta, 4, seed=3))
    rng = np.random.default_rng(5)
    dp = rng.normal(size=(5, 18)) * scales(delta) * 3
    pos, ok = delta.perturbed_position("closed-loop", q, dp)
    assert ok.all()
    T0 = delta.forward(q)
    for k in range(len(q)):
        for s in range(len(dp)):
            T, res = _independent_fk(delta, q[k], dp[s], T0[k])
            assert res < 1e-10
            np.testing.assert_allclose(pos[:, k, s], T, rtol=0, atol=1e-8)


class _SphereProblem:
    """The three forearm spheres through the generic solver: |T − C_i| − Lb_i = 0."""

    def __init__(self, C, Lb, x0):
        self.C, self.Lb, self.x0 = C, Lb, x0

    def residual(self, x, rows, jac):
        sl = slice(None) if rows is None else rows
        w = x[:, None, :] - self.C[sl]
        n = np.linalg.norm(w, axis=-1)
        phi = n - self.Lb[sl]
        return (phi, w / n[..., None]) if jac else phi

    def retract(self, x, dx):
        return x + dx

    def displacement(self, x, rows):
        return np.linalg.norm(x - self.x0[rows], axis=1), np.zeros(len(rows))


def test_closed_form_equals_generic_solver(delta):
    q = delta.inverse(points(delta, 6, seed=4))
    dp = np.random.default_rng(6).normal(size=(200, 18)) * scales(delta)
    pos, ok = delta.perturbed_position("closed-loop", q, dp)
    P, n = len(q), len(dp)
    par = delta._leg[None, None] + dp.reshape(1, n, 3, 6)
    C, Lb = delta._centres(q[:, None, :], par)
    x0 = np.repeat(delta.forward(q), n, axis=0)
    C0 = delta._centres(q, delta._leg)[0]
    w0 = delta.forward(q)[:, None, :] - C0
    J0 = w0 / np.linalg.norm(w0, axis=-1, keepdims=True)
    res = solve_closure(_SphereProblem(C.reshape(-1, 3, 3), np.broadcast_to(Lb, (P, n, 3)).reshape(-1, 3), x0),
                        x0, J0, np.repeat(np.arange(P), n), max_position=50.0)
    assert ok.all() and res.ok.all()
    np.testing.assert_allclose(res.x.reshape(P, n, 3).transpose(2, 0, 1), pos, rtol=0, atol=1e-9)


def test_linearisation_error_shrinks_quadratically(delta):
    q = delta.inverse(points(delta, 5, seed=7))
    J = delta.jacobian("closed-loop", q)
    X = np.random.default_rng(8).normal(size=(64, 18)) * scales(delta)
    rem = []
    for s in (1.0, 0.1, 0.01):  # remainders ~1e-4 .. 1e-8 mm, far above rounding (~1e-13 mm)
        e, ok = delta.error("closed-loop", q, s * X)
        assert ok.all()
        rem.append(np.abs(e - np.einsum("pks,ns->kpn", J, s * X)).max())
    ratios = np.array(rem[:-1]) / np.array(rem[1:])
    assert np.all((ratios > 80) & (ratios < 125)), ratios


def test_threefold_and_mirror_symmetry_at_the_axis(delta):
    J = delta.jacobian("closed-loop", delta.inverse(delta.home_point))[0]
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    leg = [J[:, 6 * i:6 * i + 6] for i in range(3)]
    np.testing.assert_allclose(leg[1], Rz @ leg[0], atol=1e-12 * np.abs(J).max())
    np.testing.assert_allclose(leg[2], Rz @ leg[1], atol=1e-12 * np.abs(J).max())
    # the mirror y -> -y keeps leg 1 and swaps legs 2 and 3; alpha (a rotation about z) changes sign
    sign = np.array([1, 1, 1, 1, 1, -1.0])
    np.testing.assert_allclose(leg[0] * sign, M @ leg[0], atol=1e-12 * np.abs(J).max())
    np.testing.assert_allclose(leg[2] * sign, M @ leg[1], atol=1e-12 * np.abs(J).max())


def test_unreachable_point_is_refused_with_its_name(delta):
    with pytest.raises(UnreachableError, match=r"z=-600 mm\) is unreachable by leg 1.*1 of 2 points"):
        delta.inverse([delta.home_point, [0.0, 0.0, -600.0]])


def test_singular_nominal_pose_is_refused():
    # rb − rp + La = Lb: at T = 0 with the arms horizontal the three forearms lie in one plane
    mech = Delta(base_radius=200.0, platform_radius=50.0, arm=100.0, forearm=250.0)
    q = mech.inverse([[0.0, 0.0, 0.0], [0.0, 0.0, -150.0]])
    with pytest.raises(SingularPoseError, match=r"singular at pose 0 \(theta=\(0, 0, 0\) deg\).*1 of 2 poses"):
        mech.jacobian("closed-loop", q)
    assert np.isfinite(mech.jacobian("closed-loop", q[1:])).all()


def test_unassemblable_samples_are_flagged_and_counted(delta):
    q = delta.inverse(points(delta, 3))
    dp = np.zeros((4, 18))
    dp[1, 3] = -200.0  # forearm 1 too short to reach the others' spheres
    dp[2] = np.random.default_rng(0).normal(size=18) * scales(delta)
    dp[3, 9] = 500.0  # forearm 2 far too long
    pos, ok = delta.perturbed_position("closed-loop", q, dp)
    assert ok[:, [0, 2]].all() and not ok[:, [1, 3]].any()
    assert np.isnan(pos[:, ~ok]).all() and np.isfinite(pos[:, ok]).all()
    assert int((~ok).sum()) == 6


def test_the_unpublished_geometry_note_is_for_the_default_dimensions_only(tmp_path):
    """A Delta built with the study's own dimensions is not told that they are kinsens' representative default
    (new-user review); the default instance still is."""
    from kinsens.mechanisms import MECHANISMS

    cls = MECHANISMS["delta"]
    assert cls().default_geometry_inferred
    assert not cls(arm=120.0).default_geometry_inferred
