import json
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from kinsens.cli import main

from .test_study import EXAMPLE


@pytest.fixture
def study(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(EXAMPLE)
    return p


def test_run_writes_every_output(example_cli):
    out = example_cli.out  # `kinsens run --quiet` of EXAMPLE (conftest)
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
    r = subprocess.run([sys.executable, "-m", "kinsens", "run", str(study), "--out", str(out), "--quiet",
                        "--no-figures"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "indices.csv").is_file()


MC_STUDY = EXAMPLE.replace('models = ["chain-sum", "closed-loop"]', '''models = ["chain-sum", "closed-loop"]
methods = ["sobol", "morris", "efast"]
samples = 64
bootstrap = 10
trajectories = 4''').replace("grid = [15, 7]", "grid = [4, 3]").replace(
    "reduce_factor = 10", "reduce_factor = 10\nspec_mm = 0.5\nmc_samples = 64")


def _run(tmp_path, name, text, *extra):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    out = tmp_path / name
    assert main(["run", str(p), "--out", str(out), "--quiet", *extra]) == 0
    return out


def test_monte_carlo_outputs_and_determinism(tmp_path, mc_cli):
    a = mc_cli.out  # `kinsens run --quick --n-jobs 1` of MC_STUDY (conftest)
    for f in ("gsa.csv", "gsa_poses.csv.gz", "errors.csv", "convergence.csv", "fig_sobol.png",
              "fig_dominant_source.png", "fig_error_histograms.png"):
        assert (a / f).is_file(), f
    gsa = pd.read_csv(a / "gsa.csv")
    assert list(gsa.columns)[:7] == ["model", "method", "output", "source", "index", "value", "conf"]
    assert set(gsa["method"]) == {"linear", "sobol", "morris", "efast"}
    err = pd.read_csv(a / "errors.csv")
    assert {"mean_mm", "std_mm", "rms_mm", "p95_mm", "max_mm", "linearisation_rms_mm", "n_failed"} <= set(err.columns)
    pdes = pd.read_csv(a / "precision_design.csv")
    assert set(pdes["evaluation"]) == {"deterministic", "monte-carlo"}
    # same seed: identical results for n_jobs = 2 and another chunk size
    b = _run(tmp_path, "b", MC_STUDY, "--quick", "--n-jobs", "2", "--no-figures")
    c = _run(tmp_path, "c", MC_STUDY + "\n[run]\nchunk_poses = 5\n", "--quick", "--n-jobs", "2", "--no-figures")
    for f in ("gsa.csv", "gsa_poses.csv.gz", "errors.csv", "precision_design.csv"):
        assert (a / f).read_bytes() == (b / f).read_bytes() == (c / f).read_bytes(), f


def test_dask_local_cluster_equals_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    text = MC_STUDY.replace('methods = ["sobol", "morris", "efast"]', 'methods = ["sobol"]')
    local = _run(tmp_path, "local", text, "--n-jobs", "1", "--no-figures")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        remote = _run(tmp_path, "remote", text, "--backend", "dask", "--scheduler", cl.scheduler_address,
                      "--no-figures")
    for f in ("gsa.csv", "gsa_poses.csv.gz", "errors.csv"):
        assert (local / f).read_bytes() == (remote / f).read_bytes(), f


@pytest.mark.parametrize("args,match", [
    (["--samples", "100"], r"\[--samples\] must be a power of 2 in \[4, 1048576\]. Got 100"),
    (["--n-jobs", "0"], r"\[--n-jobs\] must be a non-zero integer"),
    (["--scheduler", "tcp://127.0.0.1:1"], r"\[--scheduler\] applies to --backend dask only"),
])
def test_bad_command_line(tmp_path, capsys, args, match):
    p = tmp_path / "s.toml"
    p.write_text(MC_STUDY)
    assert main(["run", str(p), "--out", str(tmp_path / "o"), *args]) == 2
    assert re.search(match, capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "studies").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_dry_run_of_committed_studies(path, tmp_path, capsys):
    """The committed studies fit a small machine: their estimated peak with two workers, figures included, is
    under 2.5 GiB. The estimate is an upper bound (docs/long-runs.md); the largest, gough_stewart, is estimated at
    2.0 GiB and measured at 1.24 GiB (the process tree's PSS, 2026-12-25)."""
    from kinsens.resources import estimate
    from kinsens.study.spec import load_study

    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--dry-run", "--n-jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "peak memory (estimate)" in out and "valid; a run would write" in out
    assert not (tmp_path / "o").exists()
    assert estimate(load_study(path), n_jobs=2, measure=False).peak_bytes < 2.5 * 2**30
