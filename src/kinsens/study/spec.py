"""Study files (TOML) and their validated :class:`StudySpec`.

Every error names the file, the key and the allowed values::

    studies/x.toml: [tolerances] linear must be a number >= 0 (mm). Got -0.1 instead.

Unknown sections and keys are rejected. The loader checks everything that can
be checked before any computation, so that a bad study writes nothing: every
number is finite and inside the range of :data:`BOUNDS` (docs/long-runs.md
gives the table and the reasons), tolerances are bounded by the mechanism's
smallest nominal length and by :data:`MAX_ANGULAR_DEG`, and the study file
itself must be a regular UTF-8 file of at most :data:`MAX_FILE_BYTES`.
(Reachability of the workspace is checked by ``pipeline.prepare``, also before
any Monte-Carlo work.)
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
import stat
import tomllib
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path

import numpy as np

from kinsens._validation import StudyError
from kinsens.mechanisms import MECHANISMS, MODELS
from kinsens.study.tolerances import DISTRIBUTIONS

__all__ = [
    "BACKENDS",
    "BOUNDS",
    "MAX_ANGULAR_DEG",
    "MAX_FILE_BYTES",
    "MAX_LINEAR_FRACTION",
    "METHODS",
    "StudySpec",
    "length_scale",
    "load_study",
    "parse_study",
]

METHODS = ("sobol", "morris", "efast", "delta")
BACKENDS = ("loky", "threading", "sequential", "dask")
LAYOUTS = ("paper13",)

_SCHEMA = {
    "study": {"name", "seed", "description"},
    "mechanism": None,  # checked against the mechanism's constructor
    "workspace": None,  # the mechanism's task coordinates, checked once it is built
    "points": None,
    "tolerances": {"linear", "angular", "distribution", "k", "sources"},
    "analysis": {"models", "methods", "samples", "second_order", "bootstrap", "conf_level",
                 "morris_levels", "trajectories", "convergence"},
    "design": {"vital", "vital_k", "vital_share", "reduce_factor", "spec_mm", "spec_arcsec", "mc_samples",
               "direction_spec_mm"},
    "calibration": {"measure", "poses", "noise_mm", "noise_arcsec", "sweep_poses", "sweep_noise", "samples"},
    "allocation": {"cost", "a", "b", "target", "yield", "min_factor", "max_factor", "mc_samples", "max_iterations",
                   "whatif_factor", "whatif_k", "model", "sources"},
    "robustness": {"geometries", "spread", "ranges", "fig14_tolerance", "fig14_geometries", "samples"},
    "run": {"n_jobs", "backend", "scheduler", "chunk_poses"},
}
_REQUIRED = ("study", "mechanism", "workspace", "tolerances")

# --------------------------------------------------------------------------- #
# bounds (docs/long-runs.md, "Bounds"): every number of a study is checked
# against these before any work
# --------------------------------------------------------------------------- #
#: largest study file read, bytes
MAX_FILE_BYTES = 2**20
#: a linear tolerance is at most this fraction of the smallest non-zero nominal length
MAX_LINEAR_FRACTION = 0.05
#: an angular tolerance is at most this, deg
MAX_ANGULAR_DEG = 5.0
#: nominal lengths of a mechanism (non-zero ones), mm
LENGTH_RANGE_MM = (1e-3, 1e5)
#: |joint limit| of a revolute joint, rad (two turns either way)
MAX_JOINT_RAD = 4 * math.pi
#: |coordinate| of workspace bounds and points, mm
MAX_COORD_MM = 1e6
MAX_POSES = 100_000
MAX_POINTS = 10_000
MAX_SOURCES = 1000
MAX_SAMPLES = 2**20
BOUNDS = {
    ("analysis", "samples"): (4, MAX_SAMPLES),        # power of 2
    ("analysis", "bootstrap"): (2, 10_000),
    ("analysis", "trajectories"): (2, 10_000),
    ("analysis", "morris_levels"): (2, 32),           # even
    ("analysis", "conf_level"): (0.5, 0.999),
    ("design", "mc_samples"): (16, MAX_SAMPLES),
    ("design", "reduce_factor"): (1.0, 1000.0),
    ("design", "spec_mm"): (0.0, MAX_COORD_MM),       # > 0
    ("design", "spec_arcsec"): (0.0, 1296000.0),      # > 0, at most a turn
    ("calibration", "poses"): (1, MAX_POINTS),
    ("calibration", "noise_mm"): (0.0, 10.0),         # > 0
    ("calibration", "noise_arcsec"): (0.0, 36000.0),  # > 0
    ("allocation", "a"): (0.0, 1e12),                 # cost of a source: a + b / t
    ("allocation", "b"): (0.0, 1e12),                 # > 0
    ("allocation", "yield"): (0.5, 0.999999),
    ("allocation", "min_factor"): (1e-3, 1.0),        # bounds on a tolerance, times its initial value
    ("allocation", "max_factor"): (1.0, 1e3),
    ("allocation", "mc_samples"): (64, MAX_SAMPLES),
    ("allocation", "max_iterations"): (1, 50),
    ("allocation", "whatif_factor"): (1.0, 1000.0),   # > 1
    ("tolerances", "k"): (1.0, 10.0),
    ("robustness", "geometries"): (1, 1000),          # each one a reduced study
    ("robustness", "fig14_geometries"): (1, 1000),
    ("robustness", "spread"): (0.0, 0.5),             # relative, per geometric parameter
    ("robustness", "fig14_tolerance"): (0.0, 1.0),    # > 0, relative
    ("workspace", "poses"): (1, MAX_POSES),           # grid nodes or samples
    ("points", "samples"): (1, MAX_POINTS),
    ("run", "n_jobs"): (-1024, 1024),                 # non-zero; capped at the core count for local backends
    ("run", "chunk_poses"): (1, MAX_POSES),
}


def _show(v, limit: int = 60) -> str:
    """repr of a value, shortened so that a message stays one readable line."""
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 5] + " ...]" if r[:1] == "[" else r[: limit - 4] + " ..."


@dataclass(frozen=True)
class StudySpec:
    """A validated study. All lengths mm, all angles deg (as in the file)."""

    path: str
    text: str
    name: str
    seed: int
    description: str
    mechanism_type: str
    mechanism_kwargs: dict
    workspace: dict
    points: dict
    tolerances: dict
    models: tuple
    methods: tuple
    samples: int
    second_order: bool
    bootstrap: int
    conf_level: float
    morris_levels: int
    trajectories: int
    convergence: bool
    vital: tuple | str
    vital_k: int
    reduce_factor: float
    spec_mm: float | None
    mc_samples: int
    n_jobs: int
    backend: str
    scheduler: str | None
    chunk_poses: int | None
    #: a ready mechanism instance (kinsens.Study(mechanism=...)); None: built from the file's table
    mechanism: object = field(repr=False, default=None)
    #: accuracy requirement on the orientation error norm (arcsec), mechanisms with orientation outputs
    spec_arcsec: float | None = None
    #: the validated [calibration] table, or None
    calibration: dict | None = None
    #: share of the total score that a variance-based method's vital set holds
    vital_share: float = 0.9
    #: requirements |e_o| <= spec on single position directions, ((output, mm), ...) in output order
    direction_spec_mm: tuple = ()
    #: the validated [allocation] table, or None (docs/allocation.md)
    allocation: dict | None = None
    #: the validated [robustness] table, or None (docs/robustness.md)
    robustness: dict | None = None

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def build_mechanism(self):
        if self.mechanism is not None:
            return self.mechanism
        return build_mechanism(self.mechanism_type, self.mechanism_kwargs, self.path)


class _Section:
    """Typed access to one table of the study file, with file/key errors."""

    def __init__(self, path, name, table):
        self.path, self.name, self.t = path, name, table

    def err(self, key, msg):
        return StudyError(self.path, self.name, msg, key)

    def has(self, key):
        return key in self.t

    def get(self, key, default=..., *, kind, check=None, allowed=None, unit=""):
        if key not in self.t:
            if default is ...:
                raise StudyError(self.path, self.name, f"missing required key '{key}'.")
            return default
        v = self.t[key]
        u = f" ({unit})" if unit else ""
        if kind == "number":
            if isinstance(v, bool) or not isinstance(v, Real):
                raise self.err(key, f"must be a number{u}. Got {_show(v)} ({type(v).__name__}) instead.")
            if not math.isfinite(v):
                raise self.err(key, f"must be a finite number{u}. Got {v!r} instead.")
            v = float(v)
        elif kind == "int":
            if isinstance(v, bool) or not isinstance(v, Integral):
                raise self.err(key, f"must be an integer. Got {_show(v)} ({type(v).__name__}) instead.")
        elif kind == "bool":
            if not isinstance(v, bool):
                raise self.err(key, f"must be true or false. Got {_show(v)} instead.")
        elif kind == "str":
            if not isinstance(v, str):
                raise self.err(key, f"must be a string. Got {_show(v)} ({type(v).__name__}) instead.")
        elif kind == "list":
            if not isinstance(v, list):
                raise self.err(key, f"must be a list. Got {_show(v)} ({type(v).__name__}) instead.")
        if allowed is not None:
            vals = v if isinstance(v, list) else [v]
            for item in vals:
                if isinstance(item, (dict, list)) or item not in allowed:
                    shown = ", ".join(repr(a) for a in allowed)
                    raise self.err(key, f"must be one of {shown}. Got {_show(item)} instead.")
            if isinstance(v, list) and len(set(vals)) != len(vals):
                dup = next(x for i, x in enumerate(vals) if x in vals[:i])
                raise self.err(key, f"must list each entry once. Got {dup!r} twice.")
        if check is not None:
            ok, what = check(v)
            if not ok:
                raise self.err(key, f"must be {what}{u}. Got {_show(v)} instead.")
        return v


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _in(lo, hi, *, lo_open=False, integer=False):
    """A check: lo <= v <= hi (lo < v with lo_open)."""
    what = (f"an integer in [{lo}, {hi}]" if integer else
            f"a number in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}]")

    def check(v):
        return (v > lo if lo_open else v >= lo) and v <= hi, what
    return check


def _bound(sec, key, *, integer=True, lo_open=False):
    lo, hi = BOUNDS[(sec, key)]
    return _in(lo, hi, lo_open=lo_open, integer=integer)


def _finite_real(a) -> bool:
    return isinstance(a, Real) and not isinstance(a, bool) and math.isfinite(a)


def _pair(v):
    ok = (isinstance(v, list) and len(v) == 2 and all(_finite_real(a) and abs(a) <= MAX_COORD_MM for a in v)
          and v[0] < v[1])
    return ok, f"a list [min, max] of two numbers with min < max, each in [-{MAX_COORD_MM:g}, {MAX_COORD_MM:g}]"


def _grid(v):
    ok = isinstance(v, list) and len(v) == 2 and all(isinstance(a, Integral) and not isinstance(a, bool)
                                                     and a >= 1 for a in v) and v[0] * v[1] <= MAX_POSES
    return ok, f"a list [nx, nz] of two integers >= 1 with nx × nz <= {MAX_POSES} nodes"


def _pow2(v):
    return 4 <= v <= MAX_SAMPLES and not v & (v - 1), f"a power of 2 in [4, {MAX_SAMPLES}] (2^2 to 2^20)"


def _even_levels(v):
    lo, hi = BOUNDS[("analysis", "morris_levels")]
    return lo <= v <= hi and v % 2 == 0, f"an even integer in [{lo}, {hi}]"


def _n_jobs(v):
    lo, hi = BOUNDS[("run", "n_jobs")]
    return v != 0 and lo <= v <= hi, f"a non-zero integer in [{lo}, {hi}] (-1 = all cores)"


def _grid_poses(m: int, k: int) -> int:
    """m**k, stopping early above MAX_POSES (m and k may be huge)."""
    n = 1
    for _ in range(k):
        n *= m
        if n > MAX_POSES:
            break
    return n


def length_scale(mech) -> tuple[str, float] | None:
    """The smallest non-zero nominal length of ``mech`` as ``(key, mm)``, or None.

    A key of ``mech.geometry()`` is a length when it is also the name of a
    *linear* error source (par2: La1..d2; serial-dh: a_j, d_j; vector-chain:
    D_j): the geometry and the error sources of a mechanism describe the same
    parameters. Zero lengths (a DH offset of 0) are skipped: a tolerance is
    measured against the links that exist. Without any such key the reach of
    the mechanism over its example poses is used.
    """
    linear = {s.name for s in mech.sources if s.group == "linear"}
    lengths = [(k, abs(float(v))) for k, v in mech.geometry().items() if k in linear and float(v) != 0.0]
    if lengths:
        return min(lengths, key=lambda kv: kv[1])
    try:
        reach = float(np.max(np.linalg.norm(np.asarray(mech.forward(mech.example_poses()), float), axis=-1)))
    except Exception:  # noqa: BLE001 - a mechanism without examples: no relative bound
        return None
    return ("reach", reach) if math.isfinite(reach) and reach > 0 else None


def _check_geometry(mech, kind, path, table):
    """Every nominal value finite, every non-zero length in LENGTH_RANGE_MM, a bounded number of sources."""
    if mech.n_sources > MAX_SOURCES:
        raise StudyError(path, "mechanism", f"'{kind}' has {mech.n_sources} error sources; at most {MAX_SOURCES} "
                         "are supported (each adds a column to every Monte-Carlo design).")
    linear = {s.name for s in mech.sources if s.group == "linear"}
    lo, hi = LENGTH_RANGE_MM
    for k, v in mech.geometry().items():
        key = k if k in table else None
        try:
            v = float(v)
        except (TypeError, ValueError):
            continue
        if not math.isfinite(v):
            raise StudyError(path, "mechanism", f"gives a non-finite nominal value {k} = {v!r}.", key)
        if k in linear and v != 0.0 and not lo <= abs(v) <= hi:
            raise StudyError(path, "mechanism", f"gives a nominal length {k} = {v:g} mm; a non-zero length must "
                             f"be in [{lo:g}, {hi:g}] mm (1 µm to 100 m) in magnitude.", key)
    limits = getattr(mech, "joint_limits", None)
    if limits is not None:
        units = getattr(mech, "_joint_units", None) or ("rad",) * len(limits)
        key = "joint_limits" if "joint_limits" in table else None
        for j, ((a, b), unit) in enumerate(zip(np.asarray(limits, dtype=float), units)):
            bound = MAX_JOINT_RAD if unit == "rad" else LENGTH_RANGE_MM[1]
            if not (math.isfinite(a) and math.isfinite(b) and -bound <= a < b <= bound):
                what = (f"within ±{bound:.4g} rad (±{math.degrees(bound):g} deg, two turns) for a revolute joint"
                        if unit == "rad" else f"within ±{bound:g} mm for a prismatic joint")
                raise StudyError(path, "mechanism", f"gives joint {j + 1} the limits [{a:g}, {b:g}] {unit}; limits "
                                 f"must be {what}.", key)


def mechanism_keys(kind: str) -> list[str]:
    """The geometry keys a ``[mechanism]`` table of type ``kind`` may give (besides ``type``): the parameters of
    the registered mechanism's constructor."""
    sig = inspect.signature(MECHANISMS[kind])
    return [p.name for p in sig.parameters.values() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]


