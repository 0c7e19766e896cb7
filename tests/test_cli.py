import json
import subprocess
import sys

import pandas as pd
import pytest

from kinsens.cli import main

from .test_study import EXAMPLE


@pytest.fixture
def study(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(EXAMPLE)
    return p


def test_run_writes_every_output(study, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(study), "--out", str(out), "--quiet"]) == 0
    for f in ("indices.csv", "precision_design.csv", "points.csv", "manifest.json", "fig_G.png", "fig_VG.png",
              "fig_points_deterministic.png", "fig_precision_design.png", "fig_SI_map_chain-sum.png",
              "fig_SI_map_closed-loop.png"):
        assert (out / f).is_file(), f
    ind = pd.read_csv(out / "indices.csv")
    assert list(ind.columns) == ["model", "source", "group", "direction", "G", "VG"]
    assert len(ind) == 2 * 12 * 3
    pd_ = pd.read_csv(out / "precision_design.csv")
    cs = pd_[(pd_["model"] == "chain-sum") & (pd_["evaluation"] == "deterministic")].set_index("scenario")
    assert cs.loc["baseline", "mean_error_mm"] == pytest.approx(2.61, abs=0.02)
    assert cs.loc["vital_reduced", "improvement_pct"] == pytest.approx(51.8, abs=0.5)
    man = json.loads((out / "manifest.json").read_text())
    assert man["seed"] == 12345 and man["geometry_inferred"] is True
    assert man["study_text"] == EXAMPLE
    assert set(man["versions"]) >= {"kinsens", "numpy", "scipy", "pandas", "SALib", "joblib", "matplotlib"}
    assert man["vital"] == ["Lb1", "phi21", "Lb2", "phi22"]


def test_bad_study_exits_nonzero_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(EXAMPLE.replace("z = [485.0, 635.0]", "z = [485.0, 1301.0]"))
    out = tmp_path / "out"
    assert main(["run", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: [workspace] is not reachable: Point (x=-175 mm, z=1029 mm) is unreachable by chain" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]


def test_list(capsys):
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    assert "par2:" in text and "La1, Lb1, D1, d1, La2, Lb2, D2, d2" in text and "serial-dh" in text


def test_entry_point_subprocess(study, tmp_path):
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "kinsens", "run", str(study), "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "indices.csv").is_file()
