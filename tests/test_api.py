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


def test_a_monte_carlo_worker_loads_no_heavy_module(tmp_path):
    """A worker unpickles and runs the kernel's chunk task: numpy only (no scipy.stats, pandas, SALib or
    matplotlib, ~1.5 s of imports in every worker otherwise; not scipy.special either, ~0.3 s: the task carries
    the parent's normal quantile)."""
    import pickle

    import numpy as np

    from kinsens._validation import z_quantiles
    from kinsens.montecarlo.designs import MCConfig
    from kinsens.montecarlo.kernel import pose_chunk_task
    from kinsens.seeds import spawn

    from kinsens.montecarlo.designs import ResampleRecipe, sample_methods
    from kinsens.montecarlo.driver import task_designs
    from kinsens.seeds import study_seeds
    from kinsens.study.tolerances import tolerance_set

    mech = PAR2()
    q = mech.inverse(np.array([[0.0, 560.0], [40.0, 520.0]]))
    D, N = len(mech.source_names), 32
    cfg = MCConfig(samples=N, trajectories=4, bootstrap=10)
    tol, seeds = tolerance_set(mech.sources, linear=0.1, angular=0.1), study_seeds(3)
    # what a local loky task carries: the drawn design (no sampler needed in the worker), the bootstrap recipe
    X = task_designs(["sobol", "morris"], tol, cfg, seeds, sample_methods(["sobol", "morris"], tol, cfg, seeds))[0]
    args = (mech, "closed-loop", (q, mech.jacobian("closed-loop", q), spawn(np.random.SeedSequence(3), len(q))),
            tol.active, X.carrying_sources(), ResampleRecipe.of(N, 10, seeds["bootstrap"]), cfg, [],
            z_quantiles(cfg.conf_level))
    (tmp_path / "task.pkl").write_bytes(pickle.dumps((pose_chunk_task, args)))
    heavy = ("SALib", "scipy.stats", "scipy.special", "pandas", "matplotlib", "dask")
    code = (f"import pickle, sys; f, a = pickle.load(open({str(tmp_path / 'task.pkl')!r}, 'rb')); r = f(*a); "
            f"assert 'sobol_ST' in r and 'morris_mu_star' in r; print([m for m in {heavy!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_a_parent_whose_monte_carlo_runs_in_workers_never_loads_numba(tmp_path):
    """The precision design runs on the numpy paths (compiled.numpy_paths): ~0.8 s of numba loading saved."""
    from kinsens.mechanisms import compiled

    if not compiled.enabled():
        pytest.skip("numba absent or disabled: nothing to load")
    (tmp_path / "s.toml").write_text(MC_STUDY)
    code = (f"import sys, kinsens; r = kinsens.load_study({str(tmp_path / 's.toml')!r}).run(n_jobs=2); "
            "assert 'gsa' in r.frames; print('numba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stdout + r.stderr


def test_z_quantile_is_scipy_norm_ppf():
    from scipy.stats import norm

    from kinsens._validation import z_quantile

    for c in (0.5, 0.8, 0.9, 0.95, 0.99, 0.999):
        assert z_quantile(c) == pytest.approx(float(norm.ppf(0.5 + c / 2)), rel=1e-15, abs=0)


def test_a_worker_uses_the_quantiles_its_parent_sent_and_no_scipy_special(tmp_path):
    """remember_z_quantiles: a fresh process given the parent's value returns exactly it, without scipy.special;
    a level it was not given is still computed (and then imports scipy.special)."""
    from kinsens._validation import z_quantiles

    sent = z_quantiles(0.9)
    code = ("import sys; from kinsens._validation import remember_z_quantiles, z_quantile; "
            f"remember_z_quantiles({sent!r}); a = z_quantile(0.9); s = 'scipy.special' in sys.modules; "
            "b = z_quantile(0.95); print(repr(a), s, 'scipy.special' in sys.modules, repr(b))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    a, before, after, b = r.stdout.split()
    assert float(a) == sent[0.9] and (before, after) == ("False", "True")
    assert float(b) == z_quantiles(0.95)[0.95]


def test_example_script_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "flagship.py"), "--quick", "--out",
                        str(tmp_path / "flagship")], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "vital" in r.stdout and (tmp_path / "flagship" / "report.html").is_file()
    lines = [ln for ln in (ROOT / "examples" / "flagship.py").read_text().splitlines() if ln.strip()]
    assert len(lines) <= 30


def test_background_work_runs_in_a_thread_during_the_monte_carlo(tmp_path):
    """run_study imports the report modules while its Monte-Carlo waits for the workers; a failure there is
    raised in the caller once the stage has joined the thread."""
    import threading
    import time

    from kinsens import pipeline

    (tmp_path / "s.toml").write_text(MC_STUDY)
    spec = kinsens.load_study(tmp_path / "s.toml").spec
    cfg = pipeline.mc_config(spec, n_jobs=2, quick=True)
    seen = []
    ctx = pipeline._compute(spec, cfg, time.perf_counter(), quick=True, scheduler=None,
                            during_monte_carlo=lambda: seen.append(threading.current_thread().name))
    assert seen == ["kinsens-background"] and "gsa" in ctx.frames

    def fail():
        raise RuntimeError("import failed")

    side = pipeline._Background(fail)
    side.join()
    with pytest.raises(RuntimeError, match="import failed"):
        side.raise_error()
    pipeline._Background(None).raise_error()  # nothing to run: nothing raised
