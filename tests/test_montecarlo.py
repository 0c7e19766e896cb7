import math

import numpy as np
import pandas as pd
import pytest

from kinsens.mechanisms.base import ErrorSource, Mechanism, check_model
from kinsens.montecarlo import MCConfig, run_monte_carlo
from kinsens.study.tolerances import tolerance_set
from kinsens.study.workspace import from_points, rectangle

from .conftest import REF_X, REF_Z


class LinearMechanism(Mechanism):
    """A linear test mechanism: e = B(q) δP exactly, two outputs."""

    name = "linear-test"
    outputs = ("x", "z")
    task_space = False

    def __init__(self, B):
        self.B = np.asarray(B, dtype=float)  # (n_poses, 2, n_sources)

    @property
    def sources(self):
        return tuple(ErrorSource(f"s{j}", "linear", "test") for j in range(self.B.shape[2]))

    @property
    def joint_names(self):
        return ("pose",)

    def geometry(self):
        return {}

    def forward(self, q):
        return np.zeros((len(q), 2))

    def perturbed_position(self, model, q, dp):
        check_model(model)
        B = self.B[np.asarray(q[:, 0], dtype=int)]
        pos = np.einsum("pks,ns->kpn", B, dp)
        return np.ascontiguousarray(pos), np.ones(pos.shape[1:], bool)

    def jacobian(self, model, q):
        return self.B[np.asarray(q[:, 0], dtype=int)]


def _linear_setup():
    B = np.array([[[1.0, 2.0, 0.5], [0.0, 1.0, 3.0]], [[2.0, -1.0, 0.0], [1.0, 1.0, 1.0]]])
    mech = LinearMechanism(B)
    q = np.array([[0.0], [1.0]])
    tol = tolerance_set(mech.sources, linear=0.1, angular=0.0, overrides={"s2": 0.2})
    return mech, q, tol


@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_linear_mechanism_sobol_equals_analytic(seed):
    mech, q, tol = _linear_setup()
    cfg = MCConfig(samples=1024, bootstrap=100, n_jobs=1, convergence=False)
    r = run_monte_carlo(mech, "closed-loop", q, tol, ["sobol"], cfg, seed, labels=["a", "b"], points=np.zeros((2, 2)))
    pp = r.per_pose
    exact = mech.B**2 * tol.std**2
    exact = exact / exact.sum(axis=-1, keepdims=True)
    np.testing.assert_allclose(pp["linear_S1"], exact, rtol=1e-12)
    for index in ("S1", "ST"):
        est, conf = pp[f"sobol_{index}"][:, :2], pp[f"sobol_{index}_conf"][:, :2]
        # within 4 bootstrap half-widths (95 % half-width ~ 2 s.e.) plus a floor for
        # indices that are exactly 0 (the s.e. there is ~0)
        assert np.all(np.abs(est - exact) <= 4 * conf + 0.01), (index, est, exact)


def test_single_active_source_gives_one():
    mech, q, _ = _linear_setup()
    tol = tolerance_set(mech.sources, linear=0.0, angular=0.0, overrides={"s1": 0.1})
    cfg = MCConfig(samples=1024, bootstrap=50, n_jobs=1, convergence=False)
    r = run_monte_carlo(mech, "chain-sum", q, tol, ["sobol"], cfg, 3, labels=["a", "b"], points=np.zeros((2, 2)))
    pp = r.per_pose
    S1, ST = pp["sobol_S1"], pp["sobol_ST"]
    # the Saltelli estimators are unbiased, not exact: 1 within the bootstrap interval
    for index, S in (("S1", S1), ("ST", ST)):
        conf = pp[f"sobol_{index}_conf"][:, :, 1]
        assert np.all(np.abs(S[:, :, 1] - 1.0) <= 3 * conf), (index, S[:, :, 1], conf)
        assert np.all(conf < 0.1)  # s.e. ~ sqrt(2/N) at N = 1024
    assert np.all(S1[:, :, [0, 2]] == 0.0) and np.all(ST[:, :, [0, 2]] == 0.0)


@pytest.fixture(scope="module")
def par2_small():
    from kinsens.mechanisms import PAR2

    m = PAR2()
    ws = rectangle(m, REF_X, REF_Z, (4, 3))
    return m, ws


