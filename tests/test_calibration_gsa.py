"""Sobol indices of the residual error after calibration (kinsens.calibration.residual), the grouped Saltelli
design they rest on, and the calibration sweep of task-space machines."""

import numpy as np
import pytest

from kinsens.calibration import analyse, calibration_shares, calibration_sweep, calibration_verdict
from kinsens.calibration import identification_jacobian
from kinsens.calibration import residual as residual_mod
from kinsens.calibration.residual import NOISE, residual_sobol
from kinsens.gsa.sobol import saltelli_indices, salib_resample_index
from kinsens.mechanisms import PAR2
from kinsens.mechanisms.urdf import TOY_URDF, URDFArm
from kinsens.montecarlo.designs import grouped_saltelli
from kinsens.seeds import spawn
from kinsens.study.tolerances import tolerance_set
from kinsens.study.workspace import task_box

from .test_urdf import TOOL

BOX = {"x": (-175.0, 175.0), "z": (485.0, 635.0)}


@pytest.fixture(scope="module")
def toy():
    arm = URDFArm(xml=TOY_URDF, tool=TOOL)
    ts = tolerance_set(arm.sources, linear=0.05, angular=0.01)
    return arm, ts, arm.sample_poses(30, 5), arm.sample_poses(8, 9)


# --------------------------------------------------------------------------- #
# grouped design and estimator against SALib
# --------------------------------------------------------------------------- #
def test_grouped_design_equals_salib():
    from SALib.sample import sobol as sobol_sample

    pr = {"num_vars": 5, "names": list("abcde"), "bounds": [[0, 1], [-1, 1], [0, 1], [0, 2], [1, 3]],
          "dists": ["unif", "unif", "norm", "norm", "unif"], "groups": ["a", "b", "b", "z", "z"]}
    X = grouped_saltelli(pr, 64, 3)
    np.testing.assert_array_equal(X, sobol_sample.sample(pr, 64, calc_second_order=False, scramble=True, seed=3))
    assert X.shape == (64 * (3 + 2), 5)


def test_grouped_indices_equal_salib_and_the_closed_form():
    """Ishigami (a = 7, b = 0.1) with the groups {x1, x3} and {x2}: x2 does not interact, so
    S_{13} = ST_{13} = 1 - V2 / V and S_2 = ST_2 = V2 / V with V2 = a^2 / 8. The estimator with D = 2 groups
    equals SALib's grouped analysis to rounding, and the closed form lies within 3 bootstrap half-widths
    (the half-width is 1.96 standard errors)."""
    from SALib.analyze import sobol as sobol_analyze
    from SALib.test_functions import Ishigami

    pr = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-np.pi, np.pi]] * 3,
          "groups": ["g13", "g2", "g13"]}
    N = 2**13
    Y = Ishigami.evaluate(grouped_saltelli(pr, N, 7))
    si = sobol_analyze.analyze(pr, Y, calc_second_order=False, seed=11, num_resamples=100)
    est = saltelli_indices(Y, 2, resample_index=salib_resample_index(11, N, 100))
    for k in ("S1", "ST", "S1_conf", "ST_conf"):
        np.testing.assert_allclose(getattr(est, k), si[k], rtol=1e-10, atol=1e-12)
    a, b = 7.0, 0.1
    V = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    exact = np.array([1 - a**2 / 8 / V, a**2 / 8 / V])
    assert (np.abs(est.S1 - exact) < 3 * est.S1_conf).all()
    assert (np.abs(est.ST - exact) < 3 * est.ST_conf).all()


# --------------------------------------------------------------------------- #
# residual indices
# --------------------------------------------------------------------------- #
def _st(frame, stage, group):
    sub = frame[(frame["stage"] == stage) & (frame["group"] == group) & (frame["index"] == "ST")]
    return sub.set_index("source")


def test_without_noise_the_noise_group_has_no_index(toy):
    arm, ts, qm, qe = toy
    r = residual_sobol(arm, qm, qe, ts, samples=64, measure="position", noise_mm=0.0, seed=1, bootstrap=20)
    f = r.frame
    assert r.n_noise == 3 * len(qm) and r.n_rows == 64 * (ts.active.sum() + 3) and r.n_failed == 0
    assert len(f) == 2 * 2 * 2 * (arm.n_sources + 1)          # stages x groups x (S1, ST) x (sources + noise)
    # the residual does not depend on z at all: the A and AB_noise rows are the same machines; only rounding
    # of the batched least-squares product could differ
    assert np.abs(f.loc[f["source"] == NOISE, "value"]).max() < 1e-12


