"""3-RPR planar machine: Jacobians, IK round trips, independent FK, symmetry, singularity, outcomes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from kinsens.mechanisms import MECHANISMS, SingularPoseError, UnreachableError
from kinsens.mechanisms.rpr3 import RPR3

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rpr():
    return RPR3()


def poses(mech, n, seed=1, r=40.0, phi_deg=(20.0, 40.0)):
    rng = np.random.default_rng(seed)
    pts = np.tile(mech.home_pose, (n, 1))
    pts[:, :2] += rng.uniform(-r, r, (n, 2))
    pts[:, 2] = np.radians(rng.uniform(*phi_deg, n))
    return pts


def test_registered_with_groups(rpr):
    assert MECHANISMS["3-rpr"] is RPR3 and RPR3.models == ("closed-loop",)
    pos, rot = rpr.output_groups
    assert (pos.outputs, pos.unit, pos.norm, pos.joint) == (("x", "y"), "mm", "norm", "xy")
    assert (rot.outputs, rot.unit, rot.norm, rot.joint) == (("phi",), "rad", "rot_norm", "rot")
    assert rpr.n_sources == 15 and rpr.source_names[:5] == ("a1x", "a1y", "b1x", "b1y", "l1")


def test_jacobian_equals_central_differences(rpr):
    q = rpr.inverse(poses(rpr, 8))
    J = rpr.jacobian("closed-loop", q)
    h = 1e-4
    ep, okp = rpr.error("closed-loop", q, h * np.eye(15))
    em, okm = rpr.error("closed-loop", q, -h * np.eye(15))
    assert okp.all() and okm.all()
    Jfd = ((ep - em) / (2 * h)).transpose(1, 0, 2)
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-7 * np.abs(J).max())


def _independent_fk(mech, legs, dp_row, start):
    """least_squares on the leg equations, written from the module doc."""
    g = mech.geometry()
    d = dp_row.reshape(3, 5)
    a = np.array([[g[f"a{i}x"], g[f"a{i}y"]] for i in (1, 2, 3)]) + d[:, 0:2]
    b = np.array([[g[f"b{i}x"], g[f"b{i}y"]] for i in (1, 2, 3)]) + d[:, 2:4]
    L = legs + d[:, 4]

    def resid(v):
        R = np.array([[np.cos(v[2]), -np.sin(v[2])], [np.sin(v[2]), np.cos(v[2])]])
        return np.linalg.norm(v[:2] + b @ R.T - a, axis=1) - L

    sol = least_squares(resid, start, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    return sol.x, np.abs(resid(sol.x)).max()


def test_ik_round_trip_and_solver_from_an_offset_start(rpr):
    pts = poses(rpr, 12, seed=2)
    q = rpr.inverse(pts)
    for k in range(len(q)):
        x, res = _independent_fk(rpr, q[k, :3], np.zeros(15), pts[k] + [3.0, -2.0, 0.02])
        assert res < 1e-10
        np.testing.assert_allclose(x[:2], pts[k, :2], rtol=0, atol=1e-9)
        np.testing.assert_allclose(x[2], pts[k, 2], rtol=0, atol=1e-11)
    # the generic solver started 3 mm / 1 deg away converges back onto the pose of the legs
    q_off = q.copy()
    q_off[:, 3:] += [3.0, -2.0, 0.02]
    pos, ok = rpr.perturbed_position("closed-loop", q_off, np.zeros((1, 15)))
    assert ok.all()
    np.testing.assert_allclose(pos[:2, :, 0].T, pts[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pos[2, :, 0], pts[:, 2] - q_off[:, 5], rtol=0, atol=1e-11)


def test_exact_fk_equals_independent_least_squares(rpr):
    q = rpr.inverse(poses(rpr, 4, seed=3))
    dp = np.random.default_rng(4).normal(0.0, 0.2, (5, 15))
    pos, ok = rpr.perturbed_position("closed-loop", q, dp)
    assert ok.all()
    for k in range(len(q)):
        for s in range(len(dp)):
            x, res = _independent_fk(rpr, q[k, :3], dp[s], q[k, 3:])
            assert res < 1e-10
            np.testing.assert_allclose(pos[:2, k, s], x[:2], rtol=0, atol=1e-8)
            np.testing.assert_allclose(pos[2, k, s], x[2] - q[k, 5], rtol=0, atol=1e-10)


def test_linearisation_error_shrinks_quadratically(rpr):
    q = rpr.inverse(poses(rpr, 5, seed=5))
    J = rpr.jacobian("closed-loop", q)
    X = np.random.default_rng(6).normal(size=(64, 15))
    rem = []
    for s in (0.1, 0.01, 0.001):
        e, ok = rpr.error("closed-loop", q, s * X)
        assert ok.all()
        lin = np.einsum("pks,ns->kpn", J, s * X)
        rem.append([np.abs(e[:2] - lin[:2]).max(), np.abs(e[2] - lin[2]).max()])
    rem = np.array(rem)
    ratios = rem[:-1] / rem[1:]
    assert np.all((ratios > 80) & (ratios < 125)), ratios


def test_threefold_symmetry_at_home(rpr):
    J = rpr.jacobian("closed-loop", rpr.inverse(rpr.home_pose))[0]
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    Rz = np.array([[c, -s], [s, c]])
    S = np.eye(3)
    S[:2, :2] = Rz  # outputs: x, y turn, phi does not
    T = np.eye(5)
    T[0:2, 0:2] = Rz  # sources: (ax, ay) and (bx, by) turn, l does not
    T[2:4, 2:4] = Rz
    leg = [J[:, 5 * i:5 * i + 5] for i in range(3)]
    for i in (0, 1):
        np.testing.assert_allclose(leg[i + 1], S @ leg[i] @ np.linalg.inv(T), atol=1e-12 * np.abs(J).max())


@pytest.mark.parametrize("phi_deg", [0.0, 180.0])
def test_singular_nominal_pose_is_refused(phi_deg):
    # similar triangles: homothetic at phi = 0 and 180 deg -> concurrent legs, for any position
    rpr = RPR3(leg_limits=(1.0, 1000.0))
    pts = np.array([rpr.home_pose, [210.0, 100.0, np.radians(phi_deg)]])
    q = rpr.inverse(pts)
    with pytest.raises(SingularPoseError, match=rf"singular at pose 1 \(x=210 mm, y=100 mm, phi={phi_deg:g} deg\)"):
        rpr.jacobian("closed-loop", q)
    # the perturbed machines at that pose are counted as failures, never silent NaN
    pos, ok = rpr.perturbed_position("closed-loop", q, np.random.default_rng(0).normal(0, 0.05, (8, 15)))
    assert ok[0].all() and not ok[1].any() and np.isnan(pos[:, 1]).all() and np.isfinite(pos[:, 0]).all()
    assert rpr.last_status["assembled"] == 8 and sum(rpr.last_status.values()) == 16


def test_unreachable_pose_is_refused_with_its_name(rpr):
    with pytest.raises(UnreachableError, match=r"x=900 mm.*outside the stroke.*1 of 2 poses"):
        rpr.inverse([rpr.home_pose, [900.0, 0.0, 0.5]])


def test_unassemblable_samples_are_flagged_and_counted(rpr):
    q = rpr.inverse(poses(rpr, 3))
    dp = np.zeros((4, 15))
    dp[1, 4] = 800.0  # leg 1 far too long for the other two
    dp[2] = np.random.default_rng(1).normal(0, 0.1, 15)
    dp[3, 9] = 80.0  # leg 2 +80 mm: closes, but far from the nominal pose
    pos, ok = rpr.perturbed_position("closed-loop", q, dp)
    assert ok[:, [0, 2]].all() and not ok[:, [1, 3]].any()
    assert np.isnan(pos[:, ~ok]).all() and np.isfinite(pos[:, ok]).all()
    assert rpr.last_status["assembled"] == 6 and sum(rpr.last_status.values()) == 12


def test_block_size_does_not_change_a_bit(rpr):
    q = rpr.inverse(poses(rpr, 5))
    dp = np.random.default_rng(2).normal(0, 0.05, (200, 15))
    a, oka = rpr.perturbed_position("closed-loop", q, dp)
    b, okb = rpr.perturbed_position("closed-loop", q, dp, block=50)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(oka, okb)


_NEAR_SINGULAR = """
[study]
name = "rpr_near_singular"

