"""Monte-Carlo designs: which methods run where, their settings, and the samples of a study.

A study's samples are described by a :class:`DesignRecipe` (the tolerances,
the sizes and the seed of every method): a few kB that the chunk tasks carry
instead of the sample matrices, from which each process draws the matrices
itself, once (:func:`design_arrays`, cached per process), bit-identical to a
draw in the parent.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from kinsens._validation import check_int, check_power_of_two
from kinsens.seeds import as_seed_sequence, seed_int

__all__ = ['WORKSPACE_METHODS', 'POINT_METHODS', 'MCConfig', 'Design', 'DesignRecipe', 'ResampleRecipe',
           'SaltelliRows', 'design_arrays', 'design_sources', 'grouped_saltelli', 'resample_index', 'row_blocks',
           'saltelli_sample', 'sample_methods']

#: methods evaluated at every workspace pose
WORKSPACE_METHODS = ("sobol", "morris")
#: spectral / given-data methods, evaluated at the representative points
#: (SALib's eFAST analysis costs ~0.1 s per output)
POINT_METHODS = ("efast", "delta")

@dataclass(frozen=True)
class MCConfig:
    """Settings of a Monte-Carlo study.

    Parameters
    ----------
    samples : int
        Base sample size N of the Saltelli design (power of 2); also the size
        of the Latin-hypercube (delta) and eFAST designs per source.
    trajectories : int
        Morris trajectories.
    morris_levels : int
    bootstrap : int
        Bootstrap resamples for confidence intervals.
    conf_level : float
    second_order : bool
    spec_mm : float or None
        Accuracy requirement on the position error norm, mm (design review).
    spec_arcsec : float or None
        Accuracy requirement on the orientation error norm, arcsec (mechanisms
        with orientation outputs); a machine meets the spec when it meets both.
    direction_spec_mm : tuple of (output, mm)
        Optional requirements ``|e_o| <= spec`` on single position directions
        (``[design] direction_spec_mm``); a machine meets the spec when it also
        meets every one of them.
    convergence : bool
        Also compute aggregated Sobol indices at N/16, N/8, N/4, N/2.
    n_jobs : int
    backend : str
        joblib backend name ("loky", "threading", "sequential", "dask").
    chunk_poses : int or None
        Poses per task; None chooses from the sample count (bounded memory).
    progress : bool
    """

    samples: int = 1024
    trajectories: int = 32
    morris_levels: int = 4
    bootstrap: int = 100
    conf_level: float = 0.95
    second_order: bool = False
    spec_mm: float | None = None
    spec_arcsec: float | None = None
    direction_spec_mm: tuple = ()
    convergence: bool = True
    n_jobs: int = -1
    backend: str = "loky"
    chunk_poses: int | None = None
    progress: bool = False

    def __post_init__(self):
        check_power_of_two(self.samples, "samples", "MCConfig", minimum=4)
        check_int(self.bootstrap, "bootstrap", "MCConfig", minimum=2)
        check_int(self.trajectories, "trajectories", "MCConfig", minimum=2)


#: base points of the Saltelli design assembled and scaled at a time (bounds the temporaries; the rows of each
#: base point do not depend on the others)
_SALTELLI_BLOCK = 4096


def saltelli_sample(problem: dict, N: int, *, calc_second_order: bool, seed: int) -> np.ndarray:
    """``SALib.sample.sobol.sample(problem, N, scramble=True, seed=seed)`` without its per-element Python loop.

    The same scrambled Sobol' base sequence (``scipy.stats.qmc.Sobol``, 2D
    columns: A then B) and the same rows per base point — A, the D mixes
    "B's column k in A", (second order: the D mixes "A's column k in B"), B —
    by array copies, then SALib's own ``scale_samples``: bit-identical to
    SALib (tests/test_designs.py), ~100x faster (SALib's loop took 15 s at
    N = 4096, D = 42 under load).

    The rows are built and scaled :data:`_SALTELLI_BLOCK` base points at a time
    (the scaling is per element: the same values) straight into the result, so
    the temporaries stay small next to the design. (The Monte-Carlo driver
    keeps only the scaled base matrices: :class:`SaltelliRows`.)

    With ``groups`` in ``problem`` (first order only) the D mixes become one
    per group, "B's inputs of group k in A" (:func:`grouped_saltelli`).
    """
    from scipy.stats import qmc
    from SALib.util import scale_samples

    D = int(problem["num_vars"])
    groups = problem.get("groups")
    if groups and calc_second_order:
        raise ValueError("saltelli_sample: a grouped design is first order only.")
    member = (np.array([[g == k for g in groups] for k in dict.fromkeys(groups)]) if groups
              else np.eye(D, dtype=bool))  # (mixes, D): which inputs each mix takes from the other matrix
    per = 2 + member.shape[0] * (2 if calc_second_order else 1)  # rows per base point
    base = qmc.Sobol(d=2 * D, scramble=True, seed=seed).random(N)
    out = np.empty((N * per, D))
    for b0 in range(0, N, _SALTELLI_BLOCK):
        b1 = min(N, b0 + _SALTELLI_BLOCK)
        A, B = base[b0:b1, None, :D], base[b0:b1, None, D:]
        blocks = [A, np.where(member[None], B, A)]
        if calc_second_order:
            blocks.append(np.where(member[None], A, B))
        blocks.append(B)
        rows = scale_samples(np.concatenate(blocks, axis=1).reshape(-1, D), dict(problem))
        out[b0 * per:b1 * per] = rows
        del rows, blocks
    problem["sample_scaled"] = True  # as SALib's scale_samples marks the problem
    return out


#: a :class:`SaltelliRows` design of at most this many values keeps its assembled rows (:meth:`SaltelliRows.blocks`)
ASSEMBLED_MAX_FLOATS = 2**22


class SaltelliRows:
    """A Saltelli design held as its two scaled base matrices; its rows assembled on demand, a block at a time.

    Every row of the design mixes the columns of ``A`` and ``B`` (rows per base
    point: ``A``, the mixes "B's columns of mix k in A", with second order the
    mixes "A's columns of mix k in B", then ``B``), and SALib's scaling is per
    element, so the rows assembled from the scaled ``A`` and ``B`` equal
    :func:`saltelli_sample` bit for bit (tested) in ``2 N D`` floats instead of
    ``N (D + 2) D`` (N = 2^16, D = 12: 12.6 MB instead of 88 MB).

    Parameters
    ----------
    A, B : ndarray (N, D)
        The scaled base matrices (the active sources' columns).
    member : ndarray of bool (mixes, D)
    second_order : bool
    n_sources : int
        Columns of the assembled rows (zero where ``columns`` does not place any).
    columns : slice or ndarray
        Where the D columns go.
    """

    def __init__(self, A, B, member, second_order, n_sources, columns):
        self.A, self.B, self.member, self.second_order = A, B, member, bool(second_order)
        self.n_sources, self.columns = int(n_sources), columns
        self.per = 2 + member.shape[0] * (2 if second_order else 1)  # rows per base point
        self.shape = (A.shape[0] * self.per, self.n_sources)

    @property
    def n_rows(self) -> int:
        return self.shape[0]

    def __getstate__(self):
        # the assembled rows stay in this process: a task carries the base matrices only
        return {k: v for k, v in self.__dict__.items() if k != "_assembled"}

    def base_rows(self, b0: int, b1: int) -> np.ndarray:
        """The rows of base points ``b0 .. b1 - 1``: shape ((b1 - b0) per, n_sources)."""
        A, B, member = self.A[b0:b1, None, :], self.B[b0:b1, None, :], self.member[None]
        blocks = [A, np.where(member, B, A)]
        if self.second_order:
            blocks.append(np.where(member, A, B))
        blocks.append(B)
        rows = np.concatenate(blocks, axis=1).reshape(-1, A.shape[-1])
        if isinstance(self.columns, slice) and self.columns == slice(None) and rows.shape[1] == self.n_sources:
            return rows
        out = np.zeros((rows.shape[0], self.n_sources))
        out[:, self.columns] = rows
        return out

    def blocks(self, max_rows: int):
        """``(r0, r1, rows)`` over the design, whole base points of at most ``max_rows`` rows (at least one).

        A design of at most :data:`ASSEMBLED_MAX_FLOATS` values keeps its assembled blocks (read-only) for the
        next call: every chunk task of a process reads the same rows (N = 16384, D = 12: 22 MB, assembled in
        ~10 ms per chunk otherwise); a larger one is assembled a block at a time, on every call.
        """
        kept = self.__dict__.setdefault("_assembled", {})
        if max_rows in kept:
            yield from kept[max_rows]
            return
        keep = self.shape[0] * self.shape[1] <= ASSEMBLED_MAX_FLOATS
        step = max(1, max_rows // self.per)
        N = self.A.shape[0]
        out = []
        for b0 in range(0, N, step):
            b1 = min(N, b0 + step)
            rows = self.base_rows(b0, b1)
            if keep:
                rows.flags.writeable = False
                out.append((b0 * self.per, b1 * self.per, rows))
            yield b0 * self.per, b1 * self.per, rows
        if keep:
            kept.clear()
            kept[max_rows] = out

    def full(self) -> np.ndarray:
        """The whole design, (n_rows, n_sources)."""
        out = np.empty(self.shape)
        for r0, r1, rows in self.blocks(2**16):
            out[r0:r1] = rows
        return out


def row_blocks(X, max_rows: int):
    """``(r0, r1, rows)`` over the rows of a design (an array or :class:`SaltelliRows`), at most ``max_rows``
    at a time (a :class:`SaltelliRows` in whole base points)."""
    if isinstance(X, SaltelliRows):
        yield from X.blocks(max_rows)
        return
    n = X.shape[0]
    for r0 in range(0, max(n, 1), max_rows):
        r1 = min(n, r0 + max_rows)
        yield r0, r1, X[r0:r1]


def seed_key(seed) -> tuple:
    """``(entropy, spawn_key, pool_size)``: what rebuilds the seed sequence of ``seed`` exactly (hashable)."""
    ss = as_seed_sequence(seed)
    return (ss.entropy, tuple(ss.spawn_key), ss.pool_size)


def _from_key(key: tuple) -> np.random.SeedSequence:
    return np.random.SeedSequence(key[0], spawn_key=key[1], pool_size=key[2])


@dataclass(frozen=True)
class DesignRecipe:
    """Everything a process needs to draw a study's designs itself: hashable and a few kB pickled.

    Attributes
    ----------
    tolerances : ToleranceSet
    samples, second_order, trajectories, morris_levels :
        The design settings of :class:`MCConfig`.
    seeds : tuple of (name, seed key)
        One per design, in order: a method of :data:`WORKSPACE_METHODS` or
        :data:`POINT_METHODS`, or ``"_stats"`` (a plain random sample of
        ``samples`` machines for the error statistics of a study without
        Sobol'); the key is :func:`seed_key` of the seed it is drawn from.
    """

    tolerances: object
    samples: int
    second_order: bool
    trajectories: int
    morris_levels: int
    seeds: tuple

    @classmethod
    def of(cls, methods, tolerances, config: MCConfig, seeds: dict) -> DesignRecipe:
        """The recipe of ``sample_methods(methods, tolerances, config, seeds)``."""
        return cls(tolerances, int(config.samples), bool(config.second_order), int(config.trajectories),
                   int(config.morris_levels), tuple((m, seed_key(seeds[m])) for m in methods))

    @property
    def names(self) -> tuple:
        return tuple(m for m, _ in self.seeds)

    def only(self, names, **extra) -> DesignRecipe:
        """The recipe of the designs ``names`` only, plus designs ``name=seed`` (e.g. ``_stats=seeds["stats"]``).

        Each design depends on its own seed only: the arrays are the same as in
        the full recipe.
        """
        keep = dict(self.seeds)
        return DesignRecipe(self.tolerances, self.samples, self.second_order, self.trajectories,
                            self.morris_levels, tuple((m, keep[m]) for m in names)
                            + tuple((m, seed_key(s)) for m, s in extra.items()))

    def n_rows(self, name: str) -> int:
        """Rows (machines) of design ``name``, without drawing it (the sizes of SALib's samplers)."""
        D = int(np.count_nonzero(self.tolerances.active))
        if name == "sobol":
            return self.samples * (2 * D + 2 if self.second_order else D + 2)
        if name == "morris":
            return self.trajectories * (D + 1)
        if name == "efast":
            return max(self.samples, 65) * D
        if name in ("delta", "_stats"):
            return self.samples
        raise KeyError(name)

    def draw(self, name: str) -> np.ndarray:
        """Design ``name`` drawn afresh: shape (n_rows, n_sources), internal units, zero columns for fixed sources."""
        key = dict(self.seeds)[name]
        tol = self.tolerances
        if name == "_stats":
            return tol.sample(self.samples, np.random.default_rng(_from_key(key)))
        from SALib.sample import fast_sampler, latin
        from SALib.sample import morris as morris_sampler

        problem = tol.salib_problem()
        s = seed_int(_from_key(key))
        if name == "sobol":
            return self.saltelli_rows().full()
        if name == "morris":
            t = tol.t[tol.active]
            box = {"num_vars": problem["num_vars"], "names": problem["names"], "bounds": [[-a, a] for a in t]}
            X = morris_sampler.sample(box, self.trajectories, num_levels=self.morris_levels, seed=s)
        elif name == "efast":
            X = fast_sampler.sample(problem, max(self.samples, 65), M=4, seed=s)
        elif name == "delta":
            X = latin.sample(problem, self.samples, seed=s)
        else:  # pragma: no cover - validated by the study loader
            raise ValueError(name)
        X = np.asarray(X, dtype=float)
        return np.ascontiguousarray(X if tol.active.all() else tol.expand(X))


    def saltelli_rows(self) -> SaltelliRows:
        """The Saltelli design as :class:`SaltelliRows`: the base sequence of :func:`saltelli_sample`, its A and
        B scaled by SALib's ``scale_samples``."""
        from scipy.stats import qmc
        from SALib.util import scale_samples

        tol = self.tolerances
        problem = tol.salib_problem()
        D = int(problem["num_vars"])
        base = qmc.Sobol(d=2 * D, scramble=True, seed=seed_int(_from_key(dict(self.seeds)["sobol"]))).random(
            self.samples)
        A = scale_samples(np.ascontiguousarray(base[:, :D]), dict(problem))
        B = scale_samples(np.ascontiguousarray(base[:, D:]), dict(problem))
        for M in (A, B):
            M.flags.writeable = False
        return SaltelliRows(A, B, np.eye(D, dtype=bool), self.second_order, len(tol.items),
                            slice(None) if tol.active.all() else np.flatnonzero(tol.active))

    def source(self, name: str):
        """What a process keeps of design ``name``: :class:`SaltelliRows` for Sobol', else the array."""
        if name == "sobol":
            return self.saltelli_rows()
        X = self.draw(name)
        X.flags.writeable = False
        return X


#: the designs drawn in this process, by recipe: one study's at a time (a worker draws a study's designs once,
#: for all its chunks and for every model of the study, and holds no older study's)
_LOCK = threading.Lock()


@lru_cache(maxsize=1)
def _cached_design(recipe: DesignRecipe) -> dict:
    return {m: recipe.source(m) for m in recipe.names}  # read-only: shared by every chunk of the process


#: designs received already drawn (:meth:`Design.carrying_sources`): the last one, by recipe
_RECEIVED: dict = {}


def design_sources(recipe: DesignRecipe) -> dict:
    """``{name: DesignRecipe.source(name)}``, drawn once per process (the last recipe's are kept, read-only):
    what the chunk tasks read the sample rows from (:func:`row_blocks`). A design received drawn is used as
    it came."""
    with _LOCK:  # threads of one process draw it once
        got = _RECEIVED.get(recipe)
        return got if got is not None else _cached_design(recipe)


def _own(x):
    """A read-only in-memory copy of a received source (an array or :class:`SaltelliRows`)."""
    if isinstance(x, SaltelliRows):
        return SaltelliRows(_own(x.A), _own(x.B), x.member, x.second_order, x.n_sources, x.columns)
    c = np.array(x)
    c.flags.writeable = False
    return c


def _received_design(recipe: DesignRecipe, sources: dict) -> Design:
    """Unpickling a :meth:`Design.carrying_sources`: keep its drawn sources for this process' chunk tasks.

    The first task of a recipe leaves a copy in this process (the same bits); later tasks' sources are
    dropped with the task. Kept as they came, arrays larger than joblib's ``max_nbytes`` would be joblib's
    memory maps, whose temporary files then stay in use after the last task, and the parent would wait
    ~1.1 s at the end of every parallel call (joblib retries deleting its temporary folder 10 times, 0.1 s
    apart; measured: the Monte-Carlo stage at N = 16384 took 4.9 s instead of 3.9 s).
    """
    with _LOCK:
        if recipe not in _RECEIVED:
            _RECEIVED.clear()
            _RECEIVED[recipe] = {m: _own(x) for m, x in sources.items()}
    return Design(recipe)


def design_arrays(recipe: DesignRecipe) -> dict:
    """``{name: X}`` of ``recipe``, whole arrays (the Saltelli design assembled from its cached base matrices)."""
    return {m: (X.full() if isinstance(X, SaltelliRows) else X) for m, X in design_sources(recipe).items()}


class Design(Mapping):
    """A study's designs ``{name: X}``, drawn on first access from their :class:`DesignRecipe`.

    Pickles to its recipe only (a chunk task carries a few kB, not the sample
    matrices); every process draws the designs once (:func:`design_sources`),
    bit-identical to the parent's draw. ``n_rows`` gives the sizes without
    drawing. ``design["sobol"]`` assembles the whole Saltelli design (a new
    array on every access); the chunk tasks read it a block of rows at a time.
    """

    def __init__(self, recipe: DesignRecipe):
        self.recipe = recipe

    def __getitem__(self, name):
        if name not in self.recipe.names:
            raise KeyError(name)
        X = design_sources(self.recipe)[name]
        return X.full() if isinstance(X, SaltelliRows) else X

    def __iter__(self):
        return iter(self.recipe.names)

    def __len__(self):
        return len(self.recipe.seeds)

    def __contains__(self, name):
        return name in self.recipe.names

    def __reduce__(self):
        if getattr(self, "_carry", False):
            return (_received_design, (self.recipe, design_sources(self.recipe)))
        return (Design, (self.recipe,))

    def carrying_sources(self) -> Design:
        """This design, pickled with its drawn sources instead of the recipe alone.

        For local worker processes: the Saltelli design's two base matrices
        (2 N D floats, 0.8 MB for the flagship) and the small Morris design
        travel with each task, so that a worker neither draws them nor imports
        the samplers (scipy.stats and SALib, ~1 s per process); a cluster's
        tasks carry the recipe (a few kB) and each worker draws once. The
        arrays are the same either way (bit for bit).
        """
        d = Design(self.recipe)
        d._carry = True
        return d

    def __repr__(self):
        return f"Design({list(self.recipe.names)}, samples={self.recipe.samples})"

    def n_rows(self, name: str) -> int:
        return self.recipe.n_rows(name)

    def arrays(self) -> dict:
        """``{name: X}``, whole arrays (drawn now if this process has not yet)."""
        return design_arrays(self.recipe)

    def sources(self) -> dict:
        """``{name: X or SaltelliRows}``: this process' cached draw (:func:`design_sources`)."""
        return design_sources(self.recipe)


@dataclass(frozen=True)
class ResampleRecipe:
    """The bootstrap row indices ``draw_resample_index(samples, bootstrap, seed)`` as a hashable recipe."""

    samples: int
    bootstrap: int
    seed: tuple

    @classmethod
    def of(cls, samples: int, bootstrap: int, seed) -> ResampleRecipe:
        return cls(int(samples), int(bootstrap), seed_key(seed))


@lru_cache(maxsize=1)
def _cached_resample_index(recipe: ResampleRecipe) -> np.ndarray:
    from kinsens.gsa.sobol import draw_resample_index

    r = draw_resample_index(recipe.samples, recipe.bootstrap, seed=_from_key(recipe.seed))
    # the same row indices in the narrowest integer type that holds them (N = 2^16: uint16, 13 MB instead of 52)
    r = r.astype(np.uint16 if recipe.samples <= 2**16 else np.int32 if recipe.samples <= 2**31 else r.dtype)
    r.flags.writeable = False
    return r


def resample_index(r):
    """The bootstrap indices of a :class:`ResampleRecipe` (drawn once per process), or ``r`` itself."""
    if isinstance(r, ResampleRecipe):
        with _LOCK:
            return _cached_resample_index(r)
    return r


def sample_methods(methods, tolerances, config: MCConfig, seeds: dict) -> Design:
    """Every method's design, ``{method: X}``, drawn on first access (:class:`Design`).

    X has shape (n_rows, n_sources) in internal units (zero columns for fixed
    sources). Morris screens over the tolerance interval ``[-t, t]`` (its grid
    levels include the interval ends, where an unbounded normal has no
    quantile). Passed to :func:`kinsens.montecarlo.run_monte_carlo` as
    ``samples``, the same machines serve every model, and the chunk tasks
    carry the recipe, not the arrays.
    """
    return Design(DesignRecipe.of(methods, tolerances, config, seeds))


def grouped_saltelli(problem: dict, N: int, seed) -> np.ndarray:
    """The Saltelli design of ``SALib.sample.sobol.sample(problem, N, calc_second_order=False, scramble=True,
    seed=seed)`` for a problem with ``groups``, vectorised (SALib builds it in a Python loop over
    ``N x (G + 2) x D`` entries: seconds for a few hundred inputs).

    ``problem`` is a SALib problem (``num_vars``, ``names``, ``bounds``, optional ``dists``) with
    ``groups``: one group name per input. Rows come in blocks of ``G + 2`` (``G`` distinct groups in the
    order of first appearance): ``A``, then ``A`` with every input of group ``k`` taken from ``B`` for
    ``k = 1..G``, then ``B`` -- so :func:`kinsens.gsa.sobol.saltelli_indices` with ``D = G`` gives one index
    per group. Equal to SALib's sample (tested).
    """
    D = int(problem["num_vars"])
    if len(problem["groups"]) != D:
        raise ValueError(f"The 'problem' parameter of grouped_saltelli must give one group per input ({D}). "
                         f"Got {len(problem['groups'])} instead.")
    check_power_of_two(N, "N", "grouped_saltelli", minimum=2)
    return saltelli_sample(problem, N, calc_second_order=False, seed=seed)