def test_residual_indices_follow_the_calibration_verdict(toy):
    """A position measurement of the toy arm: every source is `calibrate` for the position outputs, and the
    residual is the measurement noise. For the orientation outputs the rotations after the last joint are
    `tolerance` (the measurement cannot see them): every `calibrate` source is left with a total index at the
    second-order floor (measured 6e-7), the `tolerance` ones hold the residual, each a larger share than
    before, and together nearly the variance they held before (an error *norm* is not additive in its
    contributions, so removing the others changes it a little: measured 0.935 at N = 256)."""
    arm, ts, qm, qe = toy
    r = residual_sobol(arm, qm, qe, ts, samples=256, measure="position", noise_mm=0.01, seed=2, bootstrap=50)
    sh = calibration_shares(arm, qm, qe, measure="position", scale=ts)
    f = r.frame
    # before calibration the noise plays no part; after, it is everything the position residual has
    assert np.abs(f.loc[(f["stage"] == "before") & (f["source"] == NOISE), "value"]).max() < 1e-12
    pos = _st(f, "after", "position")
    assert pos.loc[NOISE, "value"] > 0.95 and pos.drop(NOISE)["value"].max() < 1e-3
    v = calibration_verdict(sh, "orientation").set_index("source")["verdict"]
    before, after = _st(f, "before", "orientation"), _st(f, "after", "orientation")
    tol = [s for s in v.index if v[s] == "tolerance"]
    cal = [s for s in v.index if v[s] == "calibrate"]
    assert {"tool_rx", "tool_ry", "tool_rz"} <= set(tol) and len(cal) > 10
    assert after.loc[cal, "value"].max() < 1e-3
    assert (after.loc[tol, "value"] > before.loc[tol, "value"] + before.loc[tol, "conf"]).all()
    kept = (after.loc[tol, "value"].sum() * after["variance"].iloc[0]
            / (before.loc[tol, "value"].sum() * before["variance"].iloc[0]))
    assert 0.8 < kept < 1.2


def test_same_numbers_for_any_worker_count(toy, monkeypatch):
    arm, ts, qm, qe = toy
    monkeypatch.setattr(residual_mod, "_CHUNK", 512)                 # 4 chunks
    kw = dict(samples=32, measure="position", noise_mm=0.01, seed=4, bootstrap=10)
    one = residual_sobol(arm, qm, qe, ts, n_jobs=1, **kw).frame
    monkeypatch.setattr(residual_mod, "_PARALLEL_ABOVE_S", 0.0)      # force the workers
    two = residual_sobol(arm, qm, qe, ts, n_jobs=2, backend="threading", **kw).frame
    assert one.equals(two)


def test_par2_negligible_sources_have_no_residual_index():
    """PAR2 measured at the platform (closed loop): phi21, phi22 do not move it at all, before or after;
    the noise is the largest residual input."""
    m = PAR2()
    ws = task_box(m, BOX, grid=[5, 3])
    ts = tolerance_set(m.sources, linear=0.1, angular=0.1)
    r = residual_sobol(m, ws.q, ws.q, ts, samples=64, measure="position", noise_mm=0.01, seed=3,
                       model="closed-loop", bootstrap=20)
    after = _st(r.frame, "after", "position")
    assert r.n_failed == 0
    assert (r.frame.loc[r.frame["source"].isin(["phi21", "phi22"]), "value"] == 0).all()
    assert after["value"].idxmax() == NOISE


