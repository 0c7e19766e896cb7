"""Every reproducer of issue 13 (items 1, 2): one line naming the file and key, exit 2, fast, nothing written."""

from __future__ import annotations

import os
import re
import signal
import socket
import time
from pathlib import Path

import pytest

from kinsens.cli import main

from .fuzz_long import INTMAX, ROOT, snapshot, with_value

LIMIT_S = 5.0


def _run(tmp_path, capsys, text_or_bytes, *extra, name="study.toml", dry_run=False, quick=True):
    """Run the CLI as the issue did; return (status, stderr lines, seconds). Asserts nothing was written."""
    study = tmp_path / name
    if isinstance(text_or_bytes, bytes):
        study.write_bytes(text_or_bytes)
    else:
        study.write_text(text_or_bytes, encoding="utf-8")
    out = tmp_path / "out"
    before = snapshot(tmp_path)
    args = ["run", str(study), "--out", str(out), *(["--quick"] if quick else []), "--no-figures", *extra]
    if dry_run:
        args.append("--dry-run")
    t0 = time.perf_counter()
    rc = main(args)
    dt = time.perf_counter() - t0
    cap = capsys.readouterr()
    assert snapshot(tmp_path) == before, "something was written"
    assert "Traceback" not in cap.err
    return rc, [ln for ln in cap.err.splitlines() if ln.strip()], dt, study


def _assert_clean(rc, lines, dt, study, where, allowed=None):
    assert rc == 2, lines
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("kinsens: error: "), line
    assert str(study) in line, line
    assert where in line, line
    if allowed is not None:
        assert re.search(allowed, line), line
    assert dt < LIMIT_S, f"{dt:.1f} s"


# (study, dotted key, value, "[section] key" expected, regex of the allowed range)
REPRODUCERS = [
    # non-finite or absurd magnitudes
    ("par2_paper", "tolerances.linear", 1e308, "[tolerances] linear", r"in \[0, 1\.25\] \(mm\)"),
    ("par2_paper", "tolerances.angular", 1e308, "[tolerances] angular", r"in \[0, 5\] \(deg\)"),
    ("par2_paper", "tolerances.linear", 1000.0, "[tolerances] linear", r"in \[0, 1\.25\]"),
    ("par2_paper", "tolerances.linear", INTMAX, "[tolerances] linear", r"in \[0, 1\.25\]"),
    ("par2_paper", "tolerances.linear", float("inf"), "[tolerances] linear", r"finite number"),
    ("par2_paper", "tolerances.angular", float("nan"), "[tolerances] angular", r"finite number"),
    ("par2_normal", "tolerances.k", 1e300, "[tolerances] k", r"in \[1, 10\]"),
    ("par2_normal", "tolerances.k", 1e-300, "[tolerances] k", r"in \[1, 10\]"),
    ("par2_normal", "tolerances.sources.Lb1", 1e308, "[tolerances.sources] Lb1", r"in \[0, 1\.25\]"),
    ("par2_normal", "tolerances.sources.Lb1", INTMAX, "[tolerances.sources] Lb1", r"in \[0, 1\.25\]"),
    ("par2_normal", "tolerances.sources.phi11", 1e308, "[tolerances.sources] phi11", r"in \[0, 5\] \(deg\)"),
    # sizes that cannot be allocated
    ("par2_paper", "analysis.samples", 16777216, "[analysis] samples", r"power of 2 in \[4, 1048576\]"),
    ("par2_paper", "design.mc_samples", 1e9, "[design] mc_samples", r"must be an integer"),
    ("par2_paper", "design.mc_samples", 10**9, "[design] mc_samples", r"in \[16, 1048576\]"),
    ("par2_paper", "analysis.bootstrap", 1e9, "[analysis] bootstrap", r"must be an integer"),
    ("par2_paper", "analysis.bootstrap", 10**9, "[analysis] bootstrap", r"in \[2, 10000\]"),
    ("par2_paper", "workspace.grid", [100000, 100000], "[workspace] grid", r"at most 100000 nodes in all"),
    ("puma560", "workspace.samples", INTMAX, "[workspace] samples", r"in \[1, 100000\]"),
    ("vector_chain", "workspace.samples", INTMAX, "[workspace] samples", r"in \[1, 100000\]"),
    ("puma560", "points.samples", INTMAX, "[points] samples", r"in \[1, 10000\]"),
    ("vector_chain", "points.samples", INTMAX, "[points] samples", r"in \[1, 10000\]"),
    # duplicates
    ("par2_paper", "analysis.models", ["chain-sum", "chain-sum"], "[analysis] models", r"each entry once"),
    ("par2_paper", "analysis.methods", ["sobol", "sobol"], "[analysis] methods", r"each entry once"),
    # names (item 0 made them safe; here through the CLI)
    ("par2_paper", "study.name", "..", "[study] name", r"1 to 100 characters"),
    ("par2_paper", "study.name", "a\u0000b", "[study] name", r"1 to 100 characters"),
    ("par2_paper", "study.name", "x" * 300, "[study] name", r"1 to 100 characters"),
    # hangs and OOM kills
    ("par2_paper", "workspace.grid", [3000, 3000], "[workspace] grid", r"at most 100000 nodes in all"),
    ("par2_paper", "workspace.grid", [1, 1000000], "[workspace] grid", r"at most 100000 nodes in all"),
    ("par2_paper", "analysis.trajectories", 1e9, "[analysis] trajectories", r"must be an integer"),
    ("par2_paper", "analysis.trajectories", 10**9, "[analysis] trajectories", r"in \[2, 10000\]"),
    # accepted before, refused now
    ("par2_paper", "tolerances.angular", 360.0, "[tolerances] angular", r"in \[0, 5\] \(deg\)"),
    ("par2_paper", "tolerances.angular", 1e6, "[tolerances] angular", r"in \[0, 5\] \(deg\)"),
    ("par2_paper", "analysis.morris_levels", 1e9, "[analysis] morris_levels", r"must be an integer"),
    ("par2_paper", "analysis.morris_levels", 10**9, "[analysis] morris_levels", r"even integer in \[2, 32\]"),
    ("par2_paper", "run.n_jobs", 10**9, "[run] n_jobs", r"in \[-1024, 1024\]"),
]


