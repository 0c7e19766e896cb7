"""Monte-Carlo designs: which methods run where, their settings, and the samples drawn once in the parent."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinsens._validation import check_int, check_power_of_two
from kinsens.seeds import seed_int

__all__ = ['WORKSPACE_METHODS', 'POINT_METHODS', 'MCConfig', 'grouped_saltelli', 'saltelli_sample', 'sample_methods']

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


def saltelli_sample(problem: dict, N: int, *, calc_second_order: bool, seed: int) -> np.ndarray:
    """``SALib.sample.sobol.sample(problem, N, scramble=True, seed=seed)`` without its per-element Python loop.

    The same scrambled Sobol' base sequence (``scipy.stats.qmc.Sobol``, 2D
    columns: A then B) and the same rows per base point — A, the D mixes
    "B's column k in A", (second order: the D mixes "A's column k in B"), B —
    by array copies, then SALib's own ``scale_samples``: bit-identical to
    SALib (tests/test_designs.py), ~100x faster (SALib's loop took 15 s at
    N = 4096, D = 42 under load).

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
    base = qmc.Sobol(d=2 * D, scramble=True, seed=seed).random(N)
    A, B = base[:, None, :D], base[:, None, D:]
    blocks = [A, np.where(member[None], B, A)]
    if calc_second_order:
        blocks.append(np.where(member[None], A, B))
    blocks.append(B)
    return scale_samples(np.concatenate(blocks, axis=1).reshape(-1, D), problem)


def sample_methods(methods, tolerances, config: MCConfig, seeds: dict) -> dict:
    """Draw every method's design once, in the parent.

    Returns ``{method: X}`` with X of shape (n_rows, n_sources) in internal
    units (zero columns for fixed sources). Morris screens over the tolerance
    interval ``[-t, t]`` (its grid levels include the interval ends, where an
    unbounded normal has no quantile).
    """
    from SALib.sample import fast_sampler, latin
    from SALib.sample import morris as morris_sampler

    problem = tolerances.salib_problem()
    out = {}
    for m in methods:
        s = seed_int(seeds[m])
        if m == "sobol":
            X = saltelli_sample(problem, config.samples, calc_second_order=config.second_order, seed=s)
        elif m == "morris":
            t = tolerances.t[tolerances.active]
            box = {"num_vars": problem["num_vars"], "names": problem["names"], "bounds": [[-a, a] for a in t]}
            X = morris_sampler.sample(box, config.trajectories, num_levels=config.morris_levels, seed=s)
        elif m == "efast":
            X = fast_sampler.sample(problem, max(config.samples, 65), M=4, seed=s)
        elif m == "delta":
            X = latin.sample(problem, config.samples, seed=s)
        else:  # pragma: no cover - validated by the study loader
            raise ValueError(m)
        out[m] = np.ascontiguousarray(tolerances.expand(np.asarray(X, dtype=float)))
    return out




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