# --------------------------------------------------------------------------- #
# the sweep of a task-space machine
# --------------------------------------------------------------------------- #
def test_par2_sweep_follows_the_least_squares_scaling():
    """Machines without geometric error, PAR2 closed loop, platform position measured at N poses drawn in the
    workspace box: the residual at the workspace is linear in the noise, e = M z with
    M = J_e,B S_B (A_B^T A_B)^-1 A_B^T sigma, so its mean square over poses is z^T K z / P (K = M^T M), with
    mean tr(K) / P and variance 2 tr(K^2) / P^2 per machine. The sweep's mean square lies within 4 standard
    errors of that prediction at every (N, noise); the prediction itself is proportional to sigma^2, and
    falls like 1/N (within 15 % between 20 and 80 poses drawn at random)."""
    m = PAR2()
    ts = tolerance_set(m.sources, linear=0.1, angular=0.1)
    qe = task_box(m, BOX, grid=[5, 3]).q
    sampler = lambda n, seed: task_box(m, BOX, samples=n, seed=seed).q  # noqa: E731
    n_mach, sig = 400, 0.01
    with pytest.raises(ValueError, match="needs a 'sample_poses' function"):
        calibration_sweep(m, qe, np.zeros((2, 12)), n_poses=(20,), measure="position", model="closed-loop")
    sw = calibration_sweep(m, qe, np.zeros((n_mach, 12)), n_poses=(20, 80), noise_factors=(1.0, 4.0),
                           measure="position", noise_mm=sig, seed=5, scale=ts, model="closed-loop",
                           sample_poses=sampler)
    seeds = spawn(5, 4)
    pred = {}
    for i, N in enumerate((20, 80)):
        qm = sampler(N, seeds[2 * i])
        for f in (1.0, 4.0):
            a = analyse(m, qm, "position", scale=ts, noise_mm=f * sig, model="closed-loop")
            B, s = a.base_index, a.scale[a.base_index]
            A = identification_jacobian(m, qm, "position", "closed-loop")[:, B] * s / (f * sig)
            Je = m.jacobian("closed-loop", qe)[:, :, B] * s
            Mz = np.einsum("pkr,rm->pkm", Je, np.linalg.solve(A.T @ A, A.T)).reshape(-1, A.shape[0])
            K = Mz.T @ Mz
            mean, se = np.trace(K) / len(qe), np.sqrt(2 * np.trace(K @ K) / n_mach) / len(qe)
            row = sw[(sw["n_poses"] == N) & np.isclose(sw["noise_mm"], f * sig)].iloc[0]
            assert row["rank"] == 8 and row["rms_before"] < 1e-9
            assert abs(row["rms"] ** 2 - mean) < 4 * se, (N, f)
            pred[(N, f)] = mean
    assert pred[(20, 4.0)] / pred[(20, 1.0)] == pytest.approx(16.0, rel=1e-9)
    assert pred[(20, 1.0)] / pred[(80, 1.0)] == pytest.approx(4.0, rel=0.15)


# --------------------------------------------------------------------------- #
# the pipeline: Python API, frames, report lines, bad input
# --------------------------------------------------------------------------- #
def _par2_study(**over):
    import kinsens

    kw = dict(mechanism={"type": "par2"}, workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0], "grid": [5, 3]},
              tolerances={"linear": 0.1, "angular": 0.1},
              analysis={"models": ["closed-loop"], "methods": ["sobol"], "samples": 32, "bootstrap": 10,
                        "convergence": False},
              design={"vital": ["Lb1", "Lb2", "phi21", "phi22"], "mc_samples": 64}, run={"n_jobs": 1},
              calibration={"measure": "position", "poses": 10, "sweep_poses": [10, 20], "sweep_noise": [1.0, 2.0]},
              seed=7)
    kw.update(over)
    return kinsens.Study(**kw)


