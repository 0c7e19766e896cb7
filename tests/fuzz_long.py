"""Study-file and command-line fuzzing: the generator, and the long run.

``python -m tests.fuzz_long N [--seed S] [--timeout T] [--dry-run-share F]``
generates N mutated study files (from tiny copies of the committed studies)
with mutated command lines, runs each as a new user would --
``python -m kinsens run FILE --out DIR --quick --no-figures ...`` -- in a
subprocess with a timeout, and prints the counts:

* ``traceback``   a Python traceback on stderr, or an internal error (exit 1);
* ``timeout``     no answer within the timeout (a hang or a huge study);
* ``partial``     a failed run that left something in the output root, or an
                  accepted run whose report is incomplete, or any file written
                  outside the output root;
* ``messy_error`` exit 2 with more than one stderr line;
* ``clean_error`` exit 2 with one line;
* ``accepted``    exit 0 (a complete report, or a dry run that wrote nothing).

The bounded variant (tests/test_fuzz.py) runs the same generator in-process.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("par2_paper", "par2_normal", "puma560", "vector_chain")
#: the long run also mutates the spatial machines and the calibration studies
ALL_STUDIES = STUDIES + ("gough_stewart", "delta", "rpr3", "par2_calibration", "kr16_calibration")


# --------------------------------------------------------------------------- #
# a small TOML writer (the study files are flat tables of scalars and lists)
# --------------------------------------------------------------------------- #
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        out = ['"']
        for c in v:
            if c == '"' or c == "\\":
                out.append("\\" + c)
            elif ord(c) < 0x20 or ord(c) == 0x7F:
                out.append(f"\\u{ord(c):04x}")
            else:
                out.append(c)
        out.append('"')
        return "".join(out)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(a) for a in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(a)}" for k, a in v.items()) + "}"
    raise TypeError(type(v))


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() and c.isascii() or c in "_-" for c in k) else _toml_value(k)


def dumps(table: dict) -> str:
    """TOML text of a study table (top-level tables; one level of sub-tables)."""
    lines = []
    for sec, body in table.items():
        if not isinstance(body, dict):
            lines.append(f"{_toml_key(sec)} = {_toml_value(body)}")
    for sec, body in table.items():
        if not isinstance(body, dict):
            continue
        lines.append(f"\n[{_toml_key(sec)}]")
        subs = {}
        for k, v in body.items():
            if isinstance(v, dict):
                subs[k] = v
            else:
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs.items():
            lines.append(f"\n[{_toml_key(sec)}.{_toml_key(k)}]")
            lines.extend(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items())
    return "\n".join(lines) + "\n"


def load_table(name: str) -> dict:
    return tomllib.loads((ROOT / "studies" / f"{name}.toml").read_text())


def with_value(name: str, dotted: str, value) -> str:
    """The committed study ``name`` with ``section.key`` (or ``section.sub.key``) set to ``value``, as TOML."""
    t = load_table(name)
    *path, key = dotted.split(".")
    node = t
    for p in path:
        node = node.setdefault(p, {})
    node[key] = value
    return dumps(t)


def tiny(name: str) -> dict:
    """A committed study shrunk so that an accepted quick run takes a second or two."""
    t = load_table(name)
    an = t.setdefault("analysis", {})
    an.update(samples=16, bootstrap=4, trajectories=2)
    t.setdefault("design", {})["mc_samples"] = 16
    if "grid" in t["workspace"] and isinstance(t["workspace"]["grid"], list):
        n = len(t["workspace"]["grid"])
        t["workspace"]["grid"] = [3, 2] if n == 2 else [2] * n
    if "samples" in t["workspace"]:
        t["workspace"]["samples"] = 4
    if "samples" in t.get("points", {}):
        t["points"]["samples"] = 3
    an["convergence"] = False
    t.setdefault("run", {})["n_jobs"] = 1
    if "file" in t["mechanism"]:  # the study is written elsewhere: keep its URDF reachable
        t["mechanism"]["file"] = str(ROOT / "studies" / t["mechanism"]["file"])
    cal = t.get("calibration")
    if cal is not None:
        cal["poses"] = 15 if isinstance(cal.get("poses"), int) else cal.get("poses")
        if "sweep_poses" in cal:
            cal["sweep_poses"] = [12, 15]
    return t


# --------------------------------------------------------------------------- #
# the generator
# --------------------------------------------------------------------------- #
INTMAX = 2**63 - 1
INTS = [0, -1, 1, 2, 3, 4, 5, 7, 8, 13, 16, 64, 1000, 1024, 2**20, 2**20 + 1, 2**24, 2**31, INTMAX, -INTMAX - 1,
        -1000, 10**9]
FLOATS = [0.0, -0.0, 1e-300, 1e-12, 0.001, 0.05, 0.1, 0.5, 1.0, 1.3, 3.0, 5.0, 10.0, 360.0, 1000.0, 1e6, 1e9,
          1e300, 1e308, -1e308, math.inf, -math.inf, math.nan, 9.223372036854776e18]
STRINGS = ["", ".", "..", "a/b", "x" * 300, "nul\u0000byte", "caf\u00e9", "tab\there", "chain-sum", "closed-loop",
           "sobol", "morris", "efast", "delta", "auto", "dask", "loky", "threading", "sequential", "normal",
           "truncnorm", "uniform", "triangular", "equal", "trapezoid", "paper13", "par2", "serial-dh",
           "vector-chain", "puma560", "tcp://127.0.0.1:{closed}", "study_ok", "Lb1", "phi21", "D1", "a2"]
LISTS = [[], [1], [1, 2], [0, 0], [3, 2], [2, 3, 4], [100000, 100000], [3000, 3000], [1, 1000000],
         [1e308, -1e308], [-1e308, 1e308], [-175.0, 175.0], [485.0, 635.0], [math.nan, 1.0], [[1, 2]],
         [[0.0, 560.0]], [[0.0, 560.0], [10.0, 600.0]], ["chain-sum", "chain-sum"], ["chain-sum"],
         ["sobol", "sobol"], ["sobol"], ["efast", "delta"], ["sobol", "morris", "efast", "delta"], ["Lb1", "Lb2"],
         ["nope"], [300.0, 250.0], [1e-9, 1.0], [[0, 0, 0, 0]], [True], ["a", 1]]
TABLES = [{}, {"x": 1}, {"Lb1": 1e308}, {"Lb1": INTMAX}, {"phi11": 360.0}, {"Lb1": 0.2}, {"D1": -1.0}]


#: values a user could plausibly write (most are valid): they drive the accepted path through the computation
PLAUSIBLE = {
    ("analysis", "samples"): [4, 8, 16, 32], ("analysis", "bootstrap"): [2, 3, 10],
    ("analysis", "trajectories"): [2, 3, 4], ("analysis", "morris_levels"): [2, 4, 6, 32],
    ("analysis", "conf_level"): [0.5, 0.9, 0.99, 0.999], ("analysis", "second_order"): [True, False],
    ("analysis", "convergence"): [True, False],
    ("analysis", "methods"): [[], ["sobol"], ["morris"], ["efast"], ["delta"], ["efast", "delta"],
                              ["sobol", "morris", "efast", "delta"], ["morris", "delta"]],
    ("analysis", "models"): [["chain-sum"], ["closed-loop"], ["closed-loop", "chain-sum"]],
    ("tolerances", "linear"): [0.0, 1e-6, 0.01, 0.1, 0.5, 1.0], ("tolerances", "angular"): [0.0, 0.001, 0.1, 1.0, 5.0],
    ("tolerances", "distribution"): ["uniform", "normal", "truncnorm", "triangular"],
    ("tolerances", "k"): [1.0, 2.0, 3.0, 10.0],
    ("design", "vital"): ["auto", ["Lb1"], ["a2", "d4"], ["D1", "phi2"]], ("design", "vital_k"): [1, 2, 3],
    ("design", "reduce_factor"): [1, 2.0, 10, 1000], ("design", "spec_mm"): [0.001, 0.5, 10.0],
    ("design", "mc_samples"): [16, 17, 100],
    ("workspace", "grid"): [[1, 1], [2, 1], [3, 2], 1, 2], ("workspace", "samples"): [1, 2, 5],
    ("workspace", "quadrature"): ["equal", "trapezoid"], ("workspace", "x"): [[-10.0, 10.0], [0.0, 1.0]],
    ("points", "samples"): [1, 2], ("points", "xz"): [[[0.0, 560.0]], [[0.0, 560.0], [10.0, 600.0]]],
    ("run", "n_jobs"): [1, 2, -1], ("run", "backend"): ["sequential", "threading", "loky"],
    ("run", "chunk_poses"): [1, 2, 100], ("study", "seed"): [0, 1, 2**62],
    ("study", "name"): ["fuzzed", "a.b-c_d"], ("study", "description"): ["", "x" * 50],
}


def _value(rng: random.Random, closed_port: int):
    pool = rng.choice((INTS, INTS, FLOATS, FLOATS, STRINGS, LISTS, TABLES, [True, False]))
    v = rng.choice(pool)
    if isinstance(v, str):
        v = v.replace("{closed}", str(closed_port))
    return v


def _keys(table: dict) -> list[tuple[str, ...]]:
    """Every (section, key) of the study plus the schema keys it omits."""
    from kinsens.study.spec import _SCHEMA

    keys = []
    for sec, body in table.items():
        if isinstance(body, dict):
            keys.extend((sec, k) for k in body)
            for k, v in body.items():
                if isinstance(v, dict):
                    keys.extend((sec, k, s) for s in v)
    for sec, names in _SCHEMA.items():
        keys.extend((sec, k) for k in (names or ()))
    keys += [("mechanism", k) for k in ("La", "Lb", "D", "d", "La1", "Lb2", "lengths", "dh", "preset",
                                        "joint_limits", "joint_types")]
    keys += [("tolerances", "sources", k) for k in ("Lb1", "phi21", "a2", "theta3", "D1", "psi2")]
    return keys


def mutate_table(rng: random.Random, t: dict, closed_port: int) -> None:
    for _ in range(rng.choice((1, 1, 1, 2, 2, 3))):
        op = rng.random()
        keys = _keys(t)
        if op < 0.35:
            path = rng.choice(sorted(PLAUSIBLE))
            t.setdefault(path[0], {}) if isinstance(t.get(path[0]), dict) else t.__setitem__(path[0], {})
            t[path[0]][path[1]] = rng.choice(PLAUSIBLE[path])
        elif op < 0.75:
            path = rng.choice(keys)
            node = t
            for p in path[:-1]:
                if not isinstance(node.get(p), dict):
                    node[p] = {}
                node = node[p]
            node[path[-1]] = _value(rng, closed_port)
        elif op < 0.85:
            path = rng.choice(keys)
            node = t
            for p in path[:-1]:
                node = node.get(p) if isinstance(node.get(p), dict) else {}
            node.pop(path[-1], None)
        elif op < 0.9:
            t.pop(rng.choice(list(t)), None)
        elif op < 0.95:
            t[rng.choice(["extra", "study", "run", "analysis"])] = rng.choice([1, "x", [1]])
        else:
            sec = rng.choice([s for s in t if isinstance(t[s], dict)] or ["study"])
            t.setdefault(sec, {})["unknown_key"] = 1


def mutate_bytes(rng: random.Random, text: str) -> bytes:
    op = rng.random()
    data = text.encode()
    if op < 0.2:
        return text.encode("utf-16")
    if op < 0.4:
        return text.replace('"', '"\u00e9', 1).encode("latin-1", errors="replace")
    if op < 0.55:
        return data[: rng.randrange(len(data) + 1)]
    if op < 0.7:
        i = rng.randrange(len(data))
        return data[:i] + bytes([rng.randrange(256)]) + data[i + 1:]
    if op < 0.8:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 2000)))
    if op < 0.9:
        return b"a = " + b"[" * rng.randrange(100, 5000)
    return data + b"\n" + b"# " + b"x" * (2**20)


def closed_port() -> int:
    """A local TCP port where nothing listens (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def generate(i: int, seed: int = 0, *, dry_run_share: float = 0.8, port: int | None = None,
             studies: tuple = STUDIES):
    """Case ``i``: (file bytes, extra CLI args, description). Deterministic in (i, seed, studies)."""
    rng = random.Random(f"{seed}:{i}")
    port = port or 9
    name = rng.choice(studies)
    t = tiny(name)
    kind = rng.random()
    if kind < 0.08:
        data, what = mutate_bytes(rng, dumps(t)), "bytes"
    elif kind < 0.12:
        data, what = dumps(t).encode(), "clean"
    else:
        mutate_table(rng, t, port)
        data, what = dumps(t).encode(), "table"
    args = []
    if rng.random() < dry_run_share:
        args.append("--dry-run")
    for _ in range(rng.choice((0, 0, 1, 2))):
        opt = rng.choice(["--samples", "--n-jobs", "--backend", "--max-memory", "--scheduler", "--out"])
        if opt == "--samples":
            args += [opt, str(rng.choice([0, 3, 4, 16, 100, 2**20, 2**21, INTMAX, -4]))]
        elif opt == "--n-jobs":
            args += [opt, str(rng.choice([0, 1, 2, -1, -2, -1000, 1000, 10**9, "x"]))]
        elif opt == "--backend":
            args += [opt, rng.choice(["loky", "threading", "sequential", "dask", "spark"])]
        elif opt == "--max-memory":
            args += [opt, rng.choice(["1M", "1G", "100G", "0", "-1", "abc", "1e3", "8 GiB"])]
        elif opt == "--scheduler":
            args += [opt, f"tcp://127.0.0.1:{port}"]
        else:
            args += ["--out-variant", rng.choice(["", ".", "..", "ROOT", "FILE", "sub/deeper", "x" * 250])]
    return data, args, f"{name}/{what}"


def resolve_args(args: list[str], root: Path, out: Path) -> list[str]:
    """Replace the ``--out-variant`` placeholder by a real --out (inside ``root`` unless it is '..')."""
    res, have_out = [], False
    it = iter(args)
    for a in it:
        if a == "--out-variant":
            v = next(it)
            have_out = True
            if v == "ROOT":
                res += ["--out", str(root)]
            elif v == "FILE":
                f = root / "a_file.txt"
                res += ["--out", str(f)]
            elif v in ("", ".", ".."):
                res += ["--out", v]
            else:
                res += ["--out", str(root / v)]
        else:
            res.append(a)
    if not have_out:
        res += ["--out", str(out)]
    return res


def snapshot(folder: Path) -> dict:
    """{relative path: (size, mtime_ns)} of every file and folder under ``folder``."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            try:
                st = p.lstat()
            except OSError:
                continue
            snap[str(p.relative_to(folder))] = (st.st_size, st.st_mtime_ns)
    return snap


# --------------------------------------------------------------------------- #
# the long run
# --------------------------------------------------------------------------- #
def _estimated_s(study: Path, argv: list[str]) -> float:
    """The resource estimate's wall time of a quick run of ``study`` (0 if it does not load: it fails fast)."""
    from kinsens.resources import estimate
    from kinsens.study.spec import load_study

    try:
        spec = load_study(study)
        samples = int(argv[argv.index("--samples") + 1]) if "--samples" in argv else None
        est = estimate(spec, samples=samples, quick=True)
    except Exception:  # noqa: BLE001 - the subprocess reports it
        return 0.0
    return est.wall_time_s or 0.0


def _run_case(i, seed, timeout, share, port, base: Path, studies: tuple = ALL_STUDIES) -> tuple[str, str]:
    from kinsens.output import is_report

    data, args, what = generate(i, seed, dry_run_share=share, port=port, studies=studies)
    case = base / f"case{i}"
    inputs, root, cache = case / "in", case / "root", case / "cache"
    for d in (inputs, root, cache):
        d.mkdir(parents=True)
    (root / "a_file.txt").write_text("the user's file\n")
    study = inputs / "study.toml"
    study.write_bytes(data)
    out = root / "out"
    argv = resolve_args(args, root, out)
    before_root = snapshot(root)
    before_case = snapshot(case)
    if "--dry-run" not in argv and _estimated_s(study, argv) > timeout / 3:
        argv.append("--dry-run")  # a legitimately long study: its validation and estimate only
    env = dict(os.environ, XDG_CACHE_HOME=str(cache), PYTHONPATH=str(ROOT / "src"), HOME=str(cache))
    cmd = [sys.executable, "-m", "kinsens", "run", str(study), *argv, "--quick", "--no-figures", "--quiet"]
    try:
        r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout,
                           errors="replace")
    except subprocess.TimeoutExpired:
        return "timeout", f"{what} {argv}"
    after_case = snapshot(case)
    outside = [p for p in after_case if p not in before_case and not p.startswith("root")]
    new_root = [p for p in snapshot(root) if p not in before_root]
    changed = [p for p, v in before_root.items() if snapshot(root).get(p) != v and p != "."]
    err_lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    detail = f"{what} {argv} rc={r.returncode} {r.stderr.strip()[-300:]!r}"
    if "Traceback" in r.stderr or r.returncode == 1 or r.returncode not in (0, 2):
        return "traceback", detail
    if outside or changed:
        return "partial", detail + f" outside={outside[:3]} changed={changed[:3]}"
    if r.returncode == 2:
        if new_root:
            return "partial", detail + f" wrote={new_root[:3]}"
        errors = [ln for ln in err_lines if not ln.startswith("kinsens: warning:")]
        return ("clean_error" if len(errors) == 1 and errors[0].startswith("kinsens: error:")
                else "messy_error"), detail
    dest = [a for a in argv if a != "--out"]
    if "--dry-run" in argv:
        return ("accepted" if not new_root else "partial"), detail
    written = Path(argv[argv.index("--out") + 1]) if "--out" in argv else out
    written = written if written.is_absolute() else root / written
    if not is_report(written):
        return "partial", detail + f" report incomplete at {written} {dest[:0]}"
    debris = [p for p in new_root if ".kinsens-" in p]
    return ("accepted" if not debris else "partial"), detail


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz_long", description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, help="number of generated cases")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case")
    ap.add_argument("--dry-run-share", type=float, default=0.5, help="share of cases run with --dry-run")
    ap.add_argument("--show", type=int, default=5, help="cases shown per bad category")
    ap.add_argument("--studies", default="all", choices=("all", "v01"),
                    help="mutate every committed study kind (all) or the four of version 0.1 (v01)")
    a = ap.parse_args(argv)
    counts = {k: 0 for k in ("traceback", "timeout", "partial", "messy_error", "clean_error", "accepted")}
    shown: dict = {}
    times: list = []
    port = closed_port()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="kinsens-fuzz-") as tmp:
        for i in range(a.n):
            t_case = time.perf_counter()
            kind, detail = _run_case(i, a.seed, a.timeout, a.dry_run_share, port, Path(tmp),
                                     ALL_STUDIES if a.studies == "all" else STUDIES)
            times.append((time.perf_counter() - t_case, i, kind, detail[:160]))
            counts[kind] += 1
            if kind not in ("clean_error", "accepted"):
                shown.setdefault(kind, [])
                if len(shown[kind]) < a.show:
                    shown[kind].append(f"case {i}: {detail}")
            shutil.rmtree(Path(tmp) / f"case{i}", ignore_errors=True)
            if (i + 1) % 50 == 0:
                print(f"[{i + 1}/{a.n}] {json.dumps(counts)} {time.perf_counter() - t0:.0f} s", flush=True)
    wall = sorted(t for t, *_ in times)
    print(json.dumps({"cases": a.n, "seed": a.seed, "studies": a.studies, "wall_s": round(time.perf_counter() - t0, 1),
                      "case_s_median": round(wall[len(wall) // 2], 2) if wall else None,
                      "case_s_max": round(wall[-1], 2) if wall else None, **counts}))
    for t, i, kind, detail in sorted(times, reverse=True)[:a.show]:
        print(f"   slowest: case {i} {t:.1f} s {kind}: {detail}")
    for kind, lines in shown.items():
        print(f"-- {kind}")
        for ln in lines:
            print("   " + ln)
    bad = counts["traceback"] + counts["timeout"] + counts["partial"]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