[mechanism]
type = "3-rpr"

[workspace]
x = [150.0, 250.0]
y = [80.0, 150.0]
phi = {phi}
grid = [2, 2]

[points]
samples = 2

[tolerances]
linear = 0.05
angular = 0.0

[analysis]
methods = ["sobol"]
samples = 64
bootstrap = 10
convergence = true

[design]
vital = ["l1", "l2", "l3"]
spec_mm = 0.2
mc_samples = 64
"""


def test_a_singular_nominal_pose_is_refused_by_the_run_and_the_dry_run(tmp_path, capsys):
    """phi = 0 puts the default 3-RPR on its singular orientation: one clean line naming [workspace], exit 2, the
    same for --dry-run (the check is in prepare), nothing written."""
    from kinsens.cli import main

    study = tmp_path / "s.toml"
    study.write_text(_NEAR_SINGULAR.format(phi=0.0))
    for extra in ((), ("--dry-run",)):
        assert main(["run", str(study), "--out", str(tmp_path / "o"), "--quiet", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"kinsens: error: {study}: [workspace] has a singular pose"), err
        assert "reciprocal condition number" in err[0]
    assert not (tmp_path / "o").exists()


def test_machines_that_cannot_assemble_at_every_pose_are_said_first(tmp_path, recwarn):
    """phi = 0.5 deg: half the sampled machines cross the singularity and fail to assemble at every pose, so no
    Monte-Carlo index is defined. The run completes (no figure or report step trips over the NaNs, no warning),
    and the answer says so first."""
    from kinsens.pipeline import run_study
    from kinsens.study.spec import load_study

    study = tmp_path / "s.toml"
    study.write_text(_NEAR_SINGULAR.format(phi=0.5))
    ctx = run_study(load_study(study), out=tmp_path / "o", n_jobs=1)
    e = ctx.frames["errors"]
    assert (e["n_failed"] > 0).all() and ctx.frames["gsa"].query("method == 'sobol'")["value"].isna().all()
    answer = (tmp_path / "o" / "summary.md").read_text(encoding="utf-8").split("## The answer", 1)[1].strip()
    assert answer.startswith("On the closed-loop model ") and "cannot assemble, at every one of its 4 " in answer
    assert "so none is defined here" in answer
    assert "fig_convergence.png" not in {p.name for p in (tmp_path / "o").iterdir()}
    assert "no Sobol index is defined at any N" in (tmp_path / "o" / "report.html").read_text(encoding="utf-8")
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in recwarn]


def test_the_angular_tolerance_key_applies_only_where_there_are_angular_sources(tmp_path):
    """The 3-RPR has linear sources only: [tolerances] angular may be left out (or 0); a non-zero value is
    refused, naming the key and the sources, instead of being ignored. PAR2 (angular sources) still needs it."""
    from kinsens._validation import StudyError
    from kinsens.study.spec import load_study

    base = _NEAR_SINGULAR.format(phi=5.0)
    study = tmp_path / "s.toml"
    for extra in ("", "angular = 0.0\n"):
        study.write_text(base.replace("angular = 0.0\n", extra))
        assert load_study(study).tolerances["angular"] == 0.0
    study.write_text(base.replace("angular = 0.0", "angular = 0.1"))
    with pytest.raises(StudyError, match=r"\[tolerances\] angular does not apply: '3-rpr' has no angular source "
                                         r"\(its sources: a1x, .*\); remove the key or set it to 0\. Got 0\.1"):
        load_study(study)
    par2 = tmp_path / "p.toml"
    text = (ROOT / "studies" / "par2_paper.toml").read_text()
    par2.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("angular")))
    with pytest.raises(StudyError, match=r"\[tolerances\] missing required key 'angular'"):
        load_study(par2)
