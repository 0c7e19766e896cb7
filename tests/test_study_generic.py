"""Study files for any mechanism: task-space boxes over declared coordinates, explicit poses, models a
mechanism defines, orientation specs, calibration, files relative to the study."""

import math
from pathlib import Path

import numpy as np
import pytest

import kinsens
from kinsens._validation import StudyError
from kinsens.study.spec import parse_study

HEX = """
[study]
name = "hex"
seed = 3
[mechanism]
type = "gough-stewart"
[workspace]
x = [-20.0, 20.0]
rz = [-5.0, 5.0]
grid = [3, 2]
[tolerances]
linear = 0.01
[analysis]
methods = ["sobol"]
samples = 64
bootstrap = 10
convergence = false
[design]
spec_mm = 0.05
spec_arcsec = 30.0
mc_samples = 64
"""


def test_hexapod_box_over_declared_coordinates_runs_end_to_end(tmp_path):
    spec = parse_study(HEX, tmp_path / "hex.toml")
    assert spec.models == ("closed-loop",)  # the mechanism's own models by default
    assert spec.workspace["ranges"] == {"x": [-20.0, 20.0], "rz": [math.radians(-5.0), math.radians(5.0)]}
    r = kinsens.Study.from_spec(spec).run(n_jobs=1)
    ws = r.workspace
    assert ws.grid_shape == (3, 2) and ws.points.shape == (6, 6)
    assert np.allclose(ws.points[:, 2], r.mechanism.home_task()["z"])  # z held at home
    assert ws.labels[0] == "x=-20,rz=-5"
    err = r.frames["errors"]
    assert {"x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg", "rot_p95_arcsec", "p_meet_spec"} <= set(err)
    assert err["rz_deg"].abs().max() == pytest.approx(5.0)
    gsa = r.frames["gsa"]
    assert {"norm", "rot_norm", "xyz", "rot"} <= set(gsa["output"])
    ind = r.frames["indices"]
    assert {"norm", "rot_norm"} <= set(ind["direction"])


def test_explicit_poses_and_sampled_points(tmp_path):
    text = HEX.replace("x = [-20.0, 20.0]\nrz = [-5.0, 5.0]\ngrid = [3, 2]",
                       "poses = [[0.0, 0.0, 250.0, 0.0, 0.0, 0.0], [10.0, 0.0, 250.0, 0.0, 2.0, 0.0]]")
    spec = parse_study(text + "[points]\nsamples = 4\n", tmp_path / "h.toml")
    assert spec.workspace["poses"][1] == [10.0, 0.0, 250.0, 0.0, math.radians(2.0), 0.0]
    r = kinsens.Study.from_spec(spec).run(n_jobs=1)
    assert r.workspace.labels == ("w1", "w2") and len(r.points.labels) == 2  # points from the explicit poses


@pytest.mark.parametrize("edit,match", [
    (("methods = [\"sobol\"]", "models = [\"chain-sum\"]\nmethods = []"),
     r"\[analysis\] models asks for the 'chain-sum' model, which mechanism 'gough-stewart' does not define"),
    (("rz = [-5.0, 5.0]", "rz = [-5.0, 500.0]"), r"\[workspace\] rz must be a list \[min, max\].*\(deg\)"),
    (("rz = [-5.0, 5.0]", "w = [0, 1]"), r"\[workspace\] w is an unknown key for 'gough-stewart'. Allowed keys: x, y, z"),
    (("grid = [3, 2]", "grid = [3]"), r"\[workspace\] grid must be a list of 2 integers >= 1 \(nodes of x, rz"),
    (("grid = [3, 2]", ""), r"\[workspace\] give exactly one of 'grid'"),
    (("spec_arcsec = 30.0", "spec_arcsec = -1.0"), r"\[design\] spec_arcsec must be"),
])
def test_generic_workspace_messages(tmp_path, edit, match):
    with pytest.raises(StudyError, match=match):
        parse_study(HEX.replace(*edit), tmp_path / "h.toml")


def test_spec_arcsec_needs_orientation_outputs(tmp_path):
    text = (Path(__file__).resolve().parents[1] / "studies" / "par2_paper.toml").read_text()
    with pytest.raises(StudyError, match=r"\[design\] spec_arcsec applies to mechanisms with orientation outputs"):
        parse_study(text.replace("[design]", "[design]\nspec_arcsec = 10.0"), tmp_path / "p.toml")


def test_urdf_file_is_relative_to_the_study_and_calibration_table(tmp_path):
    from kinsens.mechanisms.urdf import TOY_URDF, URDFArm

    arm = URDFArm.examples()[0]
    d = tmp_path / "robots"
    d.mkdir()
    (d / "toy.urdf").write_text(TOY_URDF)
    study = tmp_path / "studies" / "toy.toml"
    study.parent.mkdir()
    study.write_text(f"""
[study]
name = "toy"
[mechanism]
type = "urdf"
file = "../robots/toy.urdf"
tip_link = "{arm.tip_link}"
[workspace]
samples = 6
[tolerances]
linear = 0.01
angular = 0.01
[calibration]
measure = "pose"
poses = 20
noise_mm = 0.005
""")
    spec = kinsens.load_study(study).spec
    assert spec.calibration == {"measure": "pose", "poses": 20, "noise_mm": 0.005, "noise_arcsec": 5.0}
    r = kinsens.Study.from_spec(spec).run(n_jobs=1)
    assert {"identifiability", "calibration", "calibration_verdict", "calibration_singular_values"} <= set(r.frames)
    cal = r.frames["calibration"].query("model == 'chain-sum'").set_index(["group", "stage"])["mean"]
    assert cal[("position", "after")] < 0.2 * cal[("position", "before")]
    bad = study.read_text().replace('poses = 20', 'poses = 0')
    with pytest.raises(StudyError, match=r"\[calibration\] poses must be"):
        parse_study(bad, study)


def test_too_few_measurement_poses_is_one_study_error(tmp_path):
    """Found by the long fuzz: a [calibration] with 4 poses of a 24-source arm was an internal error."""
    text = (Path(__file__).resolve().parents[1] / "studies" / "puma560.toml").read_text()
    study = tmp_path / "p.toml"
    study.write_text(text + '\n[calibration]\nmeasure = "position"\nposes = 4\n')
    from kinsens.cli import main

    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--quick", "--no-figures", "--quiet"]) == 2
    assert not (tmp_path / "out").exists()