@pytest.mark.parametrize("study,key,value,where,allowed", REPRODUCERS,
                         ids=[f"{s}:{k}={str(v)[:20]}" for s, k, v, *_ in REPRODUCERS])
def test_reproducer(tmp_path, capsys, study, key, value, where, allowed):
    rc, lines, dt, path = _run(tmp_path, capsys, with_value(study, key, value))
    _assert_clean(rc, lines, dt, path, where, allowed)


def test_puma_joint_grid_of_a_million_poses(tmp_path, capsys):
    text = with_value("puma560", "workspace.samples", 0).replace("samples = 0\n", "grid = 10\n", 1)
    rc, lines, dt, path = _run(tmp_path, capsys, text)
    _assert_clean(rc, lines, dt, path, "[workspace] grid", r"10\^6 poses.*at most 100000.*at most 6")


def test_puma_a_million_samples(tmp_path, capsys):
    rc, lines, dt, path = _run(tmp_path, capsys, with_value("puma560", "workspace.samples", 1000000))
    _assert_clean(rc, lines, dt, path, "[workspace] samples", r"in \[1, 100000\]")


TEXT = (ROOT / "studies" / "par2_paper.toml").read_text()


@pytest.mark.parametrize("data,allowed", [
    (bytes(range(256)) * 4, r"is binary"),
    (TEXT.replace("par2_paper", "par2_päper").encode("latin-1"), r"is not UTF-8 text \(byte 0x[0-9a-f]{2} at offset \d+\)"),
    (TEXT.encode("utf-16"), r"is UTF-16 text"),
    (TEXT.encode("utf-16-le"), r"is binary|is not UTF-8"),
    (b"#" + b"x" * (2**20 + 10), r"at most 1048576 bytes"),
], ids=["binary", "latin-1", "utf-16", "utf-16-le-no-bom", "over-1MiB"])
def test_undecodable_study_files(tmp_path, capsys, data, allowed):
    rc, lines, dt, path = _run(tmp_path, capsys, data)
    _assert_clean(rc, lines, dt, path, "[file]", allowed)


