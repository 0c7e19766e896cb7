"""SerialDH: standard DH serial arms (planar 3R, Puma 560), FK and error Jacobian."""

import math

import numpy as np
import pytest

from kinsens.mechanisms.base import MODELS
from kinsens.mechanisms.serial_dh import PRESETS, SerialDH

# a SCARA-like arm with a prismatic joint (Adept Cobra 600 geometry, Corke's table)
SCARA_DH = [[325.0, 0.0, 387.0, 0.0], [275.0, math.pi, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
SCARA_LIMITS = [(-50 * math.pi / 180, 50 * math.pi / 180), (-88 * math.pi / 180, 88 * math.pi / 180),
                (0.0, 210.0), (-math.pi, math.pi)]


def _scara():
    return SerialDH(dh=SCARA_DH, joint_types="RRPR", joint_limits=SCARA_LIMITS, name="scara")


def _dh_matrix(a, alpha, d, theta):
    """Independent 4x4 standard DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    Rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    Tz = np.eye(4)
    Tz[2, 3] = d
    Tx = np.eye(4)
    Tx[0, 3] = a
    Rx = np.array([[1.0, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
    return Rz @ Tz @ Tx @ Rx


def _fk_matrices(dh, types, q):
    T = np.eye(4)
    for (a, alpha, d, theta), t, qj in zip(dh, types, q):
        if t == "R":
            theta = theta + qj
        else:
            d = d + qj
        T = T @ _dh_matrix(a, alpha, d, theta)
    return T[:3, 3]


def _fd_jacobian(mech, model, q, h_lin=1e-3, h_ang=1e-6):
    n = mech.n_sources
    h = np.where(mech.groups == "linear", h_lin, h_ang)
    dp = np.vstack([np.diag(h), -np.diag(h)])
    e, ok = mech.error(model, q, dp)
    assert ok.all()
    return np.moveaxis((e[:, :, :n] - e[:, :, n:]) / (2 * h), 0, 1)


ARMS = {"planar3r": lambda: SerialDH(preset="planar3r"),
        "puma560": lambda: SerialDH(preset="puma560"),
        "scara": _scara}


def test_meta_and_presets():
    p = SerialDH(preset="puma560")
    assert set(PRESETS) >= {"planar3r", "puma560"}
    assert p.outputs == ("x", "y", "z") and p.task_space is False
    assert p.joint_names == ("q1", "q2", "q3", "q4", "q5", "q6")
    assert p.source_names[:8] == ("a1", "d1", "alpha1", "theta1", "a2", "d2", "alpha2", "theta2")
    assert p.n_sources == 24
    assert list(p.groups[:4]) == ["linear", "linear", "angular", "angular"]
    np.testing.assert_allclose(p.dh[:, 0], [0, 431.8, 20.3, 0, 0, 0])
    np.testing.assert_allclose(p.dh[:, 2], [0, 0, 150.05, 431.8, 0, 0])
    np.testing.assert_allclose(p.dh[:, 1], [np.pi / 2, 0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0])
    np.testing.assert_allclose(np.degrees(p.joint_limits),
                               [[-160, 160], [-110, 110], [-135, 135], [-266, 266], [-100, 100], [-266, 266]])
    assert p.geometry()["a2"] == 431.8 and p.geometry()["d3"] == 150.05
    assert "puma560" in p.describe()
    # the construction paths agree
    for other in (SerialDH(preset="puma560"), SerialDH(preset="puma560", name="puma560"),
                  SerialDH(dh=PRESETS["puma560"]["dh"], joint_limits=PRESETS["puma560"]["joint_limits"])):
        np.testing.assert_array_equal(other.dh, p.dh)  # same code path (or ints/bools): bit-identical
        np.testing.assert_array_equal(other.joint_limits, p.joint_limits)  # same code path (or ints/bools): bit-identical
    # overrides of a preset
    assert SerialDH(preset="planar3r", joint_limits=[(-1, 1)] * 3).joint_limits[0, 1] == 1.0


def test_puma560_fk_hand_derived():
    """q = 0: p = (a2 + a3, -d3, d4); qs (stretched): (a2 + d4, -d3, -a3); qr (up): (a3, -d3, a2 + d4)."""
    p = SerialDH(preset="puma560")
    a2, a3, d3, d4 = 431.8, 20.3, 150.05, 431.8
    q = np.array([[0, 0, 0, 0, 0, 0], [0, 0, -np.pi / 2, 0, 0, 0], [0, np.pi / 2, -np.pi / 2, 0, 0, 0]])
    expected = [[a2 + a3, -d3, d4], [a2 + d4, -d3, -a3], [a3, -d3, a2 + d4]]
    np.testing.assert_allclose(p.forward(q), expected, atol=1e-9)
    np.testing.assert_allclose(p.forward(q[0]), [[452.1, -150.05, 431.8]], atol=1e-9)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_fk_vs_independent_matrix_product(arm):
    mech = ARMS[arm]()
    q = mech.sample_poses(30, seed=4)
    expected = np.array([_fk_matrices(mech.dh, mech.joint_types, row) for row in q])
    np.testing.assert_allclose(mech.forward(q), expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(mech.forward(np.zeros(mech.n_joints))[0],
                               _fk_matrices(mech.dh, mech.joint_types, np.zeros(mech.n_joints)), atol=1e-9)


def test_planar3r_closed_form():
    p = SerialDH(preset="planar3r")
    q = p.sample_poses(40, seed=9)
    a = np.array([300.0, 250.0, 150.0])
    cum = np.cumsum(q, axis=1)
    fk = p.forward(q)
    np.testing.assert_allclose(fk[:, 0], (a * np.cos(cum)).sum(1), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fk[:, 1], (a * np.sin(cum)).sum(1), rtol=1e-12, atol=1e-9)
    assert np.all(fk[:, 2] == 0.0)
    np.testing.assert_allclose(p.forward(np.zeros(3))[0], [700.0, 0.0, 0.0])


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_jacobian_vs_central_differences(arm, model):
    mech = ARMS[arm]()
    q = mech.sample_poses(20, seed=13)
    J = mech.jacobian(model, q)
    assert J.shape == (20, 3, 4 * mech.n_joints)
    Jfd = _fd_jacobian(mech, model, q)
    scale = np.abs(J).max()
    np.testing.assert_allclose(Jfd, J, rtol=1e-6, atol=1e-6 * scale)
    assert np.all(np.linalg.norm(Jfd - J, axis=(1, 2)) <= 1e-6 * np.linalg.norm(J, axis=(1, 2)))


def test_jacobian_known_columns():
    """Linear columns are unit vectors; theta1 of planar 3R is (-y, x, 0)."""
    p = SerialDH(preset="planar3r")
    q = p.sample_poses(10, seed=1)
    J = p.jacobian("chain-sum", q)
    np.testing.assert_allclose(np.linalg.norm(J[:, :, 0::4], axis=1), 1.0, rtol=1e-12)  # a_j
    np.testing.assert_allclose(np.linalg.norm(J[:, :, 1::4], axis=1), 1.0, rtol=1e-12)  # d_j
    fk = p.forward(q)
    np.testing.assert_allclose(J[:, :, 3], np.stack([-fk[:, 1], fk[:, 0], 0 * fk[:, 0]], -1), atol=1e-9)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("arm", sorted(ARMS))
def test_zero_dp_gives_exactly_zero_error(arm, model):
    mech = ARMS[arm]()
    q = mech.sample_poses(6, seed=21)
    e, ok = mech.error(model, q, np.zeros((11, mech.n_sources)))
    assert e.shape == (3, 6, 11) and ok.shape == (6, 11) and ok.all()
    assert np.all(e == 0.0)


@pytest.mark.parametrize("arm", sorted(ARMS))
def test_models_coincide_and_perturbation_is_exact(arm):
    mech = ARMS[arm]()
    q = mech.sample_poses(5, seed=6)
    scale = np.where(mech.groups == "linear", 0.1, 1e-3)
    dp = np.random.default_rng(3).normal(scale=scale, size=(7, mech.n_sources))
    a, ok_a = mech.perturbed_position("chain-sum", q, dp)
    b, ok_b = mech.perturbed_position("closed-loop", q, dp)
    np.testing.assert_array_equal(a, b)  # same code path (or ints/bools): bit-identical
    np.testing.assert_array_equal(mech.jacobian("chain-sum", q), mech.jacobian("closed-loop", q))  # same code path (or ints/bools): bit-identical
    assert ok_a.all() and ok_b.all() and a.shape == (3, 5, 7) and a.flags.c_contiguous
    # perturbed arm = nominal FK of the perturbed DH table (independent 4x4 product)
    for s in range(dp.shape[0]):
        dh = mech.dh + dp[s].reshape(-1, 4)[:, [0, 2, 1, 3]]  # sources (a, d, alpha, theta) -> dh columns
        for k in range(q.shape[0]):
            np.testing.assert_allclose(a[:, k, s], _fk_matrices(dh, mech.joint_types, q[k]),
                                       rtol=1e-12, atol=1e-9)


def test_sample_grid_and_limits():
    p = SerialDH(preset="puma560")
    q = p.sample_poses(500, seed=7)
    np.testing.assert_array_equal(q, p.sample_poses(500, seed=7))  # same code path (or ints/bools): bit-identical
    lim = p.joint_limits
    assert q.shape == (500, 6) and np.all((q >= lim[:, 0]) & (q <= lim[:, 1]))
    assert p.limit_violations(q) == [""] * 500
    assert "q1 = 170.00 deg outside [-160, 160] deg" in p.limit_violations(np.radians([[170, 0, 0, 0, 0, 0]]))[0]
    g = p.grid_poses(3)
    assert g.shape == (3**6, 6)
    np.testing.assert_allclose(g[0], lim[:, 0])
    np.testing.assert_allclose(g[-1], lim[:, 1])
    s = _scara()
    assert "q3 = 300 mm outside [0, 210] mm" in s.limit_violations([[0, 0, 300, 0]])[0]
    assert s.grid_poses(2).shape == (16, 4)
    with pytest.raises(ValueError, match="sample_poses for large pose sets"):
        p.grid_poses(11)
    with pytest.raises(ValueError, match="The 'n_per_joint' parameter of SerialDH.grid_poses"):
        p.grid_poses(0)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"The 'dh' parameter of SerialDH must be a non-empty list of rows "
                                         r"\[a_mm, alpha_rad, d_mm, theta_offset_rad\].*Got shape \(2, 3\)"):
        SerialDH(dh=[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="The 'dh' parameter of SerialDH must be a non-empty"):
        SerialDH(dh=[])
    with pytest.raises(ValueError, match="The 'dh' parameter of SerialDH must be a non-empty"):
        SerialDH(dh=[[1.0, 0.0, 0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="The 'dh' parameter of SerialDH must hold finite numbers"):
        SerialDH(dh=[[1.0, 0.0, float("nan"), 0.0]])
    with pytest.raises(ValueError, match="The 'dh' parameter of SerialDH must be given"):
        SerialDH()
    # negative a and d are legal DH values
    assert SerialDH(dh=[[-100.0, 0.0, -5.0, 0.0]]).forward([[0.0]])[0, 0] == -100.0
    with pytest.raises(ValueError, match="The 'joint_types' parameter of SerialDH must be 2 letters"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_types="RRR")
    with pytest.raises(ValueError, match="The 'joint_types' parameter of SerialDH must be 2 letters"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_types="RX")
    with pytest.raises(TypeError, match="The 'joint_types' parameter of SerialDH must be a str"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_types=["R", "R"])
    with pytest.raises(ValueError, match="The 'joint_limits' parameter of SerialDH must be given"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_types="RP")
    with pytest.raises(ValueError, match=r"The 'joint_limits' parameter of SerialDH must be a list of 2 "
                                         r"\(lo, hi\) pairs.*Got shape \(1, 2\)"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_limits=[(0, 1)])
    with pytest.raises(ValueError, match="The 'joint_limits' parameter of SerialDH must hold finite pairs with lo < hi"):
        SerialDH(dh=[[1.0, 0, 0, 0]] * 2, joint_limits=[(0, 1), (1, 0)])
    with pytest.raises(ValueError, match="The 'preset' parameter of SerialDH must be one of 'planar3r', 'puma560'"):
        SerialDH(preset="kuka")
    with pytest.raises(ValueError, match="The 'preset' parameter of SerialDH must be one of"):
        SerialDH(preset="kuka")
    p = SerialDH(preset="planar3r")
    with pytest.raises(ValueError, match=r"The 'q' parameter of serial-dh must have shape \(n_poses, 3\)"):
        p.forward(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"The 'dp' parameter of serial-dh must have shape \(n_samples, 12\)"):
        p.perturbed_position("chain-sum", np.zeros((1, 3)), np.zeros((1, 10)))
    with pytest.raises(ValueError, match="The 'model' parameter of SerialDH.perturbed_position must be one of"):
        p.perturbed_position("exact", np.zeros((1, 3)), np.zeros((1, 12)))


def test_poses_csv_sets_a_reported_pose_on_the_arm_again():
    """poses.csv of a joint-space study: its joint columns (deg), put back through the arm's forward kinematics,
    give its task columns (the tool position the other CSVs report for that label), for every workspace pose and
    representative point."""
    from pathlib import Path

    from kinsens.pipeline import prepare
    from kinsens.study.spec import load_study

    ctx = prepare(load_study(Path(__file__).resolve().parents[1] / "studies" / "puma560.toml"))
    f, mech = ctx.frames["poses"], ctx.mechanism
    assert list(f["pose"]) == list(ctx.workspace.labels) + list(ctx.points.labels)
    assert list(f["set"].unique()) == ["workspace", "points"]
    qcols = [f"q_{j}_deg" for j in mech.joint_names]
    assert [c for c in f.columns if c.startswith("q_")] == qcols
    q = np.radians(f[qcols].to_numpy(dtype=float))
    pos, ok = mech.perturbed_position("chain-sum", q, np.zeros((1, mech.n_sources)))
    assert ok.all()
    np.testing.assert_allclose(pos[:, :, 0].T, f[["x_mm", "y_mm", "z_mm"]].to_numpy(dtype=float), rtol=0, atol=1e-9)