def build_mechanism(kind: str, kwargs: dict, path="<study>"):
    """Instantiate a registered mechanism, turning bad keys into StudyError."""
    factory = MECHANISMS[kind]
    allowed = mechanism_keys(kind)
    for key in kwargs:
        if key not in allowed:
            raise StudyError(path, "mechanism",
                             key=key, message=f"is not a parameter of mechanism '{kind}'. Allowed: {', '.join(allowed)}.")
    try:
        return factory(**kwargs)
    except (TypeError, ValueError, OverflowError, KeyError, IndexError) as exc:
        msg = " ".join(str(exc).split())
        if len(msg) > 300:
            msg = msg[:295] + " ..."
        raise StudyError(path, "mechanism", f"cannot build mechanism '{kind}': {msg}") from None


def parse_study(text: str, path="<string>") -> StudySpec:
    """Validate a study given as TOML text. See :func:`load_study`."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(path, "toml", f"is not valid TOML: {exc}") from None
    except RecursionError:
        raise StudyError(path, "toml", "is not a usable study: its arrays or tables are nested too deeply.") from None
    return spec_from_table(raw, path, text)


def spec_from_table(raw: dict, path, text: str, *, mechanism=None) -> StudySpec:
    """Validate a study given as nested tables (the parsed TOML, or :class:`kinsens.Study`'s arguments).

    ``mechanism``, if given, is a ready :class:`Mechanism` instance used instead
    of building one from ``raw["mechanism"]`` (which must then hold only ``type``).
    """
    for sec in raw:
        if sec not in _SCHEMA:
            raise StudyError(path, sec, f"unknown section. Allowed sections: {', '.join(_SCHEMA)}.")
        if not isinstance(raw[sec], dict):
            raise StudyError(path, sec, "must be a table ([section]).")
    for sec in _REQUIRED:
        if sec not in raw:
            raise StudyError(path, sec, "missing required section.")
    for sec, keys in _SCHEMA.items():
        if keys is None or sec not in raw:
            continue
        for key in raw[sec]:
            if key not in keys:
                raise StudyError(path, sec, f"is an unknown key. Allowed keys: {', '.join(sorted(keys))}.", key)
    S = lambda name: _Section(path, name, raw.get(name, {}))  # noqa: E731

    st = S("study")
    name = st.get("name", kind="str", check=lambda v: (_safe_name(v), SAFE_NAME_RULE))
    seed = st.get("seed", 0, kind="int", check=lambda v: (0 <= v < 2**63, "an integer in [0, 2^63 - 1]"))
    description = st.get("description", "", kind="str", check=lambda v: (len(v) <= 10_000,
                                                                         "a string of at most 10000 characters"))

    me = dict(raw["mechanism"])
    if "type" not in me:
        raise StudyError(path, "mechanism", "missing required key 'type'.")
    kind = S("mechanism").get("type", kind="str", allowed=sorted(MECHANISMS))
    me.pop("type")
    if isinstance(me.get("file"), str) and not Path(me["file"]).is_absolute() and Path(str(path)).is_file():
        me["file"] = str(Path(str(path)).resolve().parent / me["file"])  # relative to the study file
    mech = build_mechanism(kind, me, path) if mechanism is None else mechanism
    _check_geometry(mech, kind, path, raw["mechanism"])

    ws = S("workspace")
    pose_bound = _bound("workspace", "poses")
    if mech.task_space:
        workspace = _task_workspace(ws, mech, kind, path)
    else:
        for key in ws.t:
            if key not in ("grid", "samples"):
                raise ws.err(key, f"is an unknown key for the joint-space mechanism '{kind}'. Allowed keys: grid, samples.")
        if ws.has("grid") == ws.has("samples"):
            raise StudyError(path, "workspace", "give exactly one of 'grid' (nodes per joint) or 'samples'.")
        grid = ws.get("grid", None, kind="int", check=lambda v: (v >= 1, "an integer >= 1"))
        if grid is not None:
            k = len(mech.joint_names)
            n = _grid_poses(grid, k)
            if n > MAX_POSES:
                raise ws.err("grid", f"gives {grid}^{k} poses for the {k} joints of '{kind}' (the grid grows as "
                             f"grid^joints); at most {MAX_POSES} poses are allowed, so grid must be at most "
                             f"{_max_grid(k)}, or use samples. Got {grid} instead.")
        workspace = {"grid": grid, "samples": ws.get("samples", None, kind="int", check=pose_bound)}

    pt = S("points")
    if mech.task_space:
        points = _task_points(pt, mech, kind, workspace)
    else:
        for key in pt.t:
            if key != "samples":
                raise pt.err(key, f"is an unknown key for the joint-space mechanism '{kind}'. Allowed keys: samples.")
        points = {"samples": pt.get("samples", 13, kind="int", check=_bound("points", "samples"))}

    tolerances = _tolerances(S("tolerances"), mech, kind, path)

    an = S("analysis")
    for m in an.t.get("models", []) if isinstance(an.t.get("models"), list) else []:
        if m in MODELS and m not in mech.models:
            raise an.err("models", f"asks for the '{m}' model, which mechanism '{kind}' does not define (its "
                         f"models: {', '.join(mech.models)}; the paper's chain-sum model needs every chain to end "
                         "at the end-effector with its own sources).")
    models = tuple(an.get("models", list(mech.models), kind="list", allowed=list(mech.models)))
    if not models:
        raise an.err("models", f"must list at least one model of {', '.join(mech.models)}.")
    methods = tuple(an.get("methods", [], kind="list", allowed=list(METHODS)))
    samples = an.get("samples", 1024, kind="int", check=_pow2)
    bootstrap = an.get("bootstrap", 100, kind="int", check=_bound("analysis", "bootstrap"))
    conf_level = an.get("conf_level", 0.95, kind="number", check=_bound("analysis", "conf_level", integer=False))
    morris_levels = an.get("morris_levels", 4, kind="int", check=_even_levels)
    trajectories = an.get("trajectories", 32, kind="int", check=_bound("analysis", "trajectories"))
    second_order = an.get("second_order", False, kind="bool")
    convergence = an.get("convergence", True, kind="bool")

    names = mech.source_names
    de = S("design")
    vital = de.get("vital", "auto", kind=None)
    if isinstance(vital, str):
        if vital != "auto":
            raise de.err("vital", f"must be a list of source names or \"auto\". Got {_show(vital)} instead.")
    elif isinstance(vital, list):
        for v in vital:
            if not isinstance(v, str) or v not in names:
                raise de.err("vital", f"names an unknown source {_show(v)}. Allowed: {', '.join(names)}.")
        if not vital or len(set(vital)) != len(vital):
            raise de.err("vital", "must be a non-empty list of distinct source names.")
        vital = tuple(vital)
    else:
        raise de.err("vital", f"must be a list of source names or \"auto\". Got {_show(vital)} instead.")
    vital_k = de.get("vital_k", 2, kind="int", check=_in(1, len(names), integer=True))
    if vital != "auto" and de.has("vital_k"):
        raise de.err("vital_k", "applies to vital = \"auto\" only.")
    reduce_factor = de.get("reduce_factor", 10.0, kind="number",
                           check=_bound("design", "reduce_factor", integer=False))
    spec_mm = de.get("spec_mm", None, kind="number", check=_bound("design", "spec_mm", integer=False, lo_open=True),
                     unit="mm")
    vital_share = de.get("vital_share", 0.9, kind="number",
                         check=lambda v: (0.0 < v <= 1.0, "a number in (0, 1]: the share of a method's total score "
                                          "that its vital set holds"))
    spec_arcsec = de.get("spec_arcsec", None, kind="number",
                         check=_bound("design", "spec_arcsec", integer=False, lo_open=True), unit="arcsec")
    if spec_arcsec is not None and len(mech.output_groups) < 2:
        raise de.err("spec_arcsec", f"applies to mechanisms with orientation outputs; '{kind}' has position only.")
    mc_samples = de.get("mc_samples", 4096, kind="int", check=_bound("design", "mc_samples"))
    direction_spec = _direction_spec(de, mech, spec_mm)
    calibration = _calibration(S("calibration"), mech, methods) if "calibration" in raw else None
    allocation = None
    if "allocation" in raw:
        allocation = _allocation(S("allocation"), mech, models, tolerances, spec_mm, spec_arcsec, direction_spec)
    robustness = _robustness(S("robustness"), raw["mechanism"], kind, methods, models) \
        if "robustness" in raw else None

    ru = S("run")
    n_jobs = ru.get("n_jobs", -1, kind="int", check=_n_jobs)
    backend = ru.get("backend", "loky", kind="str", allowed=list(BACKENDS))
    scheduler = ru.get("scheduler", None, kind="str", check=lambda v: (
        0 < len(v) <= 300 and v.isprintable() and not any(c.isspace() for c in v),
        "a scheduler address such as 'tcp://host:8786' (no spaces, at most 300 characters)"))
    if scheduler is not None and backend != "dask":
        raise ru.err("scheduler", "applies to backend = \"dask\" only.")
    chunk_poses = ru.get("chunk_poses", None, kind="int", check=_bound("run", "chunk_poses"))

    spec = StudySpec(path=str(path), text=text, name=name, seed=seed, description=description,
                     mechanism_type=kind, mechanism_kwargs=me, workspace=workspace, points=points,
                     tolerances=tolerances, models=models, methods=methods, samples=samples,
                     second_order=second_order, bootstrap=bootstrap, conf_level=conf_level,
                     morris_levels=morris_levels, trajectories=trajectories, convergence=convergence, vital=vital, vital_k=vital_k,
                     reduce_factor=reduce_factor, spec_mm=spec_mm, mc_samples=mc_samples, n_jobs=n_jobs,
                     backend=backend, scheduler=scheduler, chunk_poses=chunk_poses, mechanism=mechanism,
                     spec_arcsec=spec_arcsec, calibration=calibration, vital_share=vital_share,
                     allocation=allocation, direction_spec_mm=direction_spec,
                     robustness=robustness)
    return spec


MAX_ANGLE_DEG = 360.0


def _task_units(mech):
    """The task coordinates with, per coordinate, the file unit, the magnitude bound and the file -> internal
    conversion (mm as is; angles deg in files, rad inside)."""
    coords = tuple(mech.task_coordinates)
    angular = {c: u == "rad" for c, u in zip(coords, mech.task_units)}
    u = {c: ("deg" if angular[c] else "mm") for c in coords}
    lim = {c: (MAX_ANGLE_DEG if angular[c] else MAX_COORD_MM) for c in coords}
    conv = {c: (np.radians if angular[c] else float) for c in coords}
    return coords, u, lim, conv


def _task_workspace(ws: _Section, mech, kind: str, path) -> dict:
    """The task-space workspace: a box over any of the mechanism's task coordinates, or explicit poses.

    Keys: each task coordinate as ``[lo, hi]`` (varies) or a number (held
    fixed; coordinates not given are held at the home pose); ``grid`` (node
    counts, one per varying coordinate in the mechanism's coordinate order) or
    ``samples`` (scrambled Sobol' points); ``quadrature``; or ``poses`` (a list
    of full task poses). Lengths in mm, angles in deg (rad inside).
    """
    coords, u, lim, conv = _task_units(mech)
    allowed = list(coords) + ["grid", "samples", "quadrature", "poses"]
    for key in ws.t:
        if key not in allowed:
            raise ws.err(key, f"is an unknown key for '{kind}'. Allowed keys: {', '.join(allowed)}.")
    out = {"quadrature": ws.get("quadrature", "equal", kind="str", allowed=["equal", "trapezoid"])}
    if ws.has("poses"):
        for key in ws.t:
            if key not in ("poses", "quadrature"):
                raise ws.err(key, "cannot be combined with 'poses' (a list of explicit poses).")
        out["poses"] = _pose_list(ws, "poses", coords, u, lim, conv, MAX_POSES)
        return out
    ranges, fixed = {}, {}
    for c in coords:  # the mechanism's coordinate order fixes the grid order
        if not ws.has(c):
            continue
        v = ws.t[c]
        if isinstance(v, list):
            ok, _ = _pair(v)
            if not ok or max(abs(a) for a in v) > lim[c]:
                raise ws.err(c, f"must be a list [min, max] of two numbers with min < max, each in "
                             f"[-{lim[c]:g}, {lim[c]:g}] ({u[c]}), or one number (held fixed). Got {_show(v)} "
                             "instead.")
            ranges[c] = [conv[c](a) for a in v]
            out[c] = [float(a) for a in v]  # file units, e.g. for the paper's 13 points
        elif _finite_real(v) and abs(v) <= lim[c]:
            fixed[c] = conv[c](v)
        else:
            raise ws.err(c, f"must be a range [min, max] or one number in [-{lim[c]:g}, {lim[c]:g}] ({u[c]}). "
                         f"Got {_show(v)} instead.")
    if not ranges:
        raise StudyError(path, "workspace", f"give a range [min, max] for at least one of {', '.join(coords)}, "
                         "or 'poses'.")
    missing = [c for c in coords if c not in ranges and c not in fixed]
    if missing:
        try:
            mech.home_task()
        except NotImplementedError:
            raise StudyError(path, "workspace", f"'{kind}' has no home pose: give {', '.join(missing)} a range or "
                             "a value.") from None
    if ws.has("grid") == ws.has("samples"):
        raise StudyError(path, "workspace", f"give exactly one of 'grid' (one node count per varying coordinate: "
                         f"{', '.join(ranges)}) or 'samples'.")
    if ws.has("grid"):
        grid = ws.t["grid"]
        if isinstance(grid, Integral) and not isinstance(grid, bool):
            grid = [grid] * len(ranges)
        n = 1
        for g in grid if isinstance(grid, list) else []:
            n = n * g if isinstance(g, Integral) and not isinstance(g, bool) and g >= 1 else 0
        if not isinstance(grid, list) or len(grid) != len(ranges) or not 1 <= n <= MAX_POSES:
            raise ws.err("grid", f"must be a list of {len(ranges)} integers >= 1 (nodes of {', '.join(ranges)}, in "
                         f"that order) with at most {MAX_POSES} nodes in all. Got {_show(ws.t['grid'])} instead.")
        out["grid"] = [int(g) for g in grid]
    else:
        out["samples"] = ws.get("samples", kind="int", check=_bound("workspace", "poses"))
    out["ranges"], out["fixed"] = ranges, fixed
    return out


def _pose_list(sec: _Section, key, coords, u, lim, conv, cap) -> list:
    v = sec.t[key]
    shape = "[" + ", ".join(f"{c} ({u[c]})" for c in coords) + "]"
    if not isinstance(v, list) or not 1 <= len(v) <= cap or not all(
            isinstance(p, list) and len(p) == len(coords) and all(_finite_real(a) and abs(a) <= lim[c]
                                                                  for a, c in zip(p, coords)) for p in v):
        raise sec.err(key, f"must be a list of 1 to {cap} poses {shape}. Got {_show(v)} instead.")
    return [[conv[c](a) for a, c in zip(p, coords)] for p in v]


def _task_points(pt: _Section, mech, kind: str, workspace: dict) -> dict:
    """Representative points of a task-space mechanism: the paper's 13 (x-z machines), explicit, or sampled."""
    coords, u, lim, conv = _task_units(mech)
    planar = coords == ("x", "z")
    allowed = ["layout", "xz", "poses", "samples"] if planar else ["poses", "samples"]
    for key in pt.t:
        if key not in allowed:
            raise pt.err(key, f"is an unknown key for '{kind}'. Allowed keys: {', '.join(allowed)}.")
    if sum(pt.has(k) for k in allowed) > 1:
        raise StudyError(pt.path, "points", f"give one of {', '.join(allowed)}, not several.")
    if pt.has("xz") or pt.has("poses"):
        key = "xz" if pt.has("xz") else "poses"
        return {"poses": _pose_list(pt, key, coords, u, lim, conv, MAX_POINTS)}
    if pt.has("samples"):
        return {"samples": pt.get("samples", kind="int", check=_bound("points", "samples"))}
    if planar and "x" in workspace and "z" in workspace:
        return {"layout": pt.get("layout", "paper13", kind="str", allowed=list(LAYOUTS))}
    if pt.has("layout"):
        raise pt.err("layout", "applies to a workspace with x and z ranges (the paper's 13 points).")
    return {"samples": 13}


def _calibration(ca: _Section, mech, methods=()) -> dict:
    """The [calibration] table (docs/calibration.md)."""
    measures = ["pose", "position"] if len(mech.output_groups) > 1 else ["position"]
    out = {"measure": ca.get("measure", measures[0], kind="str", allowed=measures)}
    poses = ca.t.get("poses", "workspace")
    if poses != "workspace":
        poses = ca.get("poses", kind="int", check=_bound("calibration", "poses"))
    out["poses"] = poses
    out["noise_mm"] = ca.get("noise_mm", 0.01, kind="number",
                             check=_bound("calibration", "noise_mm", integer=False, lo_open=True), unit="mm")
    out["noise_arcsec"] = ca.get("noise_arcsec", 5.0, kind="number",
                                 check=_bound("calibration", "noise_arcsec", integer=False, lo_open=True),
                                 unit="arcsec")
    sp = ca.get("sweep_poses", None, kind="list", check=lambda v: (
        0 < len(v) <= 8 and all(isinstance(a, Integral) and not isinstance(a, bool) and 1 <= a <= MAX_POINTS
                                for a in v), f"a list of 1 to 8 pose counts in [1, {MAX_POINTS}]"))
    sn = ca.get("sweep_noise", None, kind="list", check=lambda v: (
        0 < len(v) <= 8 and all(_finite_real(a) and 0 < a <= 100 for a in v),
        "a list of 1 to 8 noise factors in (0, 100]"))
    if sp is not None:
        out["sweep_poses"] = [int(a) for a in sp]
        out["sweep_noise"] = [float(a) for a in sn] if sn is not None else [0.5, 1.0, 2.0]
    elif sn is not None:
        raise ca.err("sweep_noise", "applies together with sweep_poses.")
    # Saltelli base N of the Sobol indices of the residual (with the sobol method; default [analysis] samples)
    if ca.has("samples"):
        out["samples"] = ca.get("samples", kind="int", check=_pow2)
    if "samples" in out and "sobol" not in methods:
        raise ca.err("samples", "applies when [analysis] methods include \"sobol\" (the Sobol indices of the "
                     "residual error after calibration).")
    return out


ALLOCATION_SOURCE_KEYS = ("a", "b", "min_factor", "max_factor")


def _direction_spec(de: _Section, mech, spec_mm) -> tuple:
    """[design] direction_spec_mm = {x = 0.3, ...}: |e_x| <= 0.3 mm on top of spec_mm, ((output, mm), ...)."""
    if not de.has("direction_spec_mm"):
        return ()
    table = de.t["direction_spec_mm"]
    pos = list(mech.output_groups[0].outputs)
    if not isinstance(table, dict) or not table:
        raise de.err("direction_spec_mm", f"must be a table {{direction = mm}} over the position outputs "
                     f"{', '.join(pos)}, e.g. {{ {pos[0]} = 0.3 }}. Got {_show(table)} instead.")
    if spec_mm is None:
        raise de.err("direction_spec_mm", "applies together with spec_mm (the requirement on the error norm).")
    sub = _Section(de.path, "design.direction_spec_mm", table)
    for o in table:
        if o not in pos:
            raise sub.err(o, f"is not a position output of '{mech.name}'. Allowed: {', '.join(pos)}.")
        sub.get(o, kind="number", check=_bound("design", "spec_mm", integer=False, lo_open=True), unit="mm")
    return tuple((o, float(table[o])) for o in pos if o in table)


def _allocation(al: _Section, mech, models, tolerances, spec_mm, spec_arcsec, direction_spec) -> dict:
    """The [allocation] table (docs/allocation.md): cost model, target, bounds, verification settings."""
    if spec_mm is None:
        raise StudyError(al.path, "allocation", "needs an accuracy requirement: set [design] spec_mm (mm), the "
                         "spec the allocated tolerances must meet.")
    if spec_arcsec is not None:
        raise StudyError(al.path, "allocation", "allocates against the position requirement spec_mm only; this "
                         "study also sets [design] spec_arcsec, which the allocation cannot meet yet. Remove one "
                         "of them.")
    if direction_spec:
        raise StudyError(al.path, "allocation", "allocates against the norm requirement spec_mm only; this study "
                         "also sets [design] direction_spec_mm, which the allocation cannot meet yet. Remove one of "
                         "them.")
    num = lambda key, default, **kw: al.get(key, default, kind="number",  # noqa: E731
                                            check=_bound("allocation", key, integer=False, **kw))
    out = {"cost": al.get("cost", "reciprocal", kind="str", allowed=["reciprocal"]),
           "a": num("a", 0.0), "b": num("b", 1.0, lo_open=True),
           "target": al.get("target", "yield", kind="str", allowed=["yield", "p95"])}
    if out["target"] == "yield":
        out["yield"] = num("yield", 0.99)
    elif al.has("yield"):
        raise al.err("yield", "applies to target = \"yield\" only (target = \"p95\" is P95 <= spec_mm).")
    out["min_factor"], out["max_factor"] = num("min_factor", 0.1), num("max_factor", 10.0)
    out["mc_samples"] = al.get("mc_samples", 4096, kind="int", check=_bound("allocation", "mc_samples"))
    out["max_iterations"] = al.get("max_iterations", 8, kind="int", check=_bound("allocation", "max_iterations"))
    out["whatif_factor"] = num("whatif_factor", 2.0, lo_open=True)
    n_active = sum(1 for s in mech.sources if tolerances["sources"].get(s.name, tolerances[s.group]) > 0)
    out["whatif_k"] = al.get("whatif_k", min(5, n_active), kind="int", check=_in(1, n_active, integer=True))
    default_model = "closed-loop" if "closed-loop" in models else models[0]
    out["model"] = al.get("model", default_model, kind="str", allowed=list(models))
    overrides = al.get("sources", {}, kind=None)
    if not isinstance(overrides, dict):
        raise al.err("sources", "must be a table of {source = {a = ..., b = ..., min_factor = ..., max_factor = "
                     "...}}.")
    names = mech.source_names
    groups = {s.name: s.group for s in mech.sources}
    out["sources"] = {}
    for name, table in overrides.items():
        sub = _Section(al.path, "allocation.sources", {name: table})
        if name not in names:
            raise sub.err(name, f"unknown source of '{mech.name}'. Allowed: {', '.join(names)}.")
        if not isinstance(table, dict) or not table:
            raise sub.err(name, f"must be a table with any of {', '.join(ALLOCATION_SOURCE_KEYS)}, e.g. "
                          f"{{ b = 2.0 }}. Got {_show(table)} instead.")
        if tolerances["sources"].get(name, tolerances[groups[name]]) == 0:
            raise sub.err(name, "has a zero tolerance: it is fixed and not allocated.")
        row = _Section(al.path, f"allocation.sources.{name}", table)
        for key in table:
            if key not in ALLOCATION_SOURCE_KEYS:
                raise row.err(key, f"is an unknown key. Allowed keys: {', '.join(ALLOCATION_SOURCE_KEYS)}.")
        out["sources"][name] = {k: row.get(k, kind="number", check=_bound("allocation", k, integer=False,
                                                                           lo_open=k == "b")) for k in table}
    return out


def allocation_arrays(al: dict, names) -> dict:
    """The [allocation] cost and bounds per source, in ``names`` order: ``a``, ``b``, ``min_factor``,
    ``max_factor``."""
    return {key: np.array([float(al["sources"].get(n, {}).get(key, al[key])) for n in names])
            for key in ALLOCATION_SOURCE_KEYS}


def _numeric_default(kind: str, key: str):
    """The numeric default of parameter ``key`` of mechanism ``kind``, or None (no such parameter, no number)."""
    cls = MECHANISMS.get(kind)
    p = inspect.signature(cls).parameters.get(key) if cls is not None else None
    if p is None or not _finite_real(p.default):
        return None
    return float(p.default)


def _robustness(ro: _Section, table: dict, kind: str, methods, models) -> dict:
    """The [robustness] table (docs/robustness.md): which geometries, how many, at which N."""
    geometric = [k for k, v in table.items() if k != "type" and _finite_real(v)]
    if "sobol" not in methods:
        raise StudyError(ro.path, "robustness", "needs 'sobol' in [analysis] methods: its Monte-Carlo verdict is "
                         "the total Sobol index of the exact error.")
    out = {"geometries": ro.get("geometries", 32, kind="int", check=_bound("robustness", "geometries")),
           "samples": ro.get("samples", 256, kind="int", check=lambda v: (
               16 <= v <= MAX_SAMPLES and not v & (v - 1), f"a power of 2 in [16, {MAX_SAMPLES}] (2^4 to 2^20)"))}
    spread = ro.get("spread", None, kind="number", check=_bound("robustness", "spread", integer=False))
    ranges = ro.get("ranges", {}, kind=None)
    if not isinstance(ranges, dict):
        raise ro.err("ranges", f"must be a table {{key = [min, max]}} of [mechanism] numbers. Got {_show(ranges)} "
                     "instead.")
    for key, v in ranges.items():
        if key not in geometric:
            default = _numeric_default(kind, key)
            hint = (f" {key} is a parameter of mechanism '{kind}' that the table leaves at its default: add "
                    f"'{key} = {default:g}' to [mechanism] to vary it." if default is not None else "")
            raise ro.err("ranges", f"names {key!r}, which is not a number of the [mechanism] table. Allowed: "
                         f"{', '.join(geometric) or 'none (the table gives no number)'}.{hint}")
        ok, what = _pair(v)
        if not ok:
            raise ro.err("ranges", f"gives {key} = {_show(v)}; it must be {what}.")
    if spread is None:
        spread = 0.0 if ranges else 0.1
    box = {k: tuple(float(a) for a in ranges[k]) if k in ranges else
           tuple(sorted((float(table[k]) * (1 - spread), float(table[k]) * (1 + spread)))) for k in geometric}
    box = {k: v for k, v in box.items() if v[0] < v[1]}
    if not box:
        raise StudyError(ro.path, "robustness", "varies nothing: give spread > 0 or ranges, over the numbers of the "
                         f"[mechanism] table ({', '.join(geometric) or 'it gives none'}).")
    out["ranges"] = box
    tol = ro.get("fig14_tolerance", None, kind="number",
                 check=_bound("robustness", "fig14_tolerance", integer=False, lo_open=True))
    if tol is not None and (kind != "par2" or "chain-sum" not in models):
        raise ro.err("fig14_tolerance", "applies to the par2 mechanism with the chain-sum model (the paper's Fig. 14 "
                     "is about them).")
    out["fig14_tolerance"] = tol
    n14 = ro.get("fig14_geometries", None, kind="int", check=_bound("robustness", "fig14_geometries"))
    if n14 is not None and tol is None:
        raise ro.err("fig14_geometries", "applies together with fig14_tolerance.")
    out["fig14_geometries"] = n14
    return out


def _max_grid(k: int) -> int:
    m = 1
    while _grid_poses(m + 1, k) <= MAX_POSES:
        m += 1
    return m


ANGULAR_REASON = (f"at most {MAX_ANGULAR_DEG:g} deg: beyond it the first-order (linearised) indices are no "
                  "longer a model of the error and a closed loop may leave its nominal assembly mode")


def _tolerances(to: _Section, mech, kind: str, path) -> dict:
    """Tolerances: finite, linear ones <= 5 % of the smallest nominal length, angular ones <= 5 deg."""
    scale = length_scale(mech)
    if scale is not None:
        lkey, lval = scale
        lin_max = MAX_LINEAR_FRACTION * lval
        what = "the reach" if lkey == "reach" else f"the smallest nominal length, {lkey} = {lval:g} mm"
        lin_why = (f"at most {100 * MAX_LINEAR_FRACTION:g} % of {what}, where the first-order error model "
                   "holds")
    else:  # pragma: no cover - a mechanism without lengths or examples
        lin_max, lin_why = LENGTH_RANGE_MM[1], "a finite length"
    limits = {"linear": (lin_max, "mm", lin_why), "angular": (MAX_ANGULAR_DEG, "deg", ANGULAR_REASON)}

    def check_tol(sec: _Section, key: str, group: str) -> float:
        hi, unit, why = limits[group]
        v = sec.get(key, kind="number", unit=unit)
        if not 0.0 <= v <= hi:
            raise sec.err(key, f"must be a number in [0, {hi:.4g}] ({unit}): {why}. Got {_show(sec.t[key])} instead.")
        return v

    overrides = to.get("sources", {}, kind=None)
    if not isinstance(overrides, dict):
        raise to.err("sources", "must be a table of {source = tolerance}.")
    names = mech.source_names
    groups = {s.name: s.group for s in mech.sources}
    src = _Section(path, "tolerances.sources", overrides)
    for key in overrides:
        if key not in names:
            raise src.err(key, f"unknown source of '{kind}'. Allowed: {', '.join(names)}.")
        check_tol(src, key, groups[key])
    present = {s.group for s in mech.sources}
    for key in ("linear", "angular"):  # required where the mechanism has sources of that group
        if key in present and not to.has(key):
            raise StudyError(path, "tolerances", f"missing required key '{key}'.")
    linear, angular = (check_tol(to, key, key) if to.has(key) else 0.0 for key in ("linear", "angular"))
    for key, v in (("linear", linear), ("angular", angular)):
        if key not in present and v != 0.0:
            raise to.err(key, f"does not apply: '{kind}' has no {key} source (its sources: {', '.join(names)}); "
                         f"remove the key or set it to 0. Got {_show(to.t[key])} instead.")
    distribution = to.get("distribution", "uniform", kind="str", allowed=list(DISTRIBUTIONS))
    if to.has("k") and distribution not in ("normal", "truncnorm"):
        raise to.err("k", f"applies to distribution = \"normal\" or \"truncnorm\" only (t = kσ); this study's "
                     f"distribution is {distribution!r}.")
    k = to.get("k", 3.0, kind="number", check=_in(*BOUNDS[("tolerances", "k")]))
    tols = {"linear": linear, "angular": angular, "distribution": distribution, "k": k,
            "sources": {k_: float(v) for k_, v in overrides.items()}}
    if all(float(overrides.get(s.name, tols[s.group])) == 0.0 for s in mech.sources):
        raise StudyError(path, "tolerances", "every tolerance is zero: there is nothing to analyse.")
    return tols


SAFE_NAME_RULE = ("a folder name of 1 to 100 characters from letters, digits, '_', '-', '.', not starting "
                  "with '.' (it names the output folder reports/<name>/)")


def _safe_name(name: str) -> bool:
    """A single, visible path component: no separator, no '.'/'..', no control character."""
    return (0 < len(name) <= 100 and not name.startswith(".")
            and all(c.isalnum() and c.isascii() or c in "_-." for c in name))


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str | None:
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def read_study_text(path) -> str:
    """The text of a study file: a regular file of at most MAX_FILE_BYTES, UTF-8.

    The path is stat-ed first and anything but a regular file (a folder, FIFO,
    device, socket) is refused without being opened; the opened file is
    checked again (it may have been swapped) and read with a size cap.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise StudyError(p, "file", f"cannot be read: {reason}.") from None
    what = _not_regular(st.st_mode)
    if what:
        raise StudyError(p, "file", f"is {what}, not a study file; give the path of a .toml file.")
    if st.st_size > MAX_FILE_BYTES:
        raise StudyError(p, "file", f"is {st.st_size} bytes; a study file is at most {MAX_FILE_BYTES} bytes (1 MiB).")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise StudyError(p, "file", f"cannot be read: {exc.strerror}.") from None
    try:
        what = _not_regular(os.fstat(fd).st_mode)
        if what:
            raise StudyError(p, "file", f"is {what}, not a study file; give the path of a .toml file.")
        chunks, size = [], 0
        while True:
            b = os.read(fd, 65536)
            if not b:
                break
            chunks.append(b)
            size += len(b)
            if size > MAX_FILE_BYTES:
                raise StudyError(p, "file", f"is more than {MAX_FILE_BYTES} bytes; a study file is at most "
                                 "1 MiB.")
    except OSError as exc:
        raise StudyError(p, "file", f"cannot be read: {exc.strerror}.") from None
    finally:
        os.close(fd)
    return decode_study_bytes(b"".join(chunks), p)


def decode_study_bytes(data: bytes, path) -> str:
    """UTF-8 text (a leading byte-order mark is dropped); StudyError for anything else."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise StudyError(path, "file", "is UTF-16 text (it starts with a UTF-16 byte-order mark); save it as UTF-8.")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if b"\0" in data:
        raise StudyError(path, "file", "is binary (it holds NUL bytes), not a TOML study file; save it as UTF-8 "
                         "text.")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(path, "file", f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                         "save it as UTF-8.") from None


def load_study(path) -> StudySpec:
    """Read and validate a study file.

    Raises
    ------
    StudyError
        For a missing, non-regular, oversized or non-UTF-8 file, bad TOML,
        unknown section or key, wrong type, value out of range (:data:`BOUNDS`),
        unknown mechanism, model, method or source name.
    """
    p = Path(path)
    return parse_study(read_study_text(p), p)