def test_fifo_is_refused_without_reading(tmp_path, capsys):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    before = snapshot(tmp_path)
    t0 = time.perf_counter()
    rc = main(["run", str(fifo), "--out", str(tmp_path / "out"), "--quick", "--no-figures"])
    dt = time.perf_counter() - t0
    lines = capsys.readouterr().err.splitlines()
    assert snapshot(tmp_path) == before
    _assert_clean(rc, lines, dt, fifo, "[file]", r"named pipe \(FIFO\)")


def test_folder_and_device_are_refused(tmp_path, capsys):
    for target, what in ((tmp_path, "a folder"), (Path("/dev/null"), "a character device")):
        t0 = time.perf_counter()
        rc = main(["run", str(target), "--out", str(tmp_path / "out"), "--quick", "--no-figures"])
        lines = capsys.readouterr().err.splitlines()
        _assert_clean(rc, lines, time.perf_counter() - t0, target, "[file]", what)
    assert not (tmp_path / "out").exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_scheduler_where_nothing_listens(tmp_path, capsys):
    addr = f"tcp://127.0.0.1:{_closed_port()}"
    text = TEXT.replace("[design]", f'[run]\nbackend = "dask"\nscheduler = "{addr}"\n\n[design]')
    rc, lines, dt, path = _run(tmp_path, capsys, text)
    _assert_clean(rc, lines, dt, path, "[run] scheduler", r"no dask scheduler answers at")


def test_dask_scheduler_on_the_command_line(tmp_path, capsys):
    addr = f"tcp://127.0.0.1:{_closed_port()}"
    rc, lines, dt, _ = _run(tmp_path, capsys, TEXT, "--backend", "dask", "--scheduler", addr)
    assert rc == 2 and len(lines) == 1 and "<command line>: [--scheduler] no dask scheduler answers" in lines[0]
    assert dt < LIMIT_S


def test_dask_backend_without_dask_installed_is_refused_up_front(tmp_path, capsys, monkeypatch):
    """Without dask.distributed, --backend dask (or [run] backend = "dask") is one line naming where it was
    chosen, before any work and by --dry-run alike; run_study refuses it before it creates the folder."""
    import importlib.util

    from kinsens._validation import StudyError
    from kinsens.pipeline import run_study
    from kinsens.study.spec import load_study

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("distributed", "dask") else real(name, *a))
    for dry in (False, True):
        rc, lines, dt, path = _run(tmp_path, capsys, TEXT, "--backend", "dask", dry_run=dry)
        assert rc == 2 and len(lines) == 1, lines
        assert lines[0].startswith("kinsens: error: <command line>: [--backend] chooses the dask backend, which "
                                   "needs dask.distributed"), lines
        assert dt < 5, dt
        rc, lines, dt, path = _run(tmp_path, capsys, TEXT.replace("[design]", '[run]\nbackend = "dask"\n\n[design]'),
                                   dry_run=dry)
        assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"kinsens: error: {path}: [run] backend chooses "
                                                                   "the dask backend"), lines
    with pytest.raises(StudyError, match=r"\[--backend\] chooses the dask backend"):
        run_study(load_study(path), out=tmp_path / "api", backend="dask")
    assert not (tmp_path / "api").exists()


def test_dask_scheduler_that_never_answers_times_out(tmp_path, capsys, monkeypatch):
    """A filtered port (no RST): the connect times out after the short timeout, not dask's 30 s."""
    from kinsens import cli

    monkeypatch.setattr(cli, "SCHEDULER_TIMEOUT_S", 0.5)

    def hang(self, addr):
        time.sleep(0.6)
        raise TimeoutError("timed out")

    monkeypatch.setattr(socket.socket, "connect", hang)
    rc, lines, dt, _ = _run(tmp_path, capsys, TEXT, "--backend", "dask", "--scheduler", "tcp://127.0.0.1:8786")
    assert rc == 2 and len(lines) == 1 and "within 0.5 s (timed out)" in lines[0]
    assert dt < LIMIT_S


