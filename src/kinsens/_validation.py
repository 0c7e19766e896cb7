"""One validation helper, one message shape.

Every user-facing check raises :class:`ValueError` or :class:`TypeError` with a
message of the form::

    The 'N' parameter of sobol_study must be a power of 2 >= 64. Got 100 instead.

Study-file errors are :class:`StudyError` (a :class:`ValueError`) and name the
file, the key and the allowed values.
"""

from __future__ import annotations

from collections.abc import Iterable
from numbers import Integral, Real

__all__ = [
    "StudyError",
    "check_choice",
    "check_positive",
    "check_nonnegative",
    "check_power_of_two",
    "check_int",
    "check_conf_level",
    "where",
    "z_quantile",
    "z_quantiles",
    "remember_z_quantiles",
]


#: the ``path`` of a study built in Python (kinsens.Study) rather than read from a file
API_ORIGIN = "kinsens.Study"


class StudyError(ValueError):
    """A study file is invalid. The message names the file and the key."""

    def __init__(self, path, section: str, message: str, key: str | None = None):
        self.path = str(path)
        self.section = section
        self.key = key
        if self.path == API_ORIGIN:  # kinsens.Study(...): name the argument, not a file key
            arg = section.split(".")[0]
            sub = "".join(f"[{p!r}]" for p in section.split(".")[1:] + ([key] if key else []))
            super().__init__(f"The '{arg}{sub}' argument of {API_ORIGIN} {message}")
            return
        where = f"[{section}] {key}" if key else f"[{section}]"
        super().__init__(f"{self.path}: {where} {message}")


def where(name: str, owner: str) -> str:
    """The head of every parameter message: ``The 'N' parameter of sobol_study``."""
    return f"The '{name}' parameter of {owner}"


def check_choice(value, allowed: Iterable, name: str, owner: str):
    """Return ``value`` if it is one of ``allowed``, else raise ``ValueError``."""
    allowed = list(allowed)
    if value not in allowed:
        shown = ", ".join(repr(a) for a in allowed)
        raise ValueError(
            f"{where(name, owner)} must be one of {shown}. Got {value!r} instead."
        )
    return value


def check_int(value, name: str, owner: str, minimum: int | None = None) -> int:
    """Return ``value`` as int if integral (and >= ``minimum``)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(
            f"{where(name, owner)} must be an int. Got {value!r} "
            f"({type(value).__name__}) instead."
        )
    if minimum is not None and value < minimum:
        raise ValueError(
            f"{where(name, owner)} must be an int >= {minimum}. Got {value!r} instead."
        )
    return int(value)


def _check_real(value, name: str, owner: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(
            f"{where(name, owner)} must be a number. Got {value!r} "
            f"({type(value).__name__}) instead."
        )
    return float(value)


def check_positive(value, name: str, owner: str) -> float:
    """Return ``value`` as float if it is a finite number > 0."""
    v = _check_real(value, name, owner)
    if not v > 0 or v == float("inf"):
        raise ValueError(f"{where(name, owner)} must be a finite number > 0. Got {value!r} instead.")
    return v


def check_nonnegative(value, name: str, owner: str) -> float:
    """Return ``value`` as float if it is a finite number >= 0."""
    v = _check_real(value, name, owner)
    if not v >= 0 or v == float("inf"):
        raise ValueError(f"{where(name, owner)} must be a finite number >= 0. Got {value!r} instead.")
    return v


def check_power_of_two(value, name: str, owner: str, minimum: int = 2) -> int:
    """Return ``value`` if it is an int power of two >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(
            f"{where(name, owner)} must be a power of 2 >= {minimum}. Got {value!r} "
            f"({type(value).__name__}) instead."
        )
    v = int(value)
    if v < minimum or v & (v - 1):
        raise ValueError(
            f"{where(name, owner)} must be a power of 2 >= {minimum}. Got {value!r} instead."
        )
    return v


def check_conf_level(conf_level, owner: str) -> float:
    """Return ``conf_level`` as float if it is a number in (0, 1)."""
    if isinstance(conf_level, bool) or not isinstance(conf_level, Real):
        raise TypeError(
            f"{where('conf_level', owner)} must be a number in (0, 1). "
            f"Got {conf_level!r} ({type(conf_level).__name__}) instead."
        )
    c = float(conf_level)
    if not 0.0 < c < 1.0:
        raise ValueError(f"{where('conf_level', owner)} must be a number in (0, 1). Got {conf_level!r} instead.")
    return c


#: the two-sided normal quantiles this process has computed or been given, by confidence level
_Z_QUANTILES: dict[float, float] = {}


def z_quantile(conf_level: float) -> float:
    """Two-sided normal quantile, as SALib: ``norm.ppf(0.5 + conf_level / 2)``.

    Computed by ``scipy.special.ndtri``, the function ``norm.ppf`` evaluates
    (equal to it, tested), without importing scipy.stats (~1 s in every
    Monte-Carlo worker); a value given by :func:`remember_z_quantiles` is used
    as it is, so that a worker need not import scipy.special either (~0.3 s).
    """
    c = float(conf_level)
    z = _Z_QUANTILES.get(c)
    if z is None:
        from scipy.special import ndtri

        z = _Z_QUANTILES[c] = float(ndtri(0.5 + c / 2))
    return z


def z_quantiles(*conf_levels: float) -> dict:
    """``{conf_level: z_quantile(conf_level)}``: what a parent sends its worker processes."""
    return {float(c): z_quantile(c) for c in conf_levels}


def remember_z_quantiles(values) -> None:
    """Use the quantiles ``values`` (from :func:`z_quantiles` in the parent process) in this process: a worker
    then computes the same bits without importing scipy.special."""
    if values:
        _Z_QUANTILES.update({float(c): float(z) for c, z in values.items()})
