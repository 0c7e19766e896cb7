"""The Python API: load or build a study, run it without writing, write it like the CLI."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import kinsens
from kinsens.cli import main
from kinsens.mechanisms import PAR2

from .test_cli import MC_STUDY

ROOT = Path(__file__).resolve().parents[1]


def tree(root: Path) -> list:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    """``run(quick=True, n_jobs=1)`` of MC_STUDY from an empty working folder: (root, working folder, files under
    root before the run, files after it, the working folder's contents after it, the result)."""
    root = tmp_path_factory.mktemp("api_run")
    (root / "studies").mkdir()
    study = root / "studies" / "s.toml"
    study.write_text(MC_STUDY)
    work = root / "work"
    work.mkdir()
    before = tree(root)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(work)
        result = kinsens.load_study(study).run(quick=True, n_jobs=1)
        in_work = list(work.iterdir())
    return root, work, before, tree(root), in_work, result


def test_run_writes_nothing(api_run, monkeypatch):
    root, work, before, after, in_work, result = api_run
    assert in_work == []
    assert after == before
    assert {"indices", "gsa", "ranking", "verdict", "precision_design", "agreement"} <= set(result.frames)
    assert set(result.timings) >= {"prepare", "deterministic", "design", "monte_carlo", "compare"}
    monkeypatch.chdir(work)
    figs = result.figures()
    from matplotlib.figure import Figure

    assert figs and all(isinstance(f, Figure) for f in figs.values())
    assert list(work.iterdir()) == [] and tree(root) == before


def test_write_gives_the_cli_bytes(api_run, tmp_path, mc_cli):
    result = api_run[-1]  # the same run as test_run_writes_nothing's
    a = result.write(tmp_path / "api", figures=False)
    cli = mc_cli.out  # `kinsens run --quick --n-jobs 1` of the same MC_STUDY (conftest)
    csvs = sorted(p.name for p in a.glob("*.csv*"))
    assert csvs == sorted(p.name for p in cli.glob("*.csv*")) and "ranking.csv" in csvs
    for name in csvs:  # same machine, same code path: the bytes are identical
        assert (a / name).read_bytes() == (cli / name).read_bytes(), name


def test_study_from_python_objects_equals_the_file(tmp_path):
    file_study = kinsens.load_study(ROOT / "studies" / "par2_paper.toml")
    spec = file_study.spec
    study = kinsens.Study(
        mechanism=PAR2(La=400.0, Lb=600.0, D=150.0, d=25.0),
        workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0], "grid": [15, 7]},
        points={"layout": "paper13"},
        tolerances={"linear": 0.1, "angular": 0.1},
        analysis={"models": ["chain-sum", "closed-loop"], "methods": []},
        design={"vital": ["Lb1", "Lb2", "phi21", "phi22"]},
        name="par2_api", seed=spec.seed)
    a = study.run()
    b = kinsens.Study(mechanism={"type": "par2", "La": 400.0, "Lb": 600.0, "D": 150.0, "d": 25.0},
                      workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0], "grid": [15, 7]},
                      tolerances={"linear": 0.1, "angular": 0.1}, analysis={"methods": []},
                      design={"vital": ["Lb1", "Lb2", "phi21", "phi22"]}).run()
    pd_a = a.frames["precision_design"].set_index(["model", "scenario"])["mean_error_mm"]
    pd_b = b.frames["precision_design"].set_index(["model", "scenario"])["mean_error_mm"]
    assert pd_a.loc[("chain-sum", "baseline")] == pytest.approx(2.607, abs=5e-4)  # the paper's Fig. 14: 2.61 mm
    assert (pd_a - pd_b).abs().max() < 1e-12


@pytest.mark.parametrize("kwargs,match", [
    ({"analysis": {"samples": 100}}, r"The 'analysis\['samples'\]' argument of kinsens.Study must be a power of 2"),
    ({"tolerances": {"linear": 0.1}}, r"The 'tolerances' argument of kinsens.Study missing required key 'angular'"),
    ({"design": {"vital": ["nope"]}}, r"The 'design\['vital'\]' argument of kinsens.Study names an unknown source"),
    ({"tolerances": {"linear": 0.1, "angular": 0.1, "sources": {"zz": 1.0}}},
     r"The 'tolerances\['sources'\]\['zz'\]' argument of kinsens.Study unknown source"),
])
def test_study_messages_name_the_argument(kwargs, match):
    args = dict(mechanism=PAR2(), workspace={"x": [-175.0, 175.0], "z": [485.0, 635.0], "grid": [3, 3]},
                tolerances={"linear": 0.1, "angular": 0.1})
    args.update(kwargs)
    with pytest.raises(kinsens.StudyError, match=match):
        kinsens.Study(**args)


def test_import_is_light_and_leaves_the_backend_alone():
    code = ("import sys, matplotlib; b = matplotlib.get_backend(); import kinsens, kinsens.pipeline, "
            "kinsens.report.figures, kinsens.report.html; "
            "assert matplotlib.get_backend() == b, (b, matplotlib.get_backend()); "
            "import importlib; sys.modules.pop('kinsens'); "
            "[sys.modules.pop(m) for m in list(sys.modules) if m.startswith('kinsens')]; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "MPLBACKEND": "svg"})
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    heavy = ("SALib", "scipy", "pandas", "matplotlib", "dask")
    r = subprocess.run([sys.executable, "-c", "import sys, kinsens; kinsens.__version__; "
                        f"print([m for m in {heavy!r} if m in sys.modules])"], capture_output=True, text=True)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def test_example_script_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "flagship.py"), "--quick", "--out",
                        str(tmp_path / "flagship")], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "vital" in r.stdout and (tmp_path / "flagship" / "report.html").is_file()
    lines = [ln for ln in (ROOT / "examples" / "flagship.py").read_text().splitlines() if ln.strip()]
    assert len(lines) <= 30