def test_study_api_gives_the_residual_indices_and_the_parallel_sweep(tmp_path):
    from kinsens.report.html import _cal_gsa_lines, _num

    res = _par2_study().run()
    g = res.frames["calibration_gsa"]
    assert list(g.columns) == ["model", "stage", "group", "output", "source", "index", "value", "conf", "variance"]
    assert len(g) == 2 * 2 * 13 and set(g["stage"]) == {"before", "after"} and set(g["output"]) == {"norm"}
    assert res.results[("calibration_gsa", "closed-loop")].n_rows == 32 * 15
    sw = res.frames["calibration_sweep"]
    assert sorted(set(sw["n_poses"])) == [10, 20] and len(sw) == 4
    (line,) = _cal_gsa_lines(res)
    noise = g[(g["stage"] == "after") & (g["source"] == NOISE) & (g["index"] == "ST")].iloc[0]
    assert f"the measurement noise has ST {_num(noise['value'], 3)} ± {_num(noise['conf'], 2)}" in line
    # the same seed, the same numbers
    assert _par2_study().run().frames["calibration_gsa"].equals(g)
    # the report: its own subsection, the same sentence in report.html and summary.md, the figure from the frame
    out = res.write(tmp_path / "out", figures=False)
    page, summary = (out / "report.html").read_text(encoding="utf-8"), (out / "summary.md").read_text()
    assert "What still matters on a calibrated machine</h3>" in page and f"- {line}" in summary
    assert (out / "calibration_gsa.csv").is_file()
    from kinsens.report.figures import calibration_gsa_plot

    fig = calibration_gsa_plot(g)
    (ax,) = fig.axes
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels[-1] == NOISE and len(labels) == 13 and "closed-loop" in ax.get_title()
    from .test_report import _layout_problems, _legend_hits

    assert not _layout_problems(fig) and not _legend_hits(fig)


def test_bad_calibration_input_is_one_study_error():
    from kinsens import StudyError

    an = {"models": ["closed-loop"], "methods": [], "samples": 32}
    with pytest.raises(StudyError, match=r"calibration.*samples.*applies when \[analysis\] methods include"):
        _par2_study(analysis=an, calibration={"measure": "position", "samples": 64})
    with pytest.raises(StudyError, match=r"calibration.*samples.*power of 2"):
        _par2_study(calibration={"measure": "position", "samples": 48})
    with pytest.raises(StudyError, match=r"calibration.*sweep_poses cannot be simulated.*too small"):
        _par2_study(calibration={"measure": "position", "poses": 10, "sweep_poses": [3]}).run()
    poses = {"poses": [[0.0, 500.0], [50.0, 550.0], [-50.0, 600.0], [100.0, 520.0], [-100.0, 620.0],
                       [20.0, 560.0]]}
    study = _par2_study(workspace=poses, points={"poses": [[0.0, 500.0]]},
                        calibration={"measure": "position", "sweep_poses": [10]})
    with pytest.raises(StudyError, match=r"calibration.*sweep_poses.*workspace box"):
        study.run()


BAD_URDF_STUDY = """
[study]
name = "bad"
[mechanism]
type = "urdf"
file = "{file}"
{extra}
[workspace]
samples = 6
[tolerances]
linear = 0.01
angular = 0.01
[calibration]
measure = "position"
poses = {poses}
"""


@pytest.mark.parametrize("file,extra,poses,match", [
    ("nope.urdf", "", 20, r"\[mechanism\] cannot build mechanism 'urdf': .*nope.urdf: no such URDF file"),
    ("broken.urdf", "", 20, r"\[mechanism\] .*broken.urdf: not a well-formed URDF"),
    ("toy.urdf", 'tip_link = "nowhere"', 20, r"\[mechanism\] .*tip_link 'nowhere' is not a link of the URDF"),
    ("toy.urdf", 'base_link = "link_3"\ntip_link = "link_1"', 20,
     r"\[mechanism\] .*tip_link 'link_1' is not below base_link 'link_3'"),
    ("toy.urdf", "", 3, r"\[calibration\] poses gives 3 measurement poses x 3 measured outputs = 9 equations"),
], ids=["missing", "malformed", "unknown-link", "not-connected", "too-few-poses"])
def test_bad_urdf_study_is_one_line_and_writes_nothing(tmp_path, capsys, file, extra, poses, match):
    """The issue's bad inputs, through the command line: exit 2, one line naming the study file, the section
    and the key or the link, and no output folder."""
    import re

    from kinsens.cli import main

    (tmp_path / "toy.urdf").write_text(TOY_URDF)
    (tmp_path / "broken.urdf").write_text(TOY_URDF[:300])
    study = tmp_path / "bad.toml"
    study.write_text(BAD_URDF_STUDY.format(file=file, extra=extra, poses=poses))
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--quick", "--no-figures", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(study) in err[0] and re.search(match, err[0]), err
    assert not (tmp_path / "out").exists()