def test_par2_small_tolerance_linearity(par2_small):
    """For small tolerances the exact MC S1 matches each model's linear contributions."""
    m, ws = par2_small
    tol = tolerance_set(m.sources, linear=0.01, angular=0.01)
    cfg = MCConfig(samples=1024, bootstrap=100, n_jobs=1, convergence=False)
    for model in ("chain-sum", "closed-loop"):
        r = run_monte_carlo(m, model, ws.q, tol, ["sobol"], cfg, 7, labels=ws.labels, points=ws.points)
        pp = r.per_pose
        lin = pp["linear_S1"]
        est, conf = pp["sobol_S1"][:, :2], pp["sobol_S1_conf"][:, :2]
        assert np.all(np.abs(est - lin) <= 4 * conf + 0.01)
        assert np.all(pp["lin_rms"] < 1e-3 * pp["rms"])  # exact vs J δP: linear to 0.1 %
        agg = r.to_frame()
        g = agg[(agg.method == "sobol") & (agg["index"] == "S1") & (agg.aggregation == "gamboa") & (agg.output == "x")]
        gl = agg[(agg.method == "linear") & (agg.aggregation == "gamboa") & (agg.output == "x")]
        np.testing.assert_allclose(g["value"].to_numpy(), gl["value"].to_numpy(), atol=0.03)


def test_zero_tolerance_zero_error(par2_small):
    m, ws = par2_small
    tol = tolerance_set(m.sources, linear=0.0, angular=0.0, overrides={"La1": 0.1})
    cfg = MCConfig(samples=64, bootstrap=10, n_jobs=1, convergence=False)
    r = run_monte_carlo(m, "closed-loop", ws.q, tol, ["sobol"], cfg, 0, labels=ws.labels, points=ws.points)
    e = r.errors_frame()
    assert np.all(e["mean_mm"] > 0)
    tol0 = tolerance_set(m.sources, linear=0.0, angular=0.0, overrides={"phi21": 0.1})  # passive: no effect
    r0 = run_monte_carlo(m, "closed-loop", ws.q, tol0, ["sobol"], cfg, 0, labels=ws.labels, points=ws.points)
    assert np.all(r0.errors_frame()["max_mm"] == 0.0)


def _frames(r):
    return r.to_frame(), r.poses_frame(), r.errors_frame()


def test_deterministic_across_n_jobs_chunks_and_backends(par2_small):
    m, ws = par2_small
    tol = tolerance_set(m.sources, linear=0.1, angular=0.1)
    base = dict(samples=128, bootstrap=20, spec_mm=0.5)
    runs = [
        MCConfig(**base, n_jobs=1, chunk_poses=12),
        MCConfig(**base, n_jobs=2, chunk_poses=1),
        MCConfig(**base, n_jobs=2, chunk_poses=5, backend="threading"),
    ]
    out = [_frames(run_monte_carlo(m, "closed-loop", ws.q, tol, ["sobol", "morris"], c, 99, labels=ws.labels,
                                   points=ws.points)) for c in runs]
    for other in out[1:]:
        for a, b in zip(out[0], other):
            pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_failed_assembly_counted_never_dropped(par2_small):
    m, _ = par2_small
    pts = from_points(m, [[0.0, 560.0], [170.0, 630.0]])
    # huge tolerances on the distal arms: some machines cannot close the loop
    tol = tolerance_set(m.sources, linear=0.0, angular=0.0, overrides={"Lb1": 250.0, "Lb2": 250.0})
    cfg = MCConfig(samples=64, bootstrap=10, n_jobs=1, convergence=False)
    r = run_monte_carlo(m, "closed-loop", pts.q, tol, ["sobol"], cfg, 0, labels=pts.labels, points=pts.points)
    nf = r.per_pose["n_failed"]
    assert nf.sum() > 0
    assert np.all(r.per_pose["n_rows"] == 64 * (2 + 2))
    failed_pose = nf > 0
    assert np.all(np.isnan(r.per_pose["sobol_S1"][failed_pose]))


def test_bad_config():
    with pytest.raises(ValueError, match="The 'samples' parameter of MCConfig must be a power of 2 >= 4. Got 100"):
        MCConfig(samples=100)
    mech, q, tol = _linear_setup()
    with pytest.raises(ValueError, match="The 'methods' parameter of run_monte_carlo must be one of 'sobol'"):
        run_monte_carlo(mech, "chain-sum", q, tol, ["fast99"], MCConfig(samples=64), 0, labels=["a", "b"],
                        points=np.zeros((2, 2)))