@pytest.mark.parametrize("n_jobs,capped", [(1000, r"is more than this machine's \d+ cores?; using \d+ workers"),
                                           (-1000, r"leaves no worker .* using 1 worker")])
def test_n_jobs_is_capped_with_one_warning(tmp_path, capsys, n_jobs, capped):
    rc, lines, dt, path = _run(tmp_path, capsys, with_value("par2_paper", "run.n_jobs", n_jobs), dry_run=True)
    assert rc == 0
    assert len(lines) == 1 and lines[0].startswith("kinsens: warning: ") and f"{path}: [run] n_jobs = {n_jobs} " in lines[0]
    assert re.search(capped, lines[0]), lines[0]
    assert dt < LIMIT_S


def test_n_jobs_on_the_command_line_is_capped(tmp_path, capsys):
    rc, lines, dt, _ = _run(tmp_path, capsys, TEXT, "--n-jobs", "1000", dry_run=True)
    assert rc == 0 and len(lines) == 1 and "<command line>: --n-jobs = 1000 is more than" in lines[0]


def test_cap_n_jobs():
    from kinsens.resources import cap_n_jobs, cpu_count

    c = cpu_count()
    assert cap_n_jobs(-1, "loky") == (c, None)
    assert cap_n_jobs(1, "threading") == (1, None)
    assert cap_n_jobs(c + 5, "loky")[0] == c and cap_n_jobs(c + 5, "loky")[1]
    assert cap_n_jobs(-1000, "loky")[0] == 1 and cap_n_jobs(-1000, "loky")[1]
    assert cap_n_jobs(1000, "dask") == (1000, None)
    assert cap_n_jobs(8, "sequential") == (1, None)


@pytest.mark.parametrize("args,where", [
    (["--samples", "16777216"], "[--samples] must be a power of 2 in [4, 1048576]"),
    (["--samples", "100"], "[--samples] must be a power of 2"),
    (["--n-jobs", "0"], "[--n-jobs] must be a non-zero integer"),
    (["--n-jobs", "1000000000"], "[--n-jobs] must be a non-zero integer in [-1024, 1024]"),
    (["--max-memory", "lots"], "[--max-memory] must be a size such as 4G"),
    (["--max-memory", "1M"], "[analysis] samples is too large for the memory: the study needs"),
    (["--scheduler", "tcp://127.0.0.1:1"], "[--scheduler] applies to --backend dask only"),
])
def test_bad_command_line_values(tmp_path, capsys, args, where):
    rc, lines, dt, _ = _run(tmp_path, capsys, TEXT, *args)
    assert rc == 2 and len(lines) == 1 and where in lines[0], lines
    assert dt < LIMIT_S


@pytest.mark.parametrize("args", [["--bogus"], ["--n-jobs", "x"], ["--backend", "spark"]])
def test_usage_mistakes_are_one_line(tmp_path, capsys, args):
    rc, lines, dt, _ = _run(tmp_path, capsys, TEXT, *args)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("kinsens: error: ")


def test_memory_limit_names_the_estimate_and_the_keys(tmp_path, capsys):
    text = with_value("par2_paper", "analysis.bootstrap", 10000).replace("grid = [15, 7]", "grid = [300, 300]")
    rc, lines, dt, path = _run(tmp_path, capsys, text, "--max-memory", "8G", quick=False)
    _assert_clean(rc, lines, dt, path, "[analysis] bootstrap is too large for the memory",
                  r"needs an estimated [\d.]+ (GiB|TiB).*more than the 8\.0 GiB of --max-memory 8G; reduce "
                  r"\[analysis\] bootstrap, \[workspace\] grid")


