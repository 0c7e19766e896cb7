"""Seed handling: one normalisation, children spawned in the parent."""

from __future__ import annotations

from numbers import Integral

import numpy as np

__all__ = ["as_seed_sequence", "spawn", "as_generator", "seed_int", "study_seeds"]

SeedLike = int | np.random.SeedSequence | np.random.Generator | None


def as_seed_sequence(seed: SeedLike) -> np.random.SeedSequence:
    """Normalise ``seed`` to a :class:`numpy.random.SeedSequence`.

    ``seed=0`` is a real seed (never treated as "no seed"); ``None`` draws fresh
    OS entropy. A ``Generator`` contributes its bit generator's seed sequence.
    """
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, np.random.Generator):
        return seed.bit_generator.seed_seq  # type: ignore[attr-defined]
    if seed is None:
        return np.random.SeedSequence()
    if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
        raise TypeError(
            "The 'seed' parameter must be a non-negative int, a SeedSequence, "
            f"a Generator or None. Got {seed!r} instead."
        )
    return np.random.SeedSequence(int(seed))


def spawn(seed: SeedLike, n: int) -> list[np.random.SeedSequence]:
    """``n`` independent child seed sequences, always the same for the same seed.

    Children are derived from a fresh copy of the parent so that repeated calls
    give the same children (``SeedSequence.spawn`` is stateful).
    """
    ss = as_seed_sequence(seed)
    parent = np.random.SeedSequence(ss.entropy, spawn_key=ss.spawn_key, pool_size=ss.pool_size)
    return parent.spawn(n)


def as_generator(seed: SeedLike) -> np.random.Generator:
    """A ``Generator`` for ``seed`` (a Generator passes through unchanged)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(as_seed_sequence(seed))


def seed_int(seed: SeedLike) -> int:
    """A 32-bit int derived from ``seed`` for APIs that want an int (SALib)."""
    return int(as_seed_sequence(seed).generate_state(1, dtype=np.uint32)[0])


# named children of the study seed (fixed order: adding one never shifts the others)
_SEED_SLOTS = {"sobol": 0, "morris": 1, "efast": 2, "delta": 3, "bootstrap": 4, "pose": 5, "design": 6, "stats": 7,
               "workspace": 8, "points": 9, "calibration": 10, "allocation": 11, "robustness": 12,
               "calibration_gsa": 13}


def study_seeds(seed) -> dict:
    """Named, independent children of the study seed (a fixed slot each)."""
    children = spawn(seed, len(_SEED_SLOTS))
    return {k: children[i] for k, i in _SEED_SLOTS.items()}