def test_second_order_on_request():
    mech, q, tol = _linear_setup()
    cfg = MCConfig(samples=512, bootstrap=50, n_jobs=1, convergence=False, second_order=True)
    r = run_monte_carlo(mech, "chain-sum", q, tol, ["sobol"], cfg, 5, labels=["a", "b"], points=np.zeros((2, 2)))
    agg = r.to_frame()
    s2 = agg[agg["index"] == "S2"]
    assert set(s2["source"]) == {"s0:s1", "s0:s2", "s1:s2"}
    assert set(s2["output"]) == {"x", "z", "norm", "xz"}
    # an additive (linear) map has no interactions: S2 = 0 within the bootstrap interval
    comps = s2[s2["output"] != "norm"]
    assert np.all(np.abs(comps["value"]) <= 4 * comps["conf"] + 0.01)
    # and S1 is unchanged by the larger design
    s1 = agg[(agg["index"] == "S1") & (agg["method"] == "sobol") & (agg["aggregation"] == "gamboa")]
    assert np.isfinite(s1["value"]).all()


def test_progress_bar_on_a_terminal_only(monkeypatch, capsys):
    import sys

    from kinsens.montecarlo.driver import Progress as _Progress

    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    p = _Progress(4, "monte-carlo closed-loop", enabled=True)
    p.step(2)
    p.step(2)
    err = capsys.readouterr().err
    assert "monte-carlo closed-loop [###############" in err and "2/4 poses" in err and "4/4 poses" in err
    monkeypatch.setenv("CI", "true")
    _Progress(4, "x", enabled=True).step(4)
    _Progress(4, "x", enabled=False).step(4)
    assert capsys.readouterr().err == ""


