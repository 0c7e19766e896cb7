"""Tolerances as distributions, and their SALib problem.

A tolerance ``t`` of a source is given in the unit of its group (mm for
linear, deg for angular) and held in internal units (mm, rad). Distributions:

``uniform``     uniform on ``[-t, t]`` (σ = t/√3), the default;
``normal``      normal with ``t = kσ`` (``k = 3`` by default), unbounded;
``truncnorm``   normal with ``σ = t/k`` truncated to ``[-t, t]``;
``triangular``  symmetric triangular on ``[-t, t]`` (σ = t/√6).

A zero tolerance fixes the source at its nominal value: it is left out of the
SALib problem and its indices are exactly zero.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from kinsens._validation import check_choice, check_nonnegative, check_positive

__all__ = ["DISTRIBUTIONS", "Tolerance", "ToleranceSet", "tolerance_set"]

DISTRIBUTIONS = ("uniform", "normal", "truncnorm", "triangular")
USER_UNITS = {"linear": "mm", "angular": "deg"}
_TO_INTERNAL = {"linear": 1.0, "angular": np.pi / 180.0}


@dataclass(frozen=True)
class Tolerance:
    """Tolerance of one source.

    Attributes
    ----------
    source, group : str
    t : float
        Half-width in internal units (mm or rad).
    distribution : str
        One of :data:`DISTRIBUTIONS`.
    k : float
        ``t = kσ`` for ``normal`` and ``truncnorm``.
    """

    source: str
    group: str
    t: float
    distribution: str = "uniform"
    k: float = 3.0

    @property
    def t_user(self) -> float:
        """Half-width in the user's unit (mm or deg)."""
        return self.t / _TO_INTERNAL[self.group]

    @property
    def unit(self) -> str:
        return USER_UNITS[self.group]

    @property
    def to_internal(self) -> float:
        """Internal units per file unit (1 for mm, π/180 for deg)."""
        return _TO_INTERNAL[self.group]

    def frozen(self):
        """The scipy.stats distribution (internal units)."""
        from scipy import stats

        t, k = self.t, self.k
        if self.distribution == "uniform":
            return stats.uniform(loc=-t, scale=2 * t)
        if self.distribution == "normal":
            return stats.norm(loc=0.0, scale=t / k)
        if self.distribution == "truncnorm":
            return stats.truncnorm(-k, k, loc=0.0, scale=t / k)
        return stats.triang(c=0.5, loc=-t, scale=2 * t)

    @property
    def std(self) -> float:
        """Standard deviation, internal units (0 for a fixed source)."""
        return 0.0 if self.t == 0 else float(self.frozen().std())

    def salib(self):
        """(bounds, dist) in SALib's problem convention."""
        t, k = self.t, self.k
        if self.distribution == "uniform":
            return [-t, t], "unif"
        if self.distribution == "normal":
            return [0.0, t / k], "norm"
        if self.distribution == "truncnorm":
            return [-t, t, 0.0, t / k], "truncnorm"
        return [-t, t, 0.5], "triang"


@dataclass(frozen=True)
class ToleranceSet:
    """Tolerances of every source of a mechanism, in source order."""

    items: tuple

    @property
    def names(self):
        return tuple(t.source for t in self.items)

    @property
    def t(self) -> np.ndarray:
        """Half-widths, internal units, shape (n_sources,)."""
        return np.array([t.t for t in self.items])

    @property
    def std(self) -> np.ndarray:
        return np.array([t.std for t in self.items])

    @property
    def active(self) -> np.ndarray:
        """True for sources with a non-zero tolerance."""
        return self.t > 0

    def scaled(self, factors) -> ToleranceSet:
        """A copy with every half-width multiplied by ``factors`` (n_sources,)."""
        f = np.broadcast_to(np.asarray(factors, dtype=float), (len(self.items),))
        return ToleranceSet(tuple(replace(t, t=t.t * float(fi)) for t, fi in zip(self.items, f)))

    def salib_problem(self) -> dict:
        """SALib problem of the active sources (names, bounds, dists)."""
        act = [t for t in self.items if t.t > 0]
        if not act:
            raise ValueError("Every tolerance is zero: there is nothing to sample.")
        bounds, dists = zip(*(t.salib() for t in act))
        return {"num_vars": len(act), "names": [t.source for t in act],
                "bounds": [list(b) for b in bounds], "dists": list(dists)}

    def expand(self, X_active: np.ndarray) -> np.ndarray:
        """Insert zero columns for fixed sources: (n, n_active) -> (n, n_sources)."""
        X = np.zeros((X_active.shape[0], len(self.items)))
        X[:, self.active] = X_active
        return X

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` independent error vectors, shape (n, n_sources), internal units."""
        X = np.zeros((n, len(self.items)))
        for j, t in enumerate(self.items):
            if t.t > 0:
                X[:, j] = t.frozen().rvs(size=n, random_state=rng)
        return X

    def to_frame(self):
        import pandas as pd  # here only: a worker unpickling a tolerance set needs no pandas

        return pd.DataFrame(
            [(t.source, t.group, t.distribution, t.t_user, t.unit, t.k if t.distribution in ("normal", "truncnorm")
              else np.nan, t.std / _TO_INTERNAL[t.group]) for t in self.items],
            columns=["source", "group", "distribution", "tolerance", "unit", "k", "std"],
        )


def tolerance_set(sources, *, linear: float, angular: float, distribution: str = "uniform",
                  k: float = 3.0, overrides: Mapping[str, float] | None = None) -> ToleranceSet:
    """Tolerances from group defaults and per-source overrides.

    Parameters
    ----------
    sources : sequence of ErrorSource
    linear : float
        Half-width of linear sources, mm.
    angular : float
        Half-width of angular sources, deg.
    distribution : str
        One of :data:`DISTRIBUTIONS`.
    k : float
        ``t = kσ`` for normal and truncated-normal tolerances.
    overrides : mapping, optional
        ``{source: half-width}`` in the source group's unit (mm or deg).
    """
    check_choice(distribution, DISTRIBUTIONS, "distribution", "tolerance_set")
    k = check_positive(k, "k", "tolerance_set")
    base = {"linear": check_nonnegative(linear, "linear", "tolerance_set"),
            "angular": check_nonnegative(angular, "angular", "tolerance_set")}
    overrides = dict(overrides or {})
    names = [s.name for s in sources]
    for name in overrides:
        check_choice(name, names, "sources", "tolerance_set")
    items = []
    for s in sources:
        t_user = check_nonnegative(overrides.get(s.name, base[s.group]), s.name, "tolerance_set")
        items.append(Tolerance(s.name, s.group, t_user * _TO_INTERNAL[s.group], distribution, k))
    return ToleranceSet(tuple(items))
