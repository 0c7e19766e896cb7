"""A killed run resumes from its checkpoints and gives byte-identical CSVs."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import kinsens
from kinsens.montecarlo.checkpoint import plan_chunks
from kinsens.pipeline import checkpoint_folder

ROOT = Path(__file__).resolve().parents[1]
FLAGSHIP = (ROOT / "studies" / "par2_paper.toml").read_text()


def test_plan_covers_the_poses_with_finished_ranges_first():
    done = {(4, 10): "a", (12, 13): "b"}
    plan = plan_chunks(20, 3, done)
    covered = [(c.start, c.stop) for c, _ in plan]
    assert covered == [(0, 3), (3, 4), (4, 10), (10, 12), (12, 13), (13, 16), (16, 19), (19, 20)]
    assert [p for _, p in plan if p is not None] == ["a", "b"]


def small_study(tmp_path, run=""):
    p = tmp_path / f"s{len(run)}.toml"
    p.write_text(FLAGSHIP.replace("grid = [15, 7]", "grid = [5, 3]").replace('methods = ["sobol", "morris"]',
                                                                             'methods = ["sobol"]')
                 + (f"\n[run]\n{run}" if run else ""))
    return p


def test_resumed_api_run_is_bit_identical_for_another_chunk_size(tmp_path):
    p = small_study(tmp_path)
    ck = tmp_path / "ck"
    clean = kinsens.load_study(p).run(quick=True, n_jobs=1)
    a = kinsens.load_study(small_study(tmp_path, "chunk_poses = 4\n")).run(quick=True, n_jobs=1, checkpoint=ck)
    files = sorted(f.name for f in ck.iterdir())
    assert files and all(f.endswith(".pkl") for f in files)
    b = kinsens.load_study(p).run(quick=True, n_jobs=1, checkpoint=ck)  # another chunk size: ranges reused
    for key in ("gsa", "gsa_poses", "errors", "ranking"):
        for other in (a, b):
            x, y = clean.frames[key], other.frames[key]
            assert x.equals(y), key  # same machine: bit-identical
    # a different sample size is another study: nothing reused
    c = kinsens.load_study(p).run(quick=True, n_jobs=1, samples=128, checkpoint=ck)
    assert not np.allclose(c.frames["gsa"]["value"].to_numpy(), clean.frames["gsa"]["value"].to_numpy())


def test_a_run_with_every_range_checkpointed_dispatches_nothing_and_warns_nothing(tmp_path, recwarn):
    """Every chunk reused (a run killed after its Monte-Carlo): no task is dispatched, and joblib has no
    unstarted generator to close (it warned '0 tasks which were still being processed ... cancelled')."""
    p = small_study(tmp_path)
    ck = tmp_path / "ck"
    a = kinsens.load_study(p).run(quick=True, n_jobs=2, checkpoint=ck)
    saved = {f.name: f.stat().st_mtime_ns for f in ck.iterdir()}
    recwarn.clear()
    b = kinsens.load_study(p).run(quick=True, n_jobs=2, checkpoint=ck)
    assert saved and {f.name: f.stat().st_mtime_ns for f in ck.iterdir()} == saved  # every range reused
    assert not [str(w.message) for w in recwarn if "cancelled" in str(w.message)]
    assert a.frames["gsa"].equals(b.frames["gsa"])


FLAG = FLAGSHIP.replace("grid = [15, 7]", "grid = [7, 4]") + "\n[run]\nchunk_poses = 3\n"
ENV = {**os.environ, "PYTHONHASHSEED": "0"}


def _flag_cmd(study):
    return [sys.executable, "-m", "kinsens", "run", str(study), "--quick", "--no-figures", "--n-jobs", "1"]


@pytest.fixture(scope="module")
def flag_clean(tmp_path_factory):
    """An uninterrupted CLI run of FLAG (its folder and wall time): the reference of the resume test, the previous
    report of the SIGTERM test."""
    d = tmp_path_factory.mktemp("flag_clean")
    study, clean = d / "flag.toml", d / "clean"
    study.write_text(FLAG)
    t0 = time.perf_counter()
    subprocess.run(_flag_cmd(study) + ["--out", str(clean), "--quiet"], check=True, env=ENV, capture_output=True)
    return clean, time.perf_counter() - t0


def test_sigkilled_cli_run_resumes_with_byte_identical_csvs(tmp_path, flag_clean):
    study = tmp_path / "flag.toml"
    study.write_text(FLAG)
    (clean, t_clean), killed = flag_clean, tmp_path / "killed"
    cmd = _flag_cmd(study)
    ck = checkpoint_folder(killed)
    proc = subprocess.Popen(cmd + ["--out", str(killed), "--quiet"], env=ENV, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and (not ck.is_dir() or len(list(ck.glob("*.pkl"))) < 4):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n_saved = len(list(ck.glob("*.pkl")))
    assert n_saved >= 4 and not killed.exists()
    t0 = time.perf_counter()
    r = subprocess.run(cmd[:-1] + ["2", "--out", str(killed)], env=ENV, capture_output=True, text=True)
    t_resumed = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    assert "resumed:" in r.stderr and "Monte-Carlo pose ranges reused" in r.stderr
    # said when the Monte-Carlo stage ends, before the stages after it
    assert r.stderr.index("monte_carlo done") < r.stderr.index("resumed:") < r.stderr.index("compare done")
    assert not ck.exists()  # removed once the report is written
    for f in sorted(clean.glob("*.csv*")):
        assert f.read_bytes() == (killed / f.name).read_bytes(), f.name
    print(f"clean {t_clean:.1f} s, resumed {t_resumed:.1f} s with {n_saved} ranges reused")


def test_sigterm_keeps_the_previous_report_and_the_checkpoints(tmp_path, flag_clean):
    study = tmp_path / "flag.toml"
    study.write_text(FLAG)
    out = tmp_path / "out"
    cmd = _flag_cmd(study) + ["--out", str(out), "--quiet"]
    shutil.copytree(flag_clean[0], out)  # the previous report: a completed run of the same study
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    ck = checkpoint_folder(out)
    proc = subprocess.Popen(cmd + ["--fresh"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and (not ck.is_dir() or len(list(ck.glob("*.pkl"))) < 2):
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 143 and len(err.strip().splitlines()) == 1 and "SIGTERM" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the previous report, byte for byte
    assert len(list(ck.glob("*.pkl"))) >= 2  # kept for a resume
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["flag.toml", "out", ck.name])  # no temp folder
