"""The benchmark suite: it runs, every case produces finite figures (no speed checks)."""

import json
import math

import numpy as np
import pytest

from kinsens.bench import suite as bench

CASES = ("fk", "sobol", "study", "scaling", "memory", "closure", "hexapod_fk", "hexapod_study", "calibration",
         "morris", "startup", "dask", "projection")


def _finite_figures(case):
    for name, f in case["figures"].items():
        for key in ("median", "min", "max"):
            if ("pss" in name or "sampled" in name) and math.isnan(f[key]):  # these need Linux /proc
                continue
            assert math.isfinite(f[key]), (name, key, f[key])
        assert f["min"] <= f["median"] <= f["max"]
        assert f["n"] >= 1


def test_scalar_baselines_match_the_kernel(par2, ref_points):
    q = par2.inverse(ref_points)
    rng = np.random.default_rng(3)
    dp = rng.uniform(-1, 1, (40, 12)) * np.tile([0.1] * 4 + [np.radians(0.1)] * 2, 2)
    nominal = [tuple(map(float, r)) for r in par2._chain]
    pos, _ = par2.perturbed_position("closed-loop", q, dp)
    py = bench._python_loop(nominal, q, par2._nominal_side(q), dp)
    np.testing.assert_allclose(py, pos, rtol=0, atol=1e-9)
    e, _ = par2.error("chain-sum", q, dp)
    cs = np.array([[bench.fk_chain_sum_scalar(nominal, qq, d) for d in dp.tolist()] for qq in q.tolist()])
    np.testing.assert_allclose(cs.transpose(2, 0, 1), e, rtol=0, atol=1e-9)


def test_scalar_closed_loop_flags_non_assembly():
    x, z = bench.fk_closed_loop_scalar(400, 10, 150, 25, 5.5, 400, 10, 150, 25, 5.5, 1.0)
    assert math.isnan(x) and math.isnan(z)


def test_stats_and_slope():
    s = bench.stats([3.0, 1.0, 2.0], "s")
    assert s == {"median": 2.0, "min": 1.0, "max": 3.0, "n": 3, "unit": "s"}
    assert bench.loglog_slope([1, 2, 4, 8], [3, 6, 12, 24]) == pytest.approx(1.0)


def test_quick_bench_runs_every_case(tmp_path):
    out = bench.main_bench(quick=True, out=tmp_path / "bench", quiet=True)
    assert out == tmp_path / "bench"
    report = json.loads((out / "bench.json").read_text())
    md = (out / "bench.md").read_text()
    assert set(CASES) <= set(report["cases"])
    for key in CASES:
        _finite_figures(report["cases"][key])
    assert len(report["targets"]) == len(bench.TARGETS)
    for t in report["targets"]:
        assert math.isfinite(t["value"]) and isinstance(t["met"], bool)
    m = report["machine"]
    assert m["nproc"] >= 1 and "numpy" in m["versions"] and "OPENBLAS_NUM_THREADS" in m["thread_env"]
    assert report["cases"]["sobol"]["checks"]["point_estimates_equal_1e-10"]
    assert "extrapolated" in md and "## Targets" in md
    assert {t["case"] for t in report["targets"]} == {t[0] for t in bench.TARGETS}
    c = report["cases"]
    # the new cases: their figures, ratios and checks
    assert c["closure"]["checks"]["max_abs_diff_mm"] <= 1e-9 and c["closure"]["checks"]["ok_mismatch"] == 0
    assert math.isfinite(c["closure"]["ratios"]["time_generic_over_closed_form"])
    assert math.isfinite(c["hexapod_fk"]["ratios"]["vs_fsolve"])
    assert c["hexapod_fk"]["checks"]["fsolve_max_abs_diff_position_mm"] < 1e-6
    assert c["hexapod_study"]["values"]["study_s"] > 0 and c["hexapod_study"]["setup"]["poses"] == 100
    assert any(k.startswith("stage_") for k in c["hexapod_study"]["figures"])
    cal = c["calibration"]
    assert cal["setup"]["machines"] == bench.bench_settings(True).calibration_machines
    assert 27 <= cal["setup"]["base_parameters"] <= 30
    assert math.isfinite(cal["ratios"]["per_machine_loop_over_batched"])
    assert cal["values"]["position_rms_after_mm"] < cal["values"]["position_rms_before_mm"]
    assert c["morris"]["values"]["max_rel_diff"] <= 1e-12 and c["morris"]["ratios"]["vs_salib"] > 0
    assert c["startup"]["values"]["help_s"] > 0
    st = c["study"]  # the figures-and-report target: the two stages of the same timed runs
    fr = st["figures"]["kinsens_figures_and_report"]
    assert st["setup"]["kinsens_figures"] >= 10 and "Figures and report" in md
    assert fr["median"] == st["values"]["figures_report_s"] >= st["figures"]["kinsens_stage_figures"]["min"]
    if c["dask"].get("ratios"):  # distributed installed
        assert c["dask"]["values"]["bit_identical"] == 1.0
    for cores in ("100", "1000"):
        p = c["projection"]["projection"][cores]
        assert p["wall_s"] >= p["compute_s"] > 0 and p["traffic_bytes"] > 0
    for _, title in bench.CASE_TITLES:
        assert f"## {title}" in md


def test_bench_only_some_cases(tmp_path):
    with pytest.raises(ValueError, match="unknown cases"):
        bench.main_bench(quick=True, out=tmp_path / "x", quiet=True, only=["nope"])


def test_kernel_probe_child_runs_the_drivers_chunk_task(capsys):
    """The kernel-capacity probe's child: the flagship's chunk task as the driver sends it (its per-pose results
    are run_monte_carlo's, bit for bit), timed from the common start and marked late if it missed it."""
    import time
    from pathlib import Path

    from kinsens.montecarlo import run_monte_carlo
    from kinsens.montecarlo.kernel import chunk_task
    from kinsens.pipeline import mc_config

    study = Path(bench.__file__).resolve().parents[3] / bench.STUDY_FILE
    spec, ctx = bench._flagship(study)
    task = bench._kernel_task(spec, ctx, 64, 2)
    part = chunk_task(*task)
    cfg = mc_config(spec, samples=64, n_jobs=1)
    ws = ctx.workspace
    ref = run_monte_carlo(ctx.mechanism, "closed-loop", ws.q[:2], ctx.tolerances, ["sobol"], cfg, spec.seed,
                          labels=ws.labels[:2], points=ws.points[:2])
    for key in ("sobol_S1", "sobol_ST", "p95"):
        assert part[key].tobytes() == np.ascontiguousarray(ref.per_pose[key]).tobytes(), key
    for ahead, late in ((-1.0, True), (3.0, False)):  # ready 3 s ahead: it waits for the start
        t0 = time.time()
        bench._child(["kernel_spin", json.dumps({"study": str(study), "samples": 64, "poses": 1, "chunks": 2,
                                                 "start": t0 + ahead})])
        out = json.loads(capsys.readouterr().out.split(bench._MARK)[-1])
        assert out["wall_s"] > 0 and out["late"] is late
        assert late or time.time() >= t0 + ahead