def test_default_memory_limit_is_the_available_memory(tmp_path, capsys, monkeypatch):
    from kinsens import resources

    monkeypatch.setattr(resources, "available_memory", lambda: 64 * 2**20)
    rc, lines, dt, path = _run(tmp_path, capsys, TEXT, quick=False)
    _assert_clean(rc, lines, dt, path, "is too large for the memory", r"of available memory \(MemAvailable\)")


@pytest.mark.parametrize("out", ["", ".", ".."])
def test_output_location_mistakes_are_one_line(tmp_path, capsys, monkeypatch, out):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    before = snapshot(tmp_path)
    rc = main(["run", str(study), "--out", out, "--quick", "--no-figures"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("kinsens: error: "), lines
    assert snapshot(tmp_path) == before


def test_dry_run_prints_the_estimate_and_writes_nothing(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    before = snapshot(tmp_path)
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert snapshot(tmp_path) == before
    for what in ("105 workspace poses", "FK evaluations: 12,449,088", "largest array:", "peak memory (estimate):",
                 "wall time (estimate):", "valid; a run would write"):
        assert what in out, out


def test_the_estimate_chunks_the_poses_as_the_driver_does(tmp_path):
    """Without [run] chunk_poses the driver shares the poses out in balanced chunks, their number a multiple of
    the workers: 45 poses of 57,760 rows (at most 18 per chunk) make 3 chunks of 15 in one process, 4 chunks of at
    most 12 for two workers; the estimate (and --dry-run) sizes the same chunks (it said 18: the memory bound)."""
    import dataclasses

    from kinsens.resources import estimate
    from kinsens.study.spec import load_study

    study = tmp_path / "s.toml"
    study.write_text((ROOT / "studies" / "par2_paper.toml").read_text().replace("grid = [15, 7]", "grid = [9, 5]"))
    spec = load_study(study)
    assert estimate(spec, measure=False, n_jobs=1).chunk_poses == 15
    assert estimate(spec, measure=False, n_jobs=2, backend="loky").chunk_poses == 12
    assert estimate(spec, measure=False, n_jobs=2, backend="sequential").chunk_poses == 15
    assert estimate(dataclasses.replace(spec, chunk_poses=7), measure=False, n_jobs=2).chunk_poses == 7


def test_estimate_counts_and_memory_terms():
    from kinsens.resources import estimate
    from kinsens.study.spec import load_study

    spec = load_study(ROOT / "studies" / "par2_paper.toml")
    est = estimate(spec, measure=False, n_jobs=1)
    # sobol N (D + 2) + morris T (D + 1) rows per pose, D = 12
    assert est.rows["workspace"] == 4096 * 14 + 32 * 13
    assert est.fk_evaluations == 2 * (105 * (4096 * 14 + 32 * 13) + 3 * 13 * 4096)
    assert est.chunk_poses == 2**20 // (4096 * 14 + 32 * 13)
    desc, nbytes, _ = est.largest_array
    assert nbytes == 3 * est.chunk_poses * est.rows["workspace"] * 8
    assert est.wall_time_s is None
    quick = estimate(spec, quick=True, measure=False)
    assert quick.rows["workspace"] == 256 * 14 + 8 * 13
    big = estimate(spec, samples=2**20, measure=False)
    assert big.peak_bytes > 10 * est.peak_bytes


def test_estimate_counts_the_figures_and_the_kept_preparations(monkeypatch):
    """The figure stage adds matplotlib and a figure in this process, and a forked process' own pages per
    other drawing process; --no-figures none of it. With numba, every kernel process keeps PAR2's
    preparations of the assembled Saltelli design (kept_floats per row and model)."""
    from kinsens import resources
    from kinsens.mechanisms import compiled
    from kinsens.study.spec import load_study

    spec = load_study(ROOT / "studies" / "par2_paper.toml")
    monkeypatch.setattr(resources, "cpu_count", lambda: 2)
    monkeypatch.setattr(resources, "fork_available", lambda: True)
    for n_jobs, forks in ((1, 0), (2, 1)):
        with_figs = resources.estimate(spec, measure=False, n_jobs=n_jobs, backend="loky")
        without = resources.estimate(spec, measure=False, n_jobs=n_jobs, backend="loky", figures=False)
        fig = resources._FIGURE_BYTES + forks * resources._FORK_BYTES
        assert with_figs.parts["figures"][0] == fig and "figures" not in without.parts
        # after the Monte-Carlo, on top of it (its chunks outweigh the precision design, which comes before it)
        assert with_figs.peak_bytes == pytest.approx(without.peak_bytes + 1.15 * fig, abs=1)
        assert "--no-figures" not in without.drivers() + with_figs.drivers()  # not a study key
    monkeypatch.setattr(compiled, "expected", lambda: True)
    est = resources.estimate(spec, measure=False, n_jobs=2, backend="loky")
    rows = 4096 * 14  # the Saltelli rows per pose, N (D + 2)
    assert est.parts["kept preparations"][0] == 2 * 8 * rows * (14 + 16)
    assert est.parts["processes"][0] == 2 * (resources._WORKER_BYTES + resources._NUMBA_BYTES) + \
        resources._LOKY_BYTES
    one = resources.estimate(spec, measure=False, n_jobs=1, backend="loky")  # the kernels run in this process
    monkeypatch.setattr(compiled, "expected", lambda: False)
    est = resources.estimate(spec, measure=False, n_jobs=2, backend="loky")
    assert "kept preparations" not in est.parts
    assert est.parts["processes"][0] == 2 * resources._WORKER_BYTES + resources._LOKY_BYTES
    one_numpy = resources.estimate(spec, measure=False, n_jobs=1, backend="loky")
    assert "processes" not in one.parts and "processes" not in one_numpy.parts
    assert one.peak_bytes - one_numpy.peak_bytes == pytest.approx(
        1.15 * (resources._NUMBA_BYTES + 8 * rows * (14 + 16)), abs=1)


def test_parse_size():
    from kinsens.resources import parse_size

    assert parse_size("4G") == 4 * 2**30
    assert parse_size("512MiB") == 512 * 2**20
    assert parse_size("1.5 GB") == int(1.5 * 2**30)
    assert parse_size("1000") == 1000
    for bad in ("", "-1", "0", "abc", "4X", "1e400"):
        with pytest.raises(ValueError):
            parse_size(bad)


def test_available_memory_is_positive():
    from kinsens.resources import available_memory

    m = available_memory()
    assert m is None or m > 0


# --------------------------------------------------------------------------- #
# item 2: internal errors, Ctrl-C, SIGTERM, --version
# --------------------------------------------------------------------------- #
def _tiny_study(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    return study


def test_internal_error_is_one_line_and_a_log(tmp_path, capsys, monkeypatch):
    from kinsens import pipeline

    cache = tmp_path / "cache"
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))

    def boom(*a, **k):
        raise RuntimeError("an internal bug")

    monkeypatch.setattr(pipeline, "run_study", boom)
    study = _tiny_study(tmp_path)
    rc = main(["run", str(study), "--out", str(tmp_path / "out"), "--quick", "--no-figures"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 1 and len(lines) == 1, lines
    logs = list((cache / "kinsens").glob("crash-*.log"))
    assert len(logs) == 1 and str(logs[0]) in lines[0]
    assert "RuntimeError: an internal bug" in logs[0].read_text() and "Traceback" in logs[0].read_text()
    assert not (tmp_path / "out").exists()


def test_internal_error_with_debug_prints_the_traceback(tmp_path, capsys, monkeypatch):
    from kinsens import pipeline

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(pipeline, "run_study", lambda *a, **k: 1 / 0)
    study = _tiny_study(tmp_path)
    rc = main(["--debug", "run", str(study), "--out", str(tmp_path / "out"), "--quick"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" in err and "ZeroDivisionError" in err
    assert not (tmp_path / "cache").exists()


def test_validation_value_error_is_exit_2(tmp_path, capsys, monkeypatch):
    from kinsens import pipeline
    from kinsens._validation import check_positive

    monkeypatch.setattr(pipeline, "run_study", lambda *a, **k: check_positive(-1.0, "x", "thing"))
    rc = main(["run", str(_tiny_study(tmp_path)), "--out", str(tmp_path / "out"), "--quick"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 2 and lines == ["kinsens: error: The 'x' parameter of thing must be a finite number > 0. "
                                 "Got -1.0 instead."]


def test_keyboard_interrupt_is_130(tmp_path, capsys, monkeypatch):
    from kinsens import pipeline

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run_study", interrupt)
    rc = main(["run", str(_tiny_study(tmp_path)), "--out", str(tmp_path / "out"), "--quick"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 130 and len(lines) == 1 and "interrupted" in lines[0]


def test_sigterm_is_143(tmp_path, capsys, monkeypatch):
    from kinsens import pipeline

    def terminate(*a, **k):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        raise AssertionError("SIGTERM was not handled")

    monkeypatch.setattr(pipeline, "run_study", terminate)
    before = signal.getsignal(signal.SIGTERM)
    rc = main(["run", str(_tiny_study(tmp_path)), "--out", str(tmp_path / "out"), "--quick"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 143 and len(lines) == 1 and "terminated (SIGTERM)" in lines[0]
    assert signal.getsignal(signal.SIGTERM) == before  # the handler is restored


def test_version(capsys):
    from kinsens import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"kinsens {__version__}"


@pytest.mark.parametrize("address,match", [
    ("http://127.0.0.1:8786", r"unknown transport 'http'"),
    ("tcp://", r"is not a scheduler address"),
    ("tcp://127.0.0.1:99999", r"is not a scheduler address"),
    ("tcp://no-such-host.invalid:8786", r"no dask scheduler answers at .* \(cannot resolve"),
])
def test_check_scheduler_messages(address, match):
    from kinsens._validation import StudyError
    from kinsens.resources import check_scheduler

    t0 = time.perf_counter()
    with pytest.raises(StudyError, match=match):
        check_scheduler(address, 1.0)
    assert time.perf_counter() - t0 < LIMIT_S


def test_check_scheduler_accepts_a_listening_port():
    from kinsens.resources import check_scheduler

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_scheduler(f"tcp://127.0.0.1:{s.getsockname()[1]}", 1.0)
        check_scheduler(f"127.0.0.1:{s.getsockname()[1]}", 1.0)


def _peak(text: str) -> str:
    return re.search(r"peak memory \(estimate\): (.*)", text).group(1)


def test_the_run_and_the_dry_run_size_the_figures_as_the_run_draws_them(tmp_path, capsys, monkeypatch):
    """--no-figures reaches the estimate from the command line and from run_study; the figure processes are
    counted for every backend, as the run forks them (kinsens.resources.figure_processes, also the pipeline's)."""
    from kinsens import pipeline, resources
    from kinsens.study.spec import load_study

    monkeypatch.setattr(resources, "cpu_count", lambda: 2)
    monkeypatch.setattr(resources, "fork_available", lambda: True)
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    peaks = {}
    for flags in ((), ("--no-figures",)):
        assert main(["run", str(study), "--out", str(tmp_path / "o"), "--dry-run", "--n-jobs", "2", *flags]) == 0
        peaks[flags] = _peak(capsys.readouterr().out)
    assert peaks[()] != peaks[("--no-figures",)]
    seen = []

    class Stop(Exception):
        pass

    def check(est, *a, **k):
        seen.append(est.parts.get("figures"))
        raise Stop

    monkeypatch.setattr(resources, "check_memory", check)
    spec = load_study(study)
    for figures in (True, False):
        with pytest.raises(Stop):
            pipeline.run_study(spec, out=tmp_path / "o", n_jobs=2, figures=figures)
    assert seen[0][0] == resources._FIGURE_BYTES + resources._FORK_BYTES and seen[1] is None
    for backend in ("sequential", "threading", "dask"):  # n_jobs = 2 forks one drawing process whatever the backend
        est = resources.estimate(spec, n_jobs=2, backend=backend, measure=False)
        assert est.parts["figures"][0] == resources._FIGURE_BYTES + resources._FORK_BYTES, backend
    assert resources.figure_processes(1) == 1 and resources.figure_processes(-1) == 2

    class Ctx:
        mc_config = pipeline.mc_config(spec, n_jobs=2, backend="sequential")

    assert pipeline._figure_processes(Ctx) == resources.figure_processes(2) == 2


def test_estimate_counts_a_local_dask_cluster_and_no_workers_without_a_monte_carlo(tmp_path, capsys, monkeypatch):
    """The 2-worker dask cluster a run starts on this machine is counted (a remote one is not); a study without
    Monte-Carlo methods starts no worker; a refusal where the figures weigh names --no-figures."""
    import dataclasses

    from kinsens import resources
    from kinsens.mechanisms import compiled
    from kinsens.study.spec import load_study

    monkeypatch.setattr(compiled, "expected", lambda: True)
    spec = load_study(ROOT / "studies" / "par2_paper.toml")
    local = resources.estimate(spec, n_jobs=2, backend="dask", measure=False)
    assert local.parts["processes"][0] == 2 * (resources._DASK_WORKER_BYTES + resources._NUMBA_BYTES)
    remote = resources.estimate(dataclasses.replace(spec, scheduler="tcp://10.0.0.1:8786"), n_jobs=2,
                                backend="dask", measure=False)
    assert "processes" not in remote.parts and "kept preparations" not in remote.parts
    none = dataclasses.replace(spec, methods=())
    est = resources.estimate(none, n_jobs=2, backend="loky", measure=False)
    assert "processes" not in est.parts and "worker designs" not in est.parts
    assert "--no-figures" in est.remedies()
    rc, lines, dt, path = _run(tmp_path, capsys, TEXT.replace('methods = ["sobol", "morris"]', "methods = []"),
                               "--max-memory", "120M", quick=False)
    assert rc == 2
    # _run passes --no-figures: the figures are not counted, so not named
    assert "--no-figures" not in lines[0] and "reduce [workspace] grid" in lines[0], lines


def test_a_scheduler_given_on_the_command_line_reaches_the_estimate(tmp_path, capsys, monkeypatch):
    """With --scheduler (or run_study's scheduler) the dask workers are the remote cluster's: the local
    2-worker cluster is not counted, as with the study's own [run] scheduler."""
    from kinsens import cli, pipeline, resources
    from kinsens.study.spec import load_study

    monkeypatch.setattr(resources, "check_scheduler", lambda *a, **k: None)  # no scheduler needs to listen
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    seen = []

    class Stop(Exception):
        pass

    def check(est, *a, **k):
        seen.append("processes" in est.parts)
        raise Stop

    peaks = []
    for extra in ((), ("--scheduler", "tcp://10.0.0.1:8786")):
        assert cli.main(["run", str(study), "--out", str(tmp_path / "o"), "--dry-run", "--backend", "dask",
                         *extra]) == 0
        peaks.append(_peak(capsys.readouterr().out))
    local = resources.estimate(load_study(study), backend="dask", measure=False)
    remote = resources.estimate(load_study(study), backend="dask", scheduler="tcp://10.0.0.1:8786", measure=False)
    assert "processes" in local.parts and "processes" not in remote.parts
    assert peaks == [resources.format_bytes(e.peak_bytes) for e in (local, remote)] and peaks[0] != peaks[1]
    monkeypatch.setattr(resources, "check_memory", check)
    spec = load_study(study)
    assert spec.scheduler is None
    for scheduler in (None, "tcp://10.0.0.1:8786"):
        with pytest.raises(Stop):
            pipeline.run_study(spec, out=tmp_path / "o", n_jobs=2, backend="dask", scheduler=scheduler)
    assert seen == [True, False]


def test_expected_imports_no_numba():
    import subprocess
    import sys

    code = ("import sys; from kinsens.mechanisms import compiled; compiled.expected(); "
            "assert 'numba' not in sys.modules, 'numba imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
