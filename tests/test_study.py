from pathlib import Path

import pytest

from kinsens._validation import StudyError
from kinsens.study.spec import load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]

EXAMPLE = """
[study]
name = "par2_paper"
seed = 12345

[mechanism]
type = "par2"
La = 400.0
Lb = 600.0
D = 150.0
d = 25.0

[workspace]
x = [-175.0, 175.0]
z = [485.0, 635.0]
grid = [15, 7]

[points]
layout = "paper13"

[tolerances]
linear = 0.1
angular = 0.1

[analysis]
models = ["chain-sum", "closed-loop"]

[design]
vital = ["Lb1", "Lb2", "phi21", "phi22"]
reduce_factor = 10
"""


def test_issue_example_parses():
    spec = parse_study(EXAMPLE, "ex.toml")
    assert spec.name == "par2_paper" and spec.seed == 12345
    assert spec.models == ("chain-sum", "closed-loop")
    assert spec.vital == ("Lb1", "Lb2", "phi21", "phi22")
    assert spec.workspace["grid"] == [15, 7]
    assert spec.methods == ()


@pytest.mark.parametrize("path", sorted((ROOT / "studies").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_studies_parse(path):
    load_study(path)


def _edit(old, new):
    assert old in EXAMPLE
    return EXAMPLE.replace(old, new)


BAD = [
    (_edit('name = "par2_paper"\n', ""), r"ex.toml: \[study\] missing required key 'name'"),
    (_edit("linear = 0.1", 'linear = "a"'), r"\[tolerances\] linear must be a number \(mm\). Got 'a' \(str\)"),
    (_edit("linear = 0.1", "linear = -0.1"), r"\[tolerances\] linear must be a number in \[0, 1.25\] \(mm\): at most 5 % of the smallest nominal "
     r"length, d1 = 25 mm.*Got -0.1"),
    (_edit('type = "par2"', 'type = "hexapod"'), r"\[mechanism\] type must be one of '3-rpr', 'delta', 'gough-stewart', 'par2', 'serial-dh', 'urdf', 'vector-chain'"),
    (_edit('"phi22"]', '"phi99"]'), r"\[design\] vital names an unknown source 'phi99'. Allowed: La1, Lb1"),
    (_edit("La = 400.0", "Lx = 400.0"), r"\[mechanism\] Lx is not a parameter of mechanism 'par2'. Allowed: La, Lb"),
    (_edit("La = 400.0", "La = -400.0"), r"\[mechanism\] cannot build mechanism 'par2': The 'La1' parameter"),
    (_edit("reduce_factor = 10", "reduce_factor = 10\nfoo = 1"), r"\[design\] foo is an unknown key. Allowed keys:"),
    (EXAMPLE + "\n[extra]\na = 1\n", r"\[extra\] unknown section"),
    (_edit('models = ["chain-sum", "closed-loop"]', 'models = ["chain-sum", "exact"]'),
     r"\[analysis\] models must be one of 'chain-sum', 'closed-loop'. Got 'exact'"),
    (_edit("grid = [15, 7]", "grid = [15]"), r"\[workspace\] grid must be a list of 2 integers >= 1 \(nodes of x, z, in that order\) with at most 100000 nodes"),
    (_edit('models = ["chain-sum", "closed-loop"]', "samples = 100"), r"\[analysis\] samples must be a power of 2 in \[4, 1048576\]"),
    (_edit('models = ["chain-sum", "closed-loop"]', 'methods = ["sobol", "fast99"]'),
     r"\[analysis\] methods must be one of 'sobol', 'morris', 'efast', 'delta'. Got 'fast99'"),
    (_edit("angular = 0.1", 'angular = 0.1\ndistribution = "cauchy"'),
     r"\[tolerances\] distribution must be one of 'uniform', 'normal', 'truncnorm', 'triangular'"),
    (_edit("angular = 0.1", "angular = 0.1\n[tolerances.sources]\nLb9 = 0.1"),
     r"\[tolerances.sources\] Lb9 unknown source of 'par2'"),
    (_edit("angular = 0.1", "angular = 0.1\n[tolerances.sources]\nLb1 = -1.0"),
     r"\[tolerances.sources\] Lb1 must be a number in \[0, 1.25\] \(mm\)"),
    ("[study\nname=1", r"ex.toml: \[toml\] is not valid TOML"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_bad_study_messages(text, match):
    with pytest.raises(StudyError, match=match):
        parse_study(text, "ex.toml")


def test_missing_file(tmp_path):
    with pytest.raises(StudyError, match=r"nope.toml: \[file\] cannot be read"):
        load_study(tmp_path / "nope.toml")


BOUNDED = [
    ("linear = 0.1", "linear = inf", r"\[tolerances\] linear must be a finite number \(mm\). Got inf"),
    ("linear = 0.1", "linear = nan", r"\[tolerances\] linear must be a finite number"),
    ("linear = 0.1", "linear = 1.3", r"\[tolerances\] linear must be a number in \[0, 1.25\] \(mm\)"),
    ("angular = 0.1", "angular = 5.5", r"\[tolerances\] angular must be a number in \[0, 5\] \(deg\): at most 5 deg"),
    ("angular = 0.1", 'angular = 0.1\ndistribution = "normal"\nk = 0.5',
     r"\[tolerances\] k must be a number in \[1, 10\]. Got 0.5"),
    ("angular = 0.1", "angular = 0.1\nk = 3", r"\[tolerances\] k applies to distribution = \"normal\" or"),
    ("linear = 0.1\nangular = 0.1", "linear = 0\nangular = 0.0", r"\[tolerances\] every tolerance is zero"),
    ("grid = [15, 7]", "grid = [1000, 1000]", r"\[workspace\] grid must be a list of 2 integers.*at most 100000 nodes.*Got \[1000, 1000\]"),
    ("x = [-175.0, 175.0]", "x = [-1e300, 175.0]", r"\[workspace\] x must be a list \[min, max\]"),
    ('models = ["chain-sum", "closed-loop"]', 'models = ["chain-sum", "chain-sum"]',
     r"\[analysis\] models must list each entry once. Got 'chain-sum' twice"),
    ('models = ["chain-sum", "closed-loop"]', 'methods = ["sobol", "sobol"]', r"\[analysis\] methods must list each"),
    ('models = ["chain-sum", "closed-loop"]', "samples = 2097152", r"\[analysis\] samples must be a power of 2 in"),
    ('models = ["chain-sum", "closed-loop"]', "bootstrap = 10001", r"\[analysis\] bootstrap must be an integer in \[2, 10000\]"),
    ('models = ["chain-sum", "closed-loop"]', "trajectories = 1000000000", r"\[analysis\] trajectories must be an integer in"),
    ('models = ["chain-sum", "closed-loop"]', "morris_levels = 34", r"\[analysis\] morris_levels must be an even integer in \[2, 32\]"),
    ('models = ["chain-sum", "closed-loop"]', "morris_levels = 5", r"\[analysis\] morris_levels must be an even"),
    ('models = ["chain-sum", "closed-loop"]', "conf_level = 1e-300", r"\[analysis\] conf_level must be a number in \[0.5, 0.999\]"),
    ("reduce_factor = 10", "reduce_factor = 1e308", r"\[design\] reduce_factor must be a number in \[1, 1000\]"),
    ("reduce_factor = 10", "reduce_factor = 10\nmc_samples = 1000000000", r"\[design\] mc_samples must be an integer in \[16, 1048576\]"),
    ("reduce_factor = 10", "reduce_factor = 10\nspec_mm = 0.0", r"\[design\] spec_mm must be a number in \(0, 1e\+06\]"),
    ("La = 400.0", "La = 1e300", r"\[mechanism\] gives a nominal length La1 = 1e\+300 mm"),
    ("reduce_factor = 10", "reduce_factor = 10\n[run]\nn_jobs = 100000", r"\[run\] n_jobs must be a non-zero integer in \[-1024, 1024\]"),
    ("reduce_factor = 10", "reduce_factor = 10\n[run]\nscheduler = \"tcp://x:1\"", r"\[run\] scheduler applies to backend = \"dask\" only"),
    ("reduce_factor = 10", "reduce_factor = 10\n[run]\nchunk_poses = 100001", r"\[run\] chunk_poses must be an integer in \[1, 100000\]"),
]


@pytest.mark.parametrize("old,new,match", BOUNDED)
def test_bounds(old, new, match):
    with pytest.raises(StudyError, match=match):
        parse_study(_edit(old, new), "ex.toml")


def test_tolerance_at_the_bound_is_accepted():
    spec = parse_study(_edit("linear = 0.1\nangular = 0.1", "linear = 1.25\nangular = 5.0"), "ex.toml")
    assert spec.tolerances["linear"] == pytest.approx(1.25)
    assert spec.tolerances["angular"] == pytest.approx(5.0)


JOINT = (ROOT / "studies" / "puma560.toml").read_text()


@pytest.mark.parametrize("old,new,match", [
    ("samples = 64 ", "samples = 9223372036854775807 ", r"\[workspace\] samples must be an integer in \[1, 100000\]"),
    ("samples = 64 ", "grid = 10 ", r"\[workspace\] grid gives 10\^6 poses for the 6 joints.*grid must be at most 6"),
    ("[points]\nsamples = 13", "[points]\nsamples = 10001", r"\[points\] samples must be an integer in \[1, 10000\]"),
    ("linear = 0.05", "linear = 1.1", r"\[tolerances\] linear must be a number in \[0, 1.015\] \(mm\).*a3 = 20.3 mm"),
])
def test_joint_space_bounds(old, new, match):
    assert old in JOINT
    with pytest.raises(StudyError, match=match):
        parse_study(JOINT.replace(old, new), "puma.toml")


def test_joint_limits_are_bounded():
    text = JOINT.replace('preset = "puma560"', 'preset = "puma560"\njoint_limits = ' + str([[-1e308, 1e308]] * 6))
    with pytest.raises(StudyError, match=r"\[mechanism\] joint_limits gives joint 1 the limits \[-1e\+308, 1e\+308\] "
                       r"rad; limits must be within ±12.57 rad \(±720 deg, two turns\)"):
        parse_study(text, "puma.toml")


@pytest.mark.parametrize("data,match", [
    (b"\xff\xfe[\x00s\x00", r"\[file\] is UTF-16 text"),
    ('[study]\nname = "caf\u00e9"\n'.encode("latin-1"), r"\[file\] is not UTF-8 text \(byte 0xe9 at offset 19\)"),
    (bytes(range(256)), r"\[file\] is binary"),
    (b"a" * (2**20 + 1), r"\[file\] is 1048577 bytes; a study file is at most 1048576 bytes"),
    (b"x = " + b"[" * 100000, r"\[toml\] is not"),
])
def test_file_encoding_and_size(tmp_path, data, match):
    p = tmp_path / "s.toml"
    p.write_bytes(data)
    with pytest.raises(StudyError, match=match):
        load_study(p)


def test_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b"\xef\xbb\xbf" + EXAMPLE.encode())
    assert load_study(p).name == "par2_paper"


def test_non_regular_files_are_refused_without_reading(tmp_path):
    import os
    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    with pytest.raises(StudyError, match=r"f.toml: \[file\] is a named pipe \(FIFO\), not a study file"):
        load_study(fifo)  # would block forever on a read
    with pytest.raises(StudyError, match=r"\[file\] is a folder, not a study file"):
        load_study(tmp_path)
    with pytest.raises(StudyError, match=r"\[file\] is a character device"):
        load_study("/dev/zero")