def test_deterministic_across_n_jobs_at_a_realistic_size(par2_small):
    """Large enough for OpenBLAS to thread the bootstrap gemm in-process (n_jobs=1)."""
    m, ws = par2_small
    tol = tolerance_set(m.sources, linear=0.1, angular=0.1)
    frames = [_frames(run_monte_carlo(m, "closed-loop", ws.q, tol, ["sobol"],
                                      MCConfig(samples=1024, bootstrap=100, n_jobs=n, convergence=False), 4,
                                      labels=ws.labels, points=ws.points)) for n in (1, 2)]
    for a, b in zip(*frames):
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_balanced_chunks_multiple_of_workers():
    """Default chunking: within the memory bound, a multiple of the workers, poses shared out evenly."""
    from kinsens.montecarlo.driver import balanced_chunk_poses

    for P, rows, W in [(105, 57760, 2), (105, 57760, 3), (1000, 2**16 * 14, 2), (3, 10, 2), (7, 2**19, 2),
                       (64, 2**14, 8), (10, 2**18, 4)]:
        size = balanced_chunk_poses(P, rows, W)
        bound = max(1, 2**20 // rows)
        assert 1 <= size <= bound
        assert -(-P // size) % W == 0, (P, rows, W, size)
        n_chunks = math.ceil(math.ceil(P / bound) / W) * W
        assert size == math.ceil(P / n_chunks)  # the poses shared out evenly over those chunks
    for P, rows in [(105, 57760), (5, 10), (1000, 2**16 * 14)]:  # one worker: the fewest chunks the memory allows
        bound = max(1, 2**20 // rows)
        assert balanced_chunk_poses(P, rows, 1) == math.ceil(P / math.ceil(P / bound))
    assert balanced_chunk_poses(1, 10**9, 4) == 1
    assert balanced_chunk_poses(105, 57760, 2) == 18  # the flagship: 6 chunks (18 x 5, 15), 3 per worker


def test_the_last_round_is_split_in_halves():
    """split_last_round: the last n_workers chunks still to run in halves, the plan still contiguous and covering
    every pose once; finished ranges (a resumed run) are kept, one worker's plan is left alone."""
    from kinsens.montecarlo.checkpoint import plan_chunks
    from kinsens.montecarlo.driver import balanced_chunk_poses, balanced_chunks, split_last_round

    for P, rows, W in [(105, 16384 * 14, 2), (105, 57760, 2), (105, 57760, 3), (3, 10, 2), (1, 10**9, 4),
                       (64, 2**14, 8)]:
        k, size = balanced_chunks(P, rows, W), balanced_chunk_poses(P, rows, W)
        before = plan_chunks(P, size, {}, k)
        plan = split_last_round(before, W)
        assert [c.start for c, _ in plan] == [0] + [c.stop for c, _ in plan[:-1]] and plan[-1][0].stop == P
        head = len(before) - min(W, len(before))
        assert plan[:head] == before[:head]
        last = [c.stop - c.start for c, _ in plan[head:]]
        assert max(last) <= -(-size // 2) or size == 1
    assert [c.stop - c.start for c, _ in split_last_round(plan_chunks(105, 18, {}, 6), 2)] == [17, 18, 17, 18,
                                                                                               8, 9, 9, 9]
    done = {(96, 105): {"x": 1}}
    plan = split_last_round(plan_chunks(105, 18, done, None), 2)  # 72-90 and 90-96 are the last to run
    assert plan[-1] == (slice(96, 105), {"x": 1}) and [c.stop for c, _ in plan] == [18, 36, 54, 72, 81, 90, 93, 96,
                                                                                     105]
    assert split_last_round(plan_chunks(105, 18, {}, 6), 1) == plan_chunks(105, 18, {}, 6)


def test_the_poses_are_shared_out_in_exactly_the_balanced_number_of_chunks():
    """Where chunks of the bound would be an odd count (105 poses, at most 4 per chunk: 27), the driver's plan has
    a multiple of the workers (28 chunks of 3 or 4 poses), contiguous and covering every pose once."""
    from kinsens.montecarlo.checkpoint import plan_chunks
    from kinsens.montecarlo.driver import balanced_chunk_poses, balanced_chunks

    for P, rows, W in [(105, 16384 * 14, 2), (105, 57760, 2), (1000, 2**16 * 14, 2), (105, 57760, 3), (3, 10, 2),
                       (1, 10**9, 4), (64, 2**14, 8)]:
        k, size = balanced_chunks(P, rows, W), balanced_chunk_poses(P, rows, W)
        plan = plan_chunks(P, size, {}, k)
        sizes = [c.stop - c.start for c, part in plan]
        assert len(plan) == k and (k % W == 0 or k == P), (P, rows, W)
        assert [c.start for c, _ in plan] == [0] + [c.stop for c, _ in plan[:-1]] and plan[-1][0].stop == P
        assert max(sizes) - min(sizes) <= 1 and max(sizes) <= max(1, 2**20 // rows) and max(sizes) == size
    assert balanced_chunks(105, 16384 * 14, 2) == 28
    # resuming: the finished ranges are kept and the gaps filled with chunks of at most ``size``
    plan = plan_chunks(10, 4, {(0, 3): {"x": 1}}, 4)
    assert [(c.start, c.stop, part is not None) for c, part in plan] == [(0, 3, True), (3, 7, False),
                                                                         (7, 10, False)]


def test_warm_up_starts_the_workers_the_monte_carlo_then_uses(par2):
    """start_workers' tasks run in the reusable loky executor that the chunk tasks then reach (same pids)."""
    import os

    from joblib import Parallel, delayed, parallel_config

    from kinsens.montecarlo.workers import start_workers

    from kinsens.montecarlo.designs import ResampleRecipe, sample_methods
    from kinsens.montecarlo.driver import task_designs
    from kinsens.seeds import study_seeds

    cfg = MCConfig(samples=32, n_jobs=2, backend="loky")
    q = par2.inverse(np.array([[0.0, 560.0]]))
    tol = tolerance_set(par2.sources, linear=0.1, angular=0.1)
    seeds = study_seeds(5)
    design = task_designs(["sobol", "morris"], tol, cfg, seeds, sample_methods(["sobol", "morris"], tol, cfg, seeds))[0]
    pids = start_workers(par2, ("closed-loop", "chain-sum"), q, cfg, design,
                         ResampleRecipe.of(32, 10, seeds["bootstrap"])).wait()
    assert len(set(pids)) == 2 and os.getpid() not in pids  # one task per worker
    with parallel_config(backend="loky", n_jobs=2):
        later = set(Parallel()(delayed(os.getpid)() for _ in range(8)))
    assert later <= set(pids)
    assert start_workers(par2, ("closed-loop",), q, MCConfig(samples=32, n_jobs=1)).wait() == []


def _draw_in_this_process(recipe):
    from kinsens.montecarlo.designs import _cached_design, design_arrays, design_sources

    first = design_sources(recipe)
    misses = _cached_design.cache_info().misses
    again = design_sources(recipe)  # a second chunk of the same study: no new draw, the same arrays
    return design_arrays(recipe), again is first and _cached_design.cache_info().misses == misses


@pytest.mark.parametrize("second_order", [False, True])
def test_design_rebuilt_in_a_worker_is_the_parents_bit_for_bit(second_order):
    """A task carries the recipe; the worker's draw equals the parent's arrays exactly (and SALib's samplers)."""
    import pickle

    from joblib import Parallel, delayed
    from SALib.sample import fast_sampler, latin
    from SALib.sample import morris as morris_sampler
    from SALib.sample import sobol as salib_sobol

    from kinsens.montecarlo.designs import Design, sample_methods
    from kinsens.mechanisms import PAR2
    from kinsens.seeds import seed_int, study_seeds

    m = PAR2()
    tol = tolerance_set(m.sources, linear=0.1, angular=0.1, distribution="normal",
                        overrides={"phi21": 0.0, "La1": 0.3})
    cfg = MCConfig(samples=64, trajectories=6, second_order=second_order)
    seeds = study_seeds(2024)
    methods = ["sobol", "morris", "efast", "delta"]
    design = sample_methods(methods, tol, cfg, seeds)
    blob = pickle.dumps(design)
    assert isinstance(design, Design) and len(blob) < 8000  # the recipe, not the arrays
    parent = {k: np.array(v) for k, v in design.items()}
    assert len(pickle.dumps(design)) == len(blob)  # drawing does not make it heavier
    # the former sample_methods: SALib's samplers, drawn in the parent
    prob = tol.salib_problem()
    box = {"num_vars": prob["num_vars"], "names": prob["names"], "bounds": [[-a, a] for a in tol.t[tol.active]]}
    ref = {"sobol": salib_sobol.sample(prob, 64, calc_second_order=second_order, scramble=True,
                                       seed=seed_int(seeds["sobol"])),
           "morris": morris_sampler.sample(box, 6, num_levels=cfg.morris_levels, seed=seed_int(seeds["morris"])),
           "efast": fast_sampler.sample(prob, 65, M=4, seed=seed_int(seeds["efast"])),
           "delta": latin.sample(prob, 64, seed=seed_int(seeds["delta"]))}
    for k in methods:
        assert parent[k].shape == (design.n_rows(k), len(m.sources))
        assert not parent[k][:, ~tol.active].any()  # fixed sources: zero columns
        assert parent[k][:, tol.active].tobytes() == np.asarray(ref[k], float).tobytes(), k
    stats = Design(design.recipe.only(["morris"], _stats=seeds["stats"]))
    assert stats.n_rows("_stats") == 64
    assert stats["_stats"].tobytes() == tol.sample(64, np.random.default_rng(seeds["stats"])).tobytes()
    # in two loky workers (fresh processes): the same bytes, drawn once per process
    out = Parallel(n_jobs=2, backend="loky")(delayed(_draw_in_this_process)(design.recipe) for _ in range(2))
    for arrays, cached in out:
        assert cached and set(arrays) == set(methods)
        for k in methods:
            assert arrays[k].dtype == parent[k].dtype and arrays[k].tobytes() == parent[k].tobytes(), k
    src = design.sources()  # what the chunks of this process read: shared, read-only
    for X in (src["sobol"].A, src["sobol"].B, src["morris"], src["efast"], src["delta"]):
        with pytest.raises(ValueError):
            X[0, 0] = 1.0
    assert src["sobol"].A.nbytes + src["sobol"].B.nbytes == 2 * 64 * int(tol.active.sum()) * 8  # 2 N D floats
    with pytest.raises(TypeError):
        design["extra"] = parent["sobol"]


def test_recipe_tasks_equal_pre_drawn_arrays(par2_small):
    """The tasks carrying the recipe and the tasks carrying the parent's arrays give the same bits."""
    from kinsens.montecarlo.designs import sample_methods
    from kinsens.seeds import study_seeds

    m, ws = par2_small
    tol = tolerance_set(m.sources, linear=0.1, angular=0.1)
    cfg = MCConfig(samples=128, bootstrap=20, spec_mm=0.5, n_jobs=2, chunk_poses=4)
    X = sample_methods(["sobol", "morris"], tol, cfg, study_seeds(5))
    runs = [run_monte_carlo(m, "closed-loop", ws.q, tol, ["sobol", "morris"], cfg, 5, labels=ws.labels,
                            points=ws.points, samples=s) for s in (None, X, {k: np.array(v) for k, v in X.items()})]
    for r in runs[1:]:
        assert r.n_rows == runs[0].n_rows == {"sobol": 128 * 14, "morris": cfg.trajectories * 13}
        for a, b in zip(_frames(runs[0]), _frames(r)):
            pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_exact_maps_are_per_machine_so_row_blocks_change_no_bit(monkeypatch):
    """The kernel evaluates the exact map FK_ROWS rows at a time: every registered mechanism and model gives the
    same bits for the rows in blocks as in one call (odd block sizes, realistic tolerances)."""
    from kinsens.mechanisms import MECHANISMS
    from kinsens.montecarlo import kernel

    rng = np.random.default_rng(3)
    for key, cls in sorted(MECHANISMS.items()):
        for mech in cls.examples():
            q = mech.example_poses()[:3]
            scale = np.where(mech.groups == "linear", 0.05, 0.05 * np.pi / 180)
            X = rng.uniform(-1.0, 1.0, size=(301, mech.n_sources)) * scale
            for model in mech.models:
                e, ok = mech.error(model, q, X)
                monkeypatch.setattr(kernel, "FK_ROWS", 37)
                eb, okb = kernel.exact_errors(mech, model, q, X)
                monkeypatch.setattr(kernel, "FK_ROWS", 2**16)
                assert eb.dtype == e.dtype and eb.tobytes() == e.tobytes(), (key, model)
                assert np.array_equal(okb, ok), (key, model)


def test_merger_folds_packed_spec_flags_exactly():
    """all_meet travels 8 flags to a byte; folded in any order (and with a bool part of an earlier version's
    checkpoint) it equals the & over every pose."""
    from kinsens.montecarlo.driver import ChunkMerger

    rng = np.random.default_rng(1)
    n = 13  # not a multiple of 8: the padding bits must not count
    flags = rng.random((5, n)) < 0.8
    parts = [(slice(0, 2), flags[:2]), (slice(2, 3), flags[2:3]), (slice(3, 5), flags[3:])]
    for order, legacy in (((2, 0, 1), None), ((0, 1, 2), 1)):
        m = ChunkMerger(5)
        for i in order:
            c, f = parts[i]
            part = {"n_rows": np.full(c.stop - c.start, n), "p_meet": f.mean(axis=1)}
            if i == legacy:
                part["all_meet"] = f.all(axis=0)
            else:
                part["all_meet_bits"] = np.packbits(f.all(axis=0))
            m.add(c, part)
        out = m.result()
        assert "all_meet_bits" not in out and out["all_meet"].dtype == bool
        np.testing.assert_array_equal(out["all_meet"], flags.all(axis=0))
        np.testing.assert_array_equal(out["p_meet"], flags.mean(axis=1))


def test_chunk_tasks_keep_temporaries_for_reuse_and_give_them_back_where_asked(monkeypatch):
    """glibc's thresholds during a chunk task; a process started with MALLOC_TRIM_THRESHOLD_ (dask's workers)
    gets its own back, and the freed memory trimmed, once no chunk task has run for IDLE_GIVE_BACK_S: not
    between back-to-back tasks, not while another thread's task runs."""
    import threading
    import time

    from kinsens.montecarlo import kernel

    class Lib:
        def __init__(self):
            self.calls = []

        def mallopt(self, k, v):
            self.calls.append((k, v))
            return 1

        def malloc_trim(self, pad):
            self.calls.append(("trim", pad))
            return 1

    during = [(-3, 32 * 2**20), (-1, 256 * 2**20)]
    back = [(-1, 65536), (-3, 128 * 1024), ("trim", 0)]

    def settle():
        t = kernel._HEAP.timer
        if t is not None:
            t.join(5)

    lib = Lib()
    monkeypatch.setattr(kernel, "_LIBC", lib)
    monkeypatch.setattr(kernel, "IDLE_GIVE_BACK_S", 0.05)
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with kernel.reused_temporaries():
        pass
    settle()
    assert lib.calls == during and kernel._HEAP.timer is None  # nothing to give back
    lib.calls.clear()
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    with pytest.raises(RuntimeError), kernel.reused_temporaries():
        raise RuntimeError  # given back after errors too
    settle()
    assert lib.calls == during + back
    lib.calls.clear()
    monkeypatch.setattr(kernel, "IDLE_GIVE_BACK_S", 30.0)  # back-to-back tasks: the pending give-back cancelled
    with kernel.reused_temporaries():
        pass
    first = kernel._HEAP.timer
    with kernel.reused_temporaries():
        assert not first.is_alive() or first.finished.is_set()
        assert kernel._HEAP.active == 1 and kernel._HEAP.timer is None
    assert lib.calls == during + during and kernel._HEAP.timer is not None
    kernel._HEAP.timer.cancel()
    kernel._HEAP.timer = None
    lib.calls.clear()
    monkeypatch.setattr(kernel, "IDLE_GIVE_BACK_S", 0.0)  # two threads' tasks: nothing given back while one runs
    inside, release = threading.Event(), threading.Event()

    def other():
        with kernel.reused_temporaries():
            inside.set()
            release.wait(5)

    th = threading.Thread(target=other)
    th.start()
    inside.wait(5)
    with kernel.reused_temporaries():
        pass
    time.sleep(0.05)
    assert "trim" not in [c[0] for c in lib.calls]
    release.set()
    th.join(5)
    settle()
    assert lib.calls[-3:] == back and [c[0] for c in lib.calls].count("trim") == 1
    monkeypatch.setattr(kernel, "_LIBC", None)  # not glibc: nothing
    with kernel.reused_temporaries():
        pass


def _mapped(a) -> bool:
    """Whether ``a`` (an array) is backed by a file mapping (a joblib memmap or a view of one)."""
    import mmap

    while a is not None:
        if isinstance(a, (np.memmap, mmap.mmap)):
            return True
        a = getattr(a, "base", None)
    return False


def _received_mapped(design) -> list:
    """In a worker: which kept sources of ``design`` (as received by this task) are file-mapped."""
    from kinsens.montecarlo.designs import SaltelliRows, design_sources

    src = design_sources(design.recipe)
    arrays = [a for x in src.values() for a in ((x.A, x.B) if isinstance(x, SaltelliRows) else (x,))]
    return [_mapped(a) for a in arrays]


def test_workers_keep_no_memory_map_of_a_carried_design(par2):
    """A carried design larger than joblib's max_nbytes arrives as memmaps; a worker keeps in-memory copies (the
    same bits), so that joblib can delete its temporary files when the parallel call ends instead of retrying
    for ~1.1 s."""
    from joblib import Parallel, delayed

    from kinsens.montecarlo.designs import SaltelliRows, design_sources, sample_methods
    from kinsens.montecarlo.driver import task_designs
    from kinsens.seeds import study_seeds

    tol = tolerance_set(par2.sources, linear=0.1, angular=0.1)
    cfg = MCConfig(samples=16384, n_jobs=2)  # A and B: 16384 x 12 floats, 1.6 MB each (> 1 MB)
    seeds = study_seeds(3)
    design = task_designs(["sobol"], tol, cfg, seeds, sample_methods(["sobol"], tol, cfg, seeds))[0]
    parent = design_sources(design.recipe)["sobol"]
    assert isinstance(parent, SaltelliRows) and parent.A.nbytes > 2**20
    got = Parallel(n_jobs=2, backend="loky", max_nbytes="1M")(
        delayed(_received_mapped)(design.carrying_sources()) for _ in range(4))
    assert got == [[False, False]] * 4
    # the copies are the parent's bits
    bits = Parallel(n_jobs=2, backend="loky", max_nbytes="1M")(
        delayed(lambda d: design_sources(d.recipe)["sobol"].A.tobytes())(design.carrying_sources())
        for _ in range(2))
    assert all(b == parent.A.tobytes() for b in bits)


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="glibc's heap and getrusage faults")
def test_a_second_run_reuses_the_heap_instead_of_faulting_it_in_again(par2, monkeypatch):
    """The flagship's chunk size (N = 4096, 18 poses per chunk: ~75 MB of temporaries) in this process, twice:
    the second run finds its memory in glibc's heap (the 64 MiB trim threshold gave ~6,500 page faults here).

    Without ``MALLOC_TRIM_THRESHOLD_``, which asks for the memory back after every chunk (and which a dask
    ``LocalCluster`` started earlier in this process leaves in ``os.environ``)."""
    import resource

    from kinsens.montecarlo import kernel

    if kernel._LIBC is None:
        pytest.skip("not glibc")
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    ws = rectangle(par2, REF_X, REF_Z, (6, 6))
    tol = tolerance_set(par2.sources, linear=0.1, angular=0.1)
    cfg = MCConfig(samples=4096, bootstrap=100, n_jobs=1, chunk_poses=18, convergence=False)

    def run():
        return run_monte_carlo(par2, "closed-loop", ws.q, tol, ["sobol"], cfg, 1, labels=ws.labels,
                               points=ws.points)

    run()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    run()
    assert resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before < 1500


def test_direction_statistics_equal_the_nan_functions_bit_for_bit(par2):
    """dir_mean / dir_std / dir_pct: where every machine assembles, the plain numpy reductions give the very bits
    of nanmean / nanstd / nanpercentile (which the kernel uses only when a machine failed); p95 is
    np.percentile's. 256 samples: 3,584 rows per pose, past percentile_rows' whole-row sort."""
    from kinsens.montecarlo.designs import MCConfig, sample_methods
    from kinsens.montecarlo.kernel import CAPABILITY_PERCENTILES, chunk_task, exact_errors
    from kinsens.seeds import spawn, study_seeds
    from kinsens.study.tolerances import tolerance_set

    q = par2.inverse(np.array([[0.0, 560.0], [40.0, 520.0], [-60.0, 600.0]]))
    tol = tolerance_set(par2.sources, linear=0.05, angular=0.05)
    cfg = MCConfig(samples=256, bootstrap=10, n_jobs=1, convergence=False)
    seeds = study_seeds(5)
    X = dict(sample_methods(["sobol"], tol, cfg, seeds))
    res = chunk_task(par2, "closed-loop", q, par2.jacobian("closed-loop", q), tol.active, X, None,
                     spawn(seeds["pose"], len(q)), cfg, [])
    e, ok, _ = exact_errors(par2, "closed-loop", q, X["sobol"], J=par2.jacobian("closed-loop", q)[:, :2])
    assert ok.all()
    ep = e[[r for _, r in par2.group_rows()][0]]
    assert res["dir_mean"].tobytes() == np.nanmean(ep, axis=2).T.tobytes()
    assert res["dir_std"].tobytes() == np.nanstd(ep, axis=2, ddof=1).T.tobytes()
    assert res["dir_pct"].tobytes() == np.nanpercentile(ep, CAPABILITY_PERCENTILES, axis=2).transpose(2, 1, 0).tobytes()
    assert res["p95"].tobytes() == np.percentile(np.sqrt(np.einsum("kpn,kpn->pn", ep, ep)), 95, axis=1).tobytes()


def test_threading_backend_from_a_fresh_process():
    """The threading backend in a fresh process: the first chunks, two threads at once, build every compiled
    kernel (PAR2's, the percentiles', Morris') once and give the sequential run's numbers."""
    import subprocess
    import sys

    code = """
import numpy as np
from kinsens.mechanisms.par2 import PAR2
from kinsens.montecarlo import MCConfig, run_monte_carlo
from kinsens.study.tolerances import tolerance_set
from kinsens.study.workspace import rectangle
m = PAR2()
ws = rectangle(m, (-50, 50), (500, 600), (4, 3))
tol = tolerance_set(m.sources, linear=0.05, angular=0.05)
out = []
for backend, n_jobs in (("threading", 2), ("sequential", 1)):
    for model in ("closed-loop", "chain-sum"):
        cfg = MCConfig(samples=1024, bootstrap=20, n_jobs=n_jobs, backend=backend, chunk_poses=1, convergence=False)
        r = run_monte_carlo(m, model, ws.q, tol, ["sobol", "morris"], cfg, 3, labels=ws.labels, points=ws.points)
        out.append({k: np.asarray(v) for k, v in r.per_pose.items() if not isinstance(v, dict)})
for a, b in zip(out[:2], out[2:]):
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
print("ok")
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-3000:]
